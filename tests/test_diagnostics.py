"""Diagnostics of DA-IM's mechanisms (issue 11): each vectorized function against a slow, obvious reference."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.algorithms import DAIM, DAIMConfig, EnvConfig
from daim_torchrl.diagnostics import actable_kinds, descends_from, fire_rates, ore_in_reach, reach_states
from daim_torchrl.envs import MiningConfig, MiningEnv
from daim_torchrl.envs.config import ACT_STAGE, mining_rules
from daim_torchrl.policies import ActorConfig, PolicyPool, flat_to_module, make_actor

PROBLEMS = ("cooperative_mining", "common_interest_mining")


pytestmark = pytest.mark.usefixtures("one_thread")


# ---------------------------------------------------------------------------------------------- reach
@pytest.mark.parametrize("problem", PROBLEMS)
def test_actable_kinds_reads_the_rules(problem):
    rules = mining_rules(problem)
    got = actable_kinds(rules)
    kinds, stages = rules.required.shape[:2]
    for c in range(3):
        for k in range(kinds):
            stage = ACT_STAGE[problem][c]
            assert bool(got[c, k]) == (stage < stages and bool(rules.required[k, stage, c])), (c, k)
    expected = [[True], [True], [True]] if problem == "cooperative_mining" else [
        [True, False, True], [False, True, True], [True, True, True]]  # excavator, driller, refiner
    assert got.tolist() == expected


def random_scene(problem: str, override_td, *, seed: int, **config):
    """64 rows of a random-layout env with random ore stages and slot classes: (env, reset output)."""
    env = MiningEnv(MiningConfig.from_name(problem, randomize_layout=True, **config), num_envs=64, seed=seed)
    gen = torch.Generator().manual_seed(seed + 1)
    stages = torch.randint(0, env.config.num_stages + 1, (64, env.num_ores), generator=gen)
    classes = torch.randint(0, 3, (64, env.team_size), generator=gen)
    return env, env.reset(override_td(env, {keys.ORE_STAGE: stages, keys.AGENT_CLASS: classes}))


def reference_reach(env: MiningEnv) -> torch.Tensor:
    """(B, S) from positions: some ore at the stage the agent's class acts on, that the class takes part in
    advancing, lies within the agent's observation radius."""
    st = env.state
    rules = env.rules
    B, S = st["class"].shape
    out = torch.zeros(B, S, dtype=torch.bool)
    for b in range(B):
        for s in range(S):
            c = int(st["class"][b, s])
            stage_c = int(rules.act_stage[c])
            for k in range(env.num_ores):
                d = (st["ore_position"][b, k] - st["position"][b, s]).pow(2).sum().sqrt()
                kind, stage = int(st["ore_kind"][b, k]), int(st["ore_stage"][b, k])
                if stage == stage_c and stage < env.config.num_stages and bool(rules.required[kind, stage, c]):
                    out[b, s] |= bool(d <= st["observation_radius"][b, s])
    return out


@pytest.mark.parametrize("problem", PROBLEMS)
def test_ore_in_reach_from_the_state_matches_positions(problem, override_td):
    """Read off the observation alone, "an actable ore in view" equals the position-based truth, on random
    scenes (random spawns over the whole map, random ore stages)."""
    env, td = random_scene(problem, override_td, seed=1, spawn_radius=15.0, ore_distance_range=(2.0, 20.0))
    got = ore_in_reach(td[keys.OBSERVATION], td[keys.AGENT_CLASS], actable_kinds(env.rules))
    expected = reference_reach(env)
    assert torch.equal(got, expected)
    assert 0.05 < expected.float().mean() < 0.95  # both outcomes occur


def test_ore_in_reach_scripted_scene():
    """CIM: an excavator next to a gold ore sees an actable ore; next to calcite (drillers' ore) it does not."""
    cfg = MiningConfig.common_interest(coupling=1, team_size=2, ore_counts=(0, 1, 1))
    env = MiningEnv(cfg, num_envs=1, seed=0)
    agents = TensorDict({"class": torch.tensor([[0, 0]]), "position": torch.tensor([[[20.0, 20.0], [80.0, 80.0]]]),
                         "observation_radius": torch.full((1, 2), 10.0)}, batch_size=[1, 2])
    ores = TensorDict({"position": torch.tensor([[[82.0, 80.0], [22.0, 20.0]]]), "kind": torch.tensor([[1, 2]]),
                       "stage": torch.tensor([[0, 0]])}, batch_size=[1, 2])  # calcite near slot 1, gold near slot 0
    td = env.reset(TensorDict({keys.AGENTS: agents, keys.ORES: ores}, batch_size=[1]))
    assert ore_in_reach(td[keys.OBSERVATION], 0, actable_kinds(env.rules)).tolist() == [[True, False]]
    # drillers act at the same stage (their sensors read the same values): gold and calcite are both theirs
    assert ore_in_reach(td[keys.OBSERVATION], 1, actable_kinds(env.rules)).tolist() == [[True, True]]


def test_reach_states_are_the_class_s_valid_in_reach_states_at_an_even_stride():
    gen = torch.Generator().manual_seed(0)
    T, S, obs_dim = 7, 3, 16
    obs = torch.rand(2, 1, S, T, obs_dim, generator=gen)
    obs[..., 12:] *= torch.rand(2, 1, S, T, 1, generator=gen) < 0.5  # about half see an ore
    valid = torch.rand(2, 1, S, T, generator=gen) < 0.8
    classes = torch.tensor([0, 1, 0]).view(1, 1, S, 1).expand(2, 1, S, T)
    traj = TensorDict({keys.OBSERVATION: obs, keys.VALID: valid, keys.AGENT_CLASS: classes}, batch_size=[2, 1, S, T])
    actable = actable_kinds(mining_rules("cooperative_mining"))
    rows, own = [], 0
    for idx in torch.cartesian_prod(*[torch.arange(n) for n in (2, 1, S, T)]):
        i = tuple(idx.tolist())
        if bool(valid[i]) and int(classes[i]) == 0:
            own += 1
            if bool((obs[i][12:] > 0).any()):
                rows.append(obs[i])
    states, in_reach, total = reach_states(traj, 0, actable, max_states=1000)
    assert (in_reach, total) == (len(rows), own) and torch.equal(states, torch.stack(rows))
    capped, in_reach_capped, _ = reach_states(traj, 0, actable, max_states=4)
    n = len(rows)
    assert in_reach_capped == n and torch.equal(capped, torch.stack([rows[i * n // 4] for i in range(4)]))


# ---------------------------------------------------------------------------------------------- firing
def test_fire_rates_match_each_module_on_each_state():
    cfg = ActorConfig(obs_dim=16, hidden_dim=8)
    pool = PolicyPool(cfg, 5, generator=torch.Generator().manual_seed(0))
    flat = pool.get_flat(pool.init_random(5))
    flat[4, -1] = 5.0  # the fire bias of policy 4: it always fires
    states = torch.randn(40, 16, generator=torch.Generator().manual_seed(1))
    expected = []
    for p in flat:
        actor = flat_to_module(p, make_actor(cfg))
        fired = [float(actor.module(s)[2] > 0) for s in states]
        expected.append(sum(fired) / len(fired))
    got = fire_rates(flat, cfg, states)
    assert torch.allclose(got, torch.tensor(expected), atol=1e-6) and float(got[4]) == 1.0
    assert torch.isnan(fire_rates(flat, cfg, torch.zeros(0, 16))).all()


# ---------------------------------------------------------------------------------------------- migration
def reference_descends(query, uid, parent, marked) -> list[bool]:
    parent_of = dict(zip(uid.tolist(), parent.tolist(), strict=True))
    marked = set(marked.tolist())
    out = []
    for q in query.tolist():
        found, u = False, q
        while u >= 0 and not found:
            found = u in marked
            u = parent_of.get(u, -1)
        out.append(found)
    return out


@pytest.mark.parametrize("seed", range(4))
def test_descends_from_matches_walking_the_lineage(seed):
    """Random forests with holes (uids that have no lineage row, as the DDPG lineage's own uid), marked uids in
    and outside the lineage, and query uids unknown to it."""
    gen = torch.Generator().manual_seed(seed)
    n = 400
    parent = torch.stack([torch.randint(-1, max(u, 1), (1,), generator=gen)[0] if u else torch.tensor(-1) for u in range(n)])
    keep = torch.rand(n, generator=gen) < 0.9
    uid = torch.arange(n)[keep]
    parent = parent[keep]
    marked = torch.randint(0, n + 10, (8,), generator=gen)
    query = torch.randint(-1, n + 20, (200,), generator=gen)
    got = descends_from(query, uid, parent, marked)
    assert got.tolist() == reference_descends(query, uid, parent, marked)
    assert 0 < int(got.sum()) < 200


def test_descends_from_a_deep_chain():
    """A chain of 5000 generations: pointer jumping needs about log2(5000) rounds, a walk 5000 steps."""
    n = 5000
    uid, parent = torch.arange(n), torch.arange(n) - 1
    got = descends_from(torch.tensor([n - 1, 2, 0]), uid, parent, torch.tensor([1]))
    assert got.tolist() == [True, True, False]
    assert not bool(descends_from(torch.tensor([n - 1]), uid, parent, torch.zeros(0, dtype=torch.long)).any())


# ---------------------------------------------------------------------------------------------- in DA-IM
def tiny_daim(seed=0) -> DAIM:
    island = {"num_updates": 3, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
              "product_episodes": 1}
    return DAIM(DAIMConfig.preset(
        "laptop", env=EnvConfig(name="cooperative_mining"), mainland={"population_size": 6, "num_elites": 2},
        generations=2, island=island, eav_states=16, replay={"capacity": 2000, "episode_capacity": 64}, seed=seed,
    ))


def test_daim_logs_the_diagnostics_and_they_do_not_change_the_run(monkeypatch):
    algo = tiny_daim()
    logged = [algo.step() for _ in range(3)][-1]
    names = algo.env.config.class_names
    for name in names:
        for key in ("phi/{}/pg", "phi/{}/es", "reach/{}/share", "migration/{}/from_island", "best_team/{}/transitions"):
            assert f"diag/{key.format(name)}" in logged, key
        reach = logged[f"diag/reach/{name}/share"]
        for key in ("pg", "es", "elites"):  # left out only when no state is within reach
            assert (f"diag/fire/{name}/{key}" in logged) == (reach > 0)
        m = [logged[f"diag/migration/{name}/{k}"] for k in ("island_products", "from_island", "elite_policies")]
        assert m[0] <= m[1] <= m[2]
        for key in ("pg", "es", "elites"):
            assert 0.0 <= logged.get(f"diag/fire/{name}/{key}", 0.0) <= 1.0
        assert logged[f"diag/phi/{name}/pg"] == logged[f"island/{name}/product_phi_pg"]
    assert not any(math.isnan(v) for k, v in logged.items() if k.startswith("diag/"))
    # Read-only: the same run without the diagnostics logs the same values and ends in the same state.
    import daim_torchrl.algorithms.daim_metrics as daim_module

    monkeypatch.setattr(daim_module, "daim_diagnostics", lambda *args, **kwargs: {})
    other = tiny_daim()
    plain = [other.step() for _ in range(3)][-1]
    def comparable(metrics):
        return {k: "nan" if math.isnan(v) else v for k, v in metrics.items() if not k.startswith(("diag/", "time/"))}

    assert comparable(logged) == comparable(plain)
    assert torch.equal(algo.mainland.lineage["uid"], other.mainland.lineage["uid"])


def test_migration_counts_archive_drawn_island_products():
    """After lines 14-15 have drawn from the elite archives, every mainland policy that is an island product is
    found by ``descends_from``, and its descendants are too."""
    algo = tiny_daim(seed=1)
    for _ in range(4):
        algo.step()
    products = algo.lineage.uids_of("island_pg", "island_es")
    lineage = algo.mainland.lineage
    assert products.numel() > 0 and products.unique().numel() == products.numel()
    uids = torch.cat(algo.mainland.uids)
    got = descends_from(uids, lineage["uid"], lineage["parent_uid"], products)
    assert got.tolist() == reference_descends(uids, lineage["uid"], lineage["parent_uid"], products)
    assert bool(got[torch.isin(uids, products)].all())


def reference_within(env: MiningEnv, radius: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, S) from positions: an actable ore (as reference_reach) within ``radius`` and within view; and
    whether that agent's view holds two ores of one kind in one quadrant (where the density test can err)."""
    st = env.state
    rules = env.rules
    B, S = st["class"].shape
    out = torch.zeros(B, S, dtype=torch.bool)
    crowded = torch.zeros(B, S, dtype=torch.bool)
    for b in range(B):
        for s in range(S):
            c = int(st["class"][b, s])
            stage_c = int(rules.act_stage[c])
            seen = {}
            for k in range(env.num_ores):
                off = st["ore_position"][b, k] - st["position"][b, s]
                d = off.pow(2).sum().sqrt()
                kind, stage = int(st["ore_kind"][b, k]), int(st["ore_stage"][b, k])
                if stage != stage_c or stage >= env.config.num_stages or d > st["observation_radius"][b, s]:
                    continue
                q = (0 if off[1] >= 0 else 3) if off[0] >= 0 else (1 if off[1] >= 0 else 2)
                crowded[b, s] |= (kind, q) in seen
                seen[(kind, q)] = True
                if bool(rules.required[kind, stage, c]):
                    out[b, s] |= bool(d <= radius)
    return out, crowded


@pytest.mark.parametrize("problem", PROBLEMS)
def test_ore_within_the_interaction_radius_from_the_state_matches_positions(problem, override_td):
    """Read off the observation, "an actable ore within 3 units" equals the position-based truth for every agent
    whose view holds at most one ore per kind and quadrant (the documented exception), on random scenes."""
    from daim_torchrl.diagnostics import ore_within

    env, td = random_scene(problem, override_td, seed=3, spawn_radius=6.0, ore_distance_range=(2.0, 8.0))
    cfg = env.config
    values = torch.tensor(cfg.ore_values)
    got = ore_within(td[keys.OBSERVATION], td[keys.AGENT_CLASS], actable_kinds(env.rules), values, cfg.interaction_radius)
    expected, crowded = reference_within(env, cfg.interaction_radius)
    assert torch.equal(got[~crowded], expected[~crowded])
    assert 0.02 < expected[~crowded].float().mean() < 0.98  # both outcomes occur
    assert bool((got | ~expected).all())  # never a false negative
