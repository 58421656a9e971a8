"""experiments/distill_heuristic.py: DAgger distillation of the heuristic team into the paper's actor (issue 11)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

from daim_torchrl.envs import MiningConfig, MiningEnv
from daim_torchrl.envs.heuristics import HeuristicTeam
from daim_torchrl.policies import ActorConfig, num_params


def _load_benchmark():
    path = Path(__file__).resolve().parents[1] / "experiments" / "distill_heuristic.py"
    spec = importlib.util.spec_from_file_location("distill_heuristic", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    return module


distill_heuristic = _load_benchmark()


def test_distillation_reduces_imitation_loss_and_beats_random_teams():
    dh = distill_heuristic
    mining = MiningConfig.common_interest(coupling=3)
    cfg = dh.DistillConfig(rounds=2, teams=16, updates=150, batch_size=256)
    flat, history = dh.distill(MiningEnv(mining, num_envs=16, seed=0), cfg, log=None)
    actor = ActorConfig(obs_dim=mining.obs_dim)
    assert flat.shape == (3, num_params(actor))

    # Imitation loss on held-out heuristic states (new spawns and radii on the same map), untrained vs distilled.
    env = MiningEnv(mining, num_envs=64, seed=0)
    env.set_rng_state({**env.get_rng_state(), "generator": torch.Generator().manual_seed(123).get_state()})
    held_out = dh.rollout(env, HeuristicTeam(mining), None)
    untrained = dh.Students(actor, torch.Generator().manual_seed(cfg.seed))  # distill's initial actors
    trained = dh.Students(actor, torch.Generator())
    trained.load_flat(flat)
    before = dh.dataset_loss(untrained, held_out, cfg.fire_weight)
    after = dh.dataset_loss(trained, held_out, cfg.fire_weight)
    assert after["loss"] < 0.5 * before["loss"], (before, after)
    assert after["fire_acc"] == 1.0  # the heuristic always fires
    assert history[0]["loss_after"] < history[0]["loss_before"]

    # Random actor teams refine next to nothing on the default maps (docs/environments.md: ~1 team in 100 refines
    # one ore, 5/60 of phi; 0.000 here). In this tiny setting the distilled team scored 0.73-0.87 over
    # DistillConfig seeds 0-4, so 0.3 above the random teams is a safe margin.
    phi = dh.evaluate(env, actor, flat, obs_radius="default")
    assert float(phi["heuristic"].mean()) > 0.9
    assert float(phi["random"].mean()) < 0.05
    assert float(phi["distilled"].mean()) > float(phi["random"].mean()) + 0.3, {k: float(v.mean()) for k, v in phi.items()}


def test_unlimited_radius_override_reaches_the_env():
    dh = distill_heuristic
    env = MiningEnv(MiningConfig.cooperative(coupling=3), num_envs=4, seed=0)
    env.reset(dh._reset_overrides(env, "unlimited"))
    assert bool((env.state["observation_radius"] == dh.UNLIMITED_RADIUS).all())
    env.reset(dh._reset_overrides(env, "default"))
    lo, hi = env.config.observation_radius_range
    radius = env.state["observation_radius"]
    assert bool(((radius >= lo) & (radius <= hi)).all())


@pytest.mark.parametrize("n", [1, 5])
def test_students_flat_round_trip(n):
    dh = distill_heuristic
    actor = ActorConfig(obs_dim=16, hidden_dim=8)
    students = dh.Students(actor, torch.Generator().manual_seed(0))
    flat = students.flat()
    pools = dh.class_pools(actor, flat)
    obs = torch.rand(n, 16)
    for c in range(3):
        direct = torch.tanh(students.preactivation(obs.expand(3, -1, -1))[c])
        assert torch.allclose(pools[c].forward(obs, torch.zeros(n, dtype=torch.long)), direct, atol=1e-6)
    other = dh.Students(actor, torch.Generator().manual_seed(1))
    other.load_flat(flat)
    assert torch.equal(other.flat(), flat)
