"""Property tests: ``MiningEnv`` against the pure-Python oracle ``tests/reference_mining.py``.

Hypothesis draws a config (problem, coupling 1..3, team size, world size, speed, radii, ore counts, episode
length), a batch of 1..4 teams with random classes (teams lacking a class included), positions, observation
radii, ore positions, kinds, stages and values, sets them with ``env.reset(td)`` overrides, then drives both
implementations with the same random actions (out-of-range finite values included) for a few steps.

Coordinates come in three modes:

* ``coarse``: integers, often a few units from an ore, so agents coincide, sit exactly on an observation or
  interaction radius (3-4-5 triangles) and sit on the world edge;
* ``fine``: multiples of 1/8 (with speeds 1, 2 or 3 and actions in multiples of 1/4, every move is exact);
* ``free``: any float32 in a range a little wider than the world (the env clamps override positions).

In the two grid modes every sum, product and boundary comparison is exact in float32 and float64 alike, so
discrete outcomes (stages, counts, done flags) must agree exactly, boundaries included. In ``free`` mode the
env computes in float32 and the oracle in float64, so a distance within 1e-3 of a radius could be judged
differently by rounding alone; such draws are discarded with ``assume``.

Tolerance for continuous values: ``rtol = atol = 1e-5``. The env computes observations, rewards and fitness
in float32 (relative rounding about 6e-8 per operation, sums of at most a few dozen terms of size <= 20), the
oracle in float64, so 1e-5 is well above float32 rounding and far below any rule difference (the smallest
sensor term is 1/12 and the smallest value step 1/20 of the fitness).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.envs import MiningConfig, MiningEnv


def _load_reference():
    """Import ``tests/reference_mining.py`` whatever the pytest import mode and ``sys.path``."""
    if "reference_mining" in sys.modules:
        return sys.modules["reference_mining"]
    path = Path(__file__).resolve().parents[1] / "reference_mining.py"
    spec = importlib.util.spec_from_file_location("reference_mining", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["reference_mining"] = module
    spec.loader.exec_module(module)
    return module


ref = _load_reference()

RTOL = ATOL = 1e-5
#: In ``free`` mode, draws with a distance this close to a radius are discarded (see the module docstring).
MARGIN = 1e-3
SETTINGS = settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)

PROBLEMS = ("cooperative_mining", "common_interest_mining")


# ---------------------------------------------------------------------------------------------- strategies
@st.composite
def configs(draw) -> MiningConfig:
    problem = draw(st.sampled_from(PROBLEMS))
    coupling = draw(st.integers(1, 3))
    team_size = draw(st.integers(coupling, 2 * coupling + 3))
    world = draw(st.sampled_from([12.0, 20.0]))
    if problem == "cooperative_mining":
        ore_counts = (draw(st.integers(1, 4)),)
    else:
        ore_counts = tuple(
            draw(st.lists(st.integers(0, 2), min_size=3, max_size=3).filter(lambda c: sum(c) > 0))
        )
    overrides = dict(
        coupling=coupling,
        team_size=team_size,
        world_size=world,
        max_speed=draw(st.sampled_from([1.0, 2.0, 3.0])),
        interaction_radius=draw(st.sampled_from([1.0, 2.5, 3.0, 5.0])),
        ore_counts=ore_counts,
        max_steps=draw(st.integers(1, 4)),
        ore_distance_range=(0.0, world / 2),
        agent_reward=draw(st.sampled_from(["dense", "team", "mixed"])),
        team_reward_weight=draw(st.sampled_from([0.0, 0.25, 0.5, 1.0])),
    )
    if problem == "cooperative_mining":
        return MiningConfig.cooperative(**overrides)
    return MiningConfig.common_interest(**overrides)


def _coordinate(draw, mode: str, world: float, anchor: float | None) -> float:
    """One coordinate: absolute, or (``anchor`` given) a small offset from an ore's coordinate."""
    if mode == "coarse":
        if anchor is not None and draw(st.booleans()):
            return anchor + draw(st.integers(-5, 5))
        return float(draw(st.integers(-1, int(world) + 1)))
    if mode == "fine":
        if anchor is not None and draw(st.booleans()):
            return anchor + draw(st.integers(-40, 40)) / 8
        return draw(st.integers(-8, 8 * int(world) + 8)) / 8
    if anchor is not None and draw(st.booleans()):
        return anchor + draw(st.floats(-5.0, 5.0, width=32, allow_subnormal=False))
    return draw(st.floats(-2.0, world + 2.0, width=32, allow_subnormal=False))


def _radius(draw, mode: str) -> float:
    if mode == "free":
        return draw(st.floats(0.25, 15.0, width=32, allow_subnormal=False))
    if mode == "fine":
        return draw(st.integers(2, 120)) / 8
    return float(draw(st.sampled_from([1, 2, 3, 4, 5, 8, 10, 12])))


@st.composite
def teams(draw, cfg: MiningConfig, mode: str) -> dict:
    """One team's state as plain lists (the override values, before the env's clamping)."""
    world = cfg.world_size
    K, S = cfg.num_ores, cfg.team_size
    nk = cfg.num_kinds
    final = cfg.num_stages
    ore_pos = [(_coordinate(draw, mode, world, None), _coordinate(draw, mode, world, None)) for _ in range(K)]
    kinds = draw(st.lists(st.integers(0, nk - 1), min_size=K, max_size=K))
    stages = draw(st.lists(st.integers(0, final), min_size=K, max_size=K))
    values = None
    if draw(st.booleans()):
        values = draw(st.lists(st.sampled_from([0.5, 1.0, 2.0, 5.0, 20.0]), min_size=K, max_size=K))
    allowed = draw(st.lists(st.integers(0, 2), min_size=1, max_size=3, unique=True))  # may lack classes
    classes = draw(st.lists(st.sampled_from(sorted(allowed)), min_size=S, max_size=S))
    positions = []
    for _ in range(S):
        anchor = draw(st.sampled_from(ore_pos)) if draw(st.booleans()) else (None, None)
        positions.append(
            (_coordinate(draw, mode, world, anchor[0]), _coordinate(draw, mode, world, anchor[1]))
        )
    radii = [_radius(draw, mode) for _ in range(S)]
    return dict(
        classes=classes,
        positions=positions,
        radii=radii,
        ore_pos=ore_pos,
        kinds=kinds,
        stages=stages,
        values=values,
    )


def _action_component(draw, mode: str) -> float:
    if mode == "free":
        return draw(st.floats(-3.0, 3.0, width=32, allow_subnormal=False))
    return draw(st.integers(-6, 6)) / 4  # multiples of 1/4 in [-1.5, 1.5]: exact moves, clipping exercised


@st.composite
def actions(draw, cfg: MiningConfig, num_envs: int, mode: str) -> list:
    """Actions (num_envs, team_size, 3); the fire component is positive 3 times in 4."""
    out = []
    for _ in range(num_envs):
        row = []
        for _ in range(cfg.team_size):
            dx, dy = _action_component(draw, mode), _action_component(draw, mode)
            if draw(st.integers(0, 3)) == 0:
                fire = draw(st.sampled_from([0.0, -0.5, -2.0]))
            else:
                fire = draw(st.sampled_from([1.0, 0.25, 5.0, 1e-6]))
            row.append([dx, dy, fire])
        out.append(row)
    return out


@st.composite
def scenarios(draw):
    cfg = draw(configs())
    mode = draw(st.sampled_from(["coarse", "fine", "free"]))
    num_envs = draw(st.integers(1, 4))
    rows = [draw(teams(cfg, mode)) for _ in range(num_envs)]
    n_steps = draw(st.integers(1, 4))
    acts = [draw(actions(cfg, num_envs, mode)) for _ in range(n_steps)]
    return cfg, mode, rows, acts


# ---------------------------------------------------------------------------------------------- helpers
def _f32(x: float) -> float:
    return ref.to_float32(x)


def _clamp(x: float, world: float) -> float:
    return min(max(_f32(x), 0.0), world)


def reference_state(cfg: MiningConfig, row: dict) -> ref.State:
    """The state the env must hold after the override reset: float32 values, positions clamped to the world,
    values from the preset when only kinds are given."""
    w = cfg.world_size
    agents = [
        ref.Agent(cls, _clamp(x, w), _clamp(y, w), _f32(r))
        for cls, (x, y), r in zip(row["classes"], row["positions"], row["radii"], strict=True)
    ]
    values = row["values"] or [cfg.ore_values[k] for k in row["kinds"]]
    ores = [
        ref.Ore(_clamp(x, w), _clamp(y, w), k, s, _f32(v))
        for (x, y), k, s, v in zip(row["ore_pos"], row["kinds"], row["stages"], values, strict=True)
    ]
    return ref.State(agents, ores)


def override_td(cfg: MiningConfig, rows: list[dict]) -> TensorDict:
    B, S, K = len(rows), cfg.team_size, cfg.num_ores
    ores = {
        "position": torch.tensor([r["ore_pos"] for r in rows], dtype=torch.float32).reshape(B, K, 2),
        "kind": torch.tensor([r["kinds"] for r in rows], dtype=torch.long).reshape(B, K),
        "stage": torch.tensor([r["stages"] for r in rows], dtype=torch.long).reshape(B, K),
    }
    if all(r["values"] is not None for r in rows):
        ores["value"] = torch.tensor([r["values"] for r in rows], dtype=torch.float32)
    elif any(r["values"] is not None for r in rows):
        ores["value"] = torch.tensor(
            [r["values"] or [cfg.ore_values[k] for k in r["kinds"]] for r in rows], dtype=torch.float32
        )
    agents = {
        "class": torch.tensor([r["classes"] for r in rows], dtype=torch.long),
        "position": torch.tensor([r["positions"] for r in rows], dtype=torch.float32),
        "observation_radius": torch.tensor([r["radii"] for r in rows], dtype=torch.float32),
    }
    return TensorDict(
        {
            keys.AGENTS: TensorDict(agents, batch_size=(B, S)),
            keys.ORES: TensorDict(ores, batch_size=(B, K)),
        },
        batch_size=(B,),
    )


def near_boundary(cfg: MiningConfig, state: ref.State) -> bool:
    """Whether a distance of ``state`` lies within ``MARGIN`` of a radius it is compared with."""
    for me in state.agents:
        for other in state.agents:
            if other is not me:
                d = ref.distance(me.x, me.y, other.x, other.y)
                if abs(d - me.radius) < MARGIN:
                    return True
        for ore in state.ores:
            d = ref.distance(me.x, me.y, ore.x, ore.y)
            if abs(d - me.radius) < MARGIN or abs(d - cfg.interaction_radius) < MARGIN:
                return True
    return False


def agent_rewards(cfg: MiningConfig, result) -> list[float]:
    """The oracle's ``("agents", "reward")`` for ``cfg.agent_reward``, one agent at a time, from its dense
    rewards r_d and its team reward."""
    w = cfg.team_reward_weight
    out = []
    for r_d in result.dense_rewards:
        if cfg.agent_reward == "dense":
            out.append(r_d)
        elif cfg.agent_reward == "team":
            out.append(result.team_reward)
        else:
            out.append((1 - w) * r_d + w * result.team_reward)
    return out


def close(got: torch.Tensor, expected, what: str) -> None:
    expected = torch.as_tensor(expected, dtype=torch.float64).reshape(got.shape)
    torch.testing.assert_close(got.double(), expected, rtol=RTOL, atol=ATOL, msg=lambda m: f"{what}: {m}")


def check_state(td: TensorDict, states: list[ref.State], what: str) -> None:
    """Compare the state keys of ``td`` with the reference states, row by row."""
    for b, s in enumerate(states):
        assert td[keys.AGENT_CLASS][b].tolist() == [a.cls for a in s.agents], what
        close(td[keys.AGENT_POSITION][b], [[a.x, a.y] for a in s.agents], f"{what} agent position row {b}")
        close(td[keys.OBSERVATION_RADIUS][b], [a.radius for a in s.agents], f"{what} radius row {b}")
        close(td[keys.ORE_POSITION][b], [[o.x, o.y] for o in s.ores], f"{what} ore position row {b}")
        assert td[keys.ORE_KIND][b].tolist() == [o.kind for o in s.ores], f"{what} ore kind row {b}"
        assert td[keys.ORE_STAGE][b].tolist() == [o.stage for o in s.ores], f"{what} ore stage row {b}"
        close(td[keys.ORE_VALUE][b], [o.value for o in s.ores], f"{what} ore value row {b}")


def run_scenario(cfg, mode, rows, acts) -> None:
    states = [reference_state(cfg, r) for r in rows]
    if mode == "free":
        assume(not any(near_boundary(cfg, s) for s in states))
    B = len(rows)
    env = MiningEnv(cfg, num_envs=B, seed=0)
    td = env.reset(override_td(cfg, rows))

    check_state(td, states, "reset")
    close(td[keys.OBSERVATION], [ref.observe(cfg, s) for s in states], "reset observation")
    close(td[keys.TEAM_FITNESS], [[ref.fitness(cfg, s)] for s in states], "reset fitness")
    close(td[keys.CLASS_FITNESS], [[0.0] * 3 for _ in states], "reset class fitness")
    close(td[keys.TEAM_REWARD], [[0.0] for _ in states], "reset team reward")

    for t, action in enumerate(acts):
        results = [ref.step(cfg, s, a) for s, a in zip(states, action, strict=True)]
        states = [r.state for r in results]
        if mode == "free":
            assume(not any(near_boundary(cfg, s) for s in states))
        td = td.clone()
        td.set(keys.ACTION, torch.tensor(action, dtype=torch.float32))
        nxt = env.step(td)[keys.NEXT]
        what = f"step {t}"
        check_state(nxt, states, what)
        close(nxt[keys.OBSERVATION], [r.observations for r in results], f"{what} observation")
        close(nxt[keys.AGENT_REWARD], [agent_rewards(cfg, r) for r in results], f"{what} {cfg.agent_reward} reward")
        close(nxt[keys.TEAM_REWARD], [[r.team_reward] for r in results], f"{what} team reward")
        close(nxt[keys.TEAM_FITNESS], [[r.fitness] for r in results], f"{what} fitness")
        assert nxt[keys.CLASS_FITNESS].tolist() == [r.class_fitness for r in results], f"{what} class fitness"
        assert nxt[keys.AGENT_IN_RANGE].tolist() == [r.in_range for r in results], f"{what} in range"
        assert nxt[keys.TERMINATED].reshape(B).tolist() == [r.terminated for r in results], (
            f"{what} terminated"
        )
        assert nxt[keys.TRUNCATED].reshape(B).tolist() == [r.truncated for r in results], f"{what} truncated"
        done = [r.terminated or r.truncated for r in results]
        assert nxt[keys.DONE].reshape(B).tolist() == done, f"{what} done"
        td = nxt


# ---------------------------------------------------------------------------------------------- tests
@SETTINGS
@given(scenarios())
def test_env_matches_reference(scenario):
    """Observations, agents' rewards (dense, team or mixed), team rewards, state, fitness, class fitness and done flags agree with the
    oracle at reset and after every step, for random states and actions of both problems."""
    run_scenario(*scenario)


@st.composite
def crowded_scenarios(draw):
    """Every agent on or next to one ore (coarse grid, all agents firing): many transitions and coincidences."""
    cfg = draw(configs())
    num_envs = draw(st.integers(1, 3))
    rows = []
    for _ in range(num_envs):
        row = draw(teams(cfg, "coarse"))
        ox, oy = row["ore_pos"][0]
        row["positions"] = [
            (ox + draw(st.integers(-1, 1)), oy + draw(st.integers(-1, 1))) for _ in range(cfg.team_size)
        ]
        needed = ref.required_classes(cfg, row["kinds"][0], row["stages"][0])
        if needed and draw(st.booleans()):  # give the team (close to) what ore 0 needs
            slots = [cls for cls in needed for _ in range(cfg.coupling)][: cfg.team_size]
            row["classes"] = slots + row["classes"][len(slots) :]
        rows.append(row)
    n_steps = draw(st.integers(1, 3))
    acts = []
    for _ in range(n_steps):
        acts.append(
            [
                [
                    [
                        draw(st.sampled_from([0.0, 0.0, 0.5, -1.0])),
                        draw(st.sampled_from([0.0, 0.0, -0.5, 1.0])),
                        1.0,
                    ]
                    for _ in range(cfg.team_size)
                ]
                for _ in range(num_envs)
            ]
        )
    return cfg, "coarse", rows, acts


@SETTINGS
@given(crowded_scenarios())
def test_env_matches_reference_crowded(scenario):
    """Same comparison, with whole teams crowded on one ore so that couplings are met often."""
    run_scenario(*scenario)


@pytest.mark.parametrize("problem", PROBLEMS)
def test_reference_differs_from_a_broken_rule(problem):
    """Sanity check of the oracle itself: c agents of the required class at a fresh ore advance it, c - 1 do
    not (so the property tests can tell a rule apart)."""
    cfg = (MiningConfig.cooperative if problem == "cooperative_mining" else MiningConfig.common_interest)(
        coupling=2, team_size=2
    )
    kind = 0
    cls = 0  # CM rover / CIM excavator: both advance a fresh ore of kind 0
    state = ref.State(
        [ref.Agent(cls, 50.0, 50.0, 10.0), ref.Agent(cls, 51.0, 50.0, 10.0)],
        [ref.Ore(50.0, 51.0, kind, 0, 1.0)],
    )
    fire = [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]
    assert ref.step(cfg, state, fire).state.ores[0].stage == 1
    one = [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]
    assert ref.step(cfg, state, one).state.ores[0].stage == 0


@pytest.mark.parametrize("agent_reward", ["dense", "team", "mixed"])
@pytest.mark.parametrize("problem", PROBLEMS)
def test_agent_reward_modes_match_reference(problem, agent_reward):
    """Each ``agent_reward`` mode on a fixed scenario where one team refines an ore (team reward > 0) and the
    other only moves (dense reward > 0, team reward 0), so that the three modes give three different answers."""
    preset = MiningConfig.cooperative if problem == "cooperative_mining" else MiningConfig.common_interest
    cfg = preset(coupling=2, team_size=4, world_size=20.0, agent_reward=agent_reward, team_reward_weight=0.25)
    final = cfg.num_stages - 1
    refiner = 2
    K = cfg.num_ores
    row = dict(
        classes=[refiner, refiner, 0, 1],
        positions=[(10.0, 10.0), (10.0, 11.0), (4.0, 4.0), (16.0, 4.0)],
        radii=[8.0] * 4,
        ore_pos=[(10.0, 10.0)] + [(2.0 + 4 * k, 18.0) for k in range(K - 1)],
        kinds=[0] * K,
        stages=[final] + [0] * (K - 1),
        values=None,
    )
    idle = dict(row, positions=[(4.0, 10.0), (4.0, 11.0), (4.0, 4.0), (16.0, 4.0)])
    fire = [[0.0, 0.0, 1.0]] * 4
    run_scenario(cfg, "coarse", [row, idle], [[fire, fire]])
    results = [ref.step(cfg, reference_state(cfg, r), fire) for r in (row, idle)]
    assert results[0].team_reward > 0 and results[1].team_reward == 0
    assert any(d > 0 for d in results[1].dense_rewards)
