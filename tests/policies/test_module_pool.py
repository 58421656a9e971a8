"""ModulePool: a pool of any nn.Module, against a per-slot reference and against PolicyPool's MLP kernels."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl.envs import make_env
from daim_torchrl.mainland import Mainland, MainlandConfig
from daim_torchrl.policies import (
    ActorConfig,
    ModulePool,
    PolicyPool,
    gather_slots,
    make_actor,
    module_to_flat,
)
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch


def _net(obs_dim: int = 6, action_dim: int = 3) -> torch.nn.Module:
    return torch.nn.Sequential(
        torch.nn.Linear(obs_dim, 16), torch.nn.LayerNorm(16), torch.nn.SiLU(), torch.nn.Linear(16, action_dim),
        torch.nn.Tanh(),
    )


def test_gathered_slots_equal_each_slot_run_through_its_own_module():
    g = torch.Generator().manual_seed(0)
    pools = [ModulePool(_net(), 4, generator=g) for _ in range(3)]
    for pool in pools:
        pool.init_random(5)
    classes = torch.randint(3, (4, 7), generator=g)
    ids = torch.randint(5, (4, 7), generator=g)
    obs = torch.randn(2, 4, 7, 6, generator=g)  # (steps, teams, slots, obs)
    got = gather_slots(pools, classes, ids)(obs)
    want = torch.empty(2, 4, 7, 3)
    for t in range(4):  # the slow reference: one module per slot
        for s in range(7):
            module = pools[int(classes[t, s])].as_module(int(ids[t, s]))
            want[:, t, s] = module(obs[:, t, s])
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_module_pool_of_the_paper_actor_evaluates_teams_as_policy_pool():
    cfg = ActorConfig(obs_dim=24)
    g = torch.Generator().manual_seed(1)
    fast = [PolicyPool(cfg, 4, generator=g) for _ in range(3)]
    generic = [ModulePool(make_actor(cfg).module, 4) for _ in range(3)]
    for f, m in zip(fast, generic, strict=True):
        f.init_random(6)
        m.add(f.flat)
    teams = TeamBatch(torch.arange(12).remainder(3).expand(16, 12).clone(), torch.randint(6, (16, 12), generator=g))
    results = []
    for pools in (fast, generic):
        env = make_env("common_interest_mining", num_envs=16, seed=3)
        results.append(evaluate_teams(env, pools, teams))
    torch.testing.assert_close(results[1]["phi"], results[0]["phi"])
    torch.testing.assert_close(
        results[1]["trajectories", "agents", "action"], results[0]["trajectories", "agents", "action"],
        rtol=1e-5, atol=1e-5,
    )


def test_init_random_follows_the_generator_and_the_modules_own_init():
    a = ModulePool(_net(), 2, generator=torch.Generator().manual_seed(5))
    b = ModulePool(_net(), 2, generator=torch.Generator().manual_seed(5))
    a.init_random(3)
    b.init_random(3)
    assert torch.equal(a.flat, b.flat)
    assert not torch.equal(a.flat[0], a.flat[1])
    first = a.as_module(0)[0].weight  # nn.Linear's init: uniform in +-1/sqrt(fan_in)
    assert float(first.abs().max()) <= 6 ** -0.5
    assert torch.equal(a.as_module(1)[1].weight, torch.ones(16))  # LayerNorm's reset: weight 1


def test_mainland_evolves_a_module_pool_and_resumes_it():
    net = _net(obs_dim=2)
    target = torch.tensor([0.5, -0.5, 0.0])
    obs = torch.ones(2)

    def make(seed):
        return Mainland.random(MainlandConfig(population_size=16, num_elites=2, mutation_std=0.1), net,
                               composition=[0, 0, 0], num_classes=1, generator=torch.Generator().manual_seed(seed))

    def score(m, teams):
        actions = gather_slots(m.pools, teams.classes, teams.policy_ids)(obs.expand(16, 3, 2))
        return -((actions.mean(1) - target) ** 2).sum(-1)

    m = make(0)
    assert isinstance(m.pools[0], ModulePool)
    first = m.tell(score(m, m.ask())).best_phi
    for _ in range(30):
        told = m.tell(score(m, m.ask()))
    assert told.best_phi > first
    copy = make(1)
    copy.load_state_dict(m.state_dict())
    assert isinstance(copy.pools[0], ModulePool) and torch.equal(copy.pools[0].flat, m.pools[0].flat)
    assert torch.equal(copy.ask().policy_ids, m.ask().policy_ids)


def test_bad_modules_and_mismatched_checkpoints_are_refused():
    with pytest.raises(TypeError, match=r"module must be a torch\.nn\.Module"):
        ModulePool("mlp", 2)
    with pytest.raises(ValueError, match="no parameters"):
        ModulePool(torch.nn.Tanh(), 2)
    pool = ModulePool(_net(), 2, generator=torch.Generator().manual_seed(0))
    pool.init_random(2)
    other = ModulePool(_net(obs_dim=5), 2)
    with pytest.raises(ValueError, match="state holds a pool of"):
        other.load_state_dict(pool.state_dict())
    with pytest.raises(ValueError, match="compile_policies=True needs PolicyPool"):
        pool.gather(torch.tensor([0, 1])).compile = True
    assert module_to_flat(pool.as_module(1)).shape == (pool.num_params,)
