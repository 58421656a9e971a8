"""Hand-built tests of every coupling rule and sensor value of ``MiningEnv`` (issue 2, "Precise rules").

Each test builds an exact state with ``env.reset(td)`` overrides, steps with hand-written actions and checks
the exact outcome under ``"next"``. All coordinates are small dyadic numbers, so every distance used here is
exact in float32 and values are compared with a tolerance of 1e-6 only for the divisions 1/d and v/d.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.envs import MiningConfig, MiningEnv

CM = "cooperative_mining"
CIM = "common_interest_mining"
# CM classes / stages
ROVER, CM_EXC, CM_REF = 0, 1, 2
# CIM classes / kinds
EXC, DRL, REF = 0, 1, 2
IRON, CALCITE, GOLD = 0, 1, 2

FIRE = (0.0, 0.0, 1.0)
IDLE = (0.0, 0.0, 0.0)
TOL = dict(rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------------------------------------- helpers
def build(problem: str, agents, ores, *, coupling: int | None = None, **overrides):
    """Env and reset tensordict for one team (or several: ``agents``/``ores`` as lists of rows).

    ``agents``: ``(cls, x, y)`` or ``(cls, x, y, radius)`` (default radius 10); ``ores``: ``(x, y, kind, stage)``
    or ``(x, y, kind, stage, value)`` (default: the preset's value of the kind). ``coupling`` defaults to
    ``min(2, team size)``.
    """
    rows_a = agents if isinstance(agents[0], list) else [agents]
    rows_o = ores if isinstance(ores[0], list) else [ores] * len(rows_a)
    B, S, K = len(rows_a), len(rows_a[0]), len(rows_o[0])
    coupling = min(2, S) if coupling is None else coupling
    preset = MiningConfig.cooperative if problem == CM else MiningConfig.common_interest
    kinds0 = [o[2] for o in rows_o[0]]
    counts = (K,) if problem == CM else tuple(kinds0.count(k) for k in range(3))
    cfg = preset(coupling=coupling, team_size=S, ore_counts=counts, **overrides)
    env = MiningEnv(cfg, num_envs=B, seed=0)
    radius = [[a[3] if len(a) > 3 else 10.0 for a in row] for row in rows_a]
    ore_td = {
        "position": torch.tensor([[o[:2] for o in row] for row in rows_o], dtype=torch.float32),
        "kind": torch.tensor([[o[2] for o in row] for row in rows_o]),
        "stage": torch.tensor([[o[3] for o in row] for row in rows_o]),
    }
    if any(len(o) > 4 for o in rows_o[0]):
        ore_td["value"] = torch.tensor([[o[4] for o in row] for row in rows_o], dtype=torch.float32)
    td = TensorDict(
        {
            keys.AGENTS: TensorDict(
                {
                    "class": torch.tensor([[a[0] for a in row] for row in rows_a]),
                    "position": torch.tensor([[a[1:3] for a in row] for row in rows_a], dtype=torch.float32),
                    "observation_radius": torch.tensor(radius, dtype=torch.float32),
                },
                batch_size=(B, S),
            ),
            keys.ORES: TensorDict(ore_td, batch_size=(B, K)),
        },
        batch_size=(B,),
    )
    return env, env.reset(td)


def step(env: MiningEnv, td: TensorDict, actions) -> TensorDict:
    """Step with per-agent actions (one team: list of triples; several: list of rows); returns ``"next"``."""
    acts = actions if isinstance(actions[0][0], (list, tuple)) else [actions]
    td = td.clone()
    td.set(keys.ACTION, torch.tensor(acts, dtype=torch.float32))
    return env.step(td)[keys.NEXT]


def stages(td: TensorDict, row: int = 0) -> list[int]:
    return td[keys.ORE_STAGE][row].tolist()


def class_fitness(td: TensorDict, row: int = 0) -> list[float]:
    return td[keys.CLASS_FITNESS][row].tolist()


def agent_slot(cls: int, q: int) -> int:
    return 4 * cls + q


def ore_slot(kind: int, q: int) -> int:
    return 12 + 4 * kind + q


def ring(cls: int, n: int, x: float = 50.0, y: float = 50.0):
    """``n`` agents of ``cls`` within 2 of (x, y) (interaction radius 3), at distinct points."""
    offsets = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0), (2.0, 0.0), (0.0, 2.0)]
    return [(cls, x + dx, y + dy) for dx, dy in offsets[:n]]


#: (problem, kind, stage, class that advances it alone)
SINGLE_CLASS_RULES = [
    (CM, 0, 0, ROVER),
    (CM, 0, 1, CM_EXC),
    (CM, 0, 2, CM_REF),
    (CIM, IRON, 0, EXC),
    (CIM, CALCITE, 0, DRL),
    (CIM, IRON, 1, REF),
    (CIM, CALCITE, 1, REF),
    (CIM, GOLD, 1, REF),
]


# ---------------------------------------------------------------------------------------------- coupling
def in_range(td: TensorDict, row: int = 0) -> list[float]:
    return td[keys.AGENT_IN_RANGE][row].tolist()


def test_in_range_marks_the_agents_whose_firing_would_count():
    """``("agents", "in_range")`` is 1 for an agent within the interaction radius (after moving) of an ore at a
    stage its class acts on, fired or not and whether or not the coupling is met; 0 for the wrong class, out of
    range, or an ore past its class's stage; 0 at reset."""
    agents = [(ROVER, 52.0, 50.0), (CM_EXC, 50.0, 52.0), (ROVER, 54.0, 50.0)]  # distances 2, 2, 4
    env, td = build(CM, agents, [(50.0, 50.0, 0, 0)], coupling=2)
    assert in_range(td) == [0.0, 0.0, 0.0]
    nxt = step(env, td, [IDLE, FIRE, IDLE])
    assert in_range(nxt) == [1.0, 0.0, 0.0]  # only the rover in range; the excavator's stage is next
    assert stages(nxt) == [0]
    moved = step(env, td, [IDLE, IDLE, (-1.0, 0.0, 0.0)])  # the far rover moves 1 unit to distance 3 (inclusive)
    assert in_range(moved) == [1.0, 0.0, 1.0]
    # two firing rovers advance the ore to the excavators' stage: judged on the stage at the start of the step
    env, td = build(CM, [(ROVER, 52.0, 50.0), (ROVER, 48.0, 50.0), (CM_EXC, 50.0, 52.0)], [(50.0, 50.0, 0, 0)],
                    coupling=2)
    nxt = step(env, td, [FIRE, FIRE, IDLE])
    assert stages(nxt) == [1] and in_range(nxt) == [1.0, 1.0, 0.0]
    after = step(env, nxt, [IDLE, IDLE, IDLE])
    assert in_range(after) == [0.0, 0.0, 1.0]
    # a refined ore needs no class
    env, td = build(CM, agents, [(50.0, 50.0, 0, 3)], coupling=2)
    assert in_range(step(env, td, [FIRE, FIRE, FIRE])) == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("coupling", [1, 2, 3])
@pytest.mark.parametrize(("problem", "kind", "stage", "cls"), SINGLE_CLASS_RULES)
def test_c_agents_of_the_required_class_advance_the_ore(problem, kind, stage, cls, coupling):
    """c firing agents of the required class within the interaction radius advance the ore by one stage and
    add 1 to that class's class fitness."""
    env, td = build(problem, ring(cls, coupling), [(50.0, 50.0, kind, stage)], coupling=coupling)
    nxt = step(env, td, [FIRE] * coupling)
    assert stages(nxt) == [stage + 1]
    expected = [0.0, 0.0, 0.0]
    expected[cls] = 1.0
    assert class_fitness(nxt) == expected


@pytest.mark.parametrize("coupling", [2, 3])
@pytest.mark.parametrize(("problem", "kind", "stage", "cls"), SINGLE_CLASS_RULES)
def test_c_minus_one_agents_do_nothing(problem, kind, stage, cls, coupling):
    """c - 1 firing agents of the required class (plus idle ones of that class) do not advance the ore."""
    agents = ring(cls, coupling)
    env, td = build(problem, agents, [(50.0, 50.0, kind, stage)], coupling=coupling)
    nxt = step(env, td, [FIRE] * (coupling - 1) + [IDLE])
    assert stages(nxt) == [stage]
    assert class_fitness(nxt) == [0.0, 0.0, 0.0]
    assert nxt[keys.TEAM_REWARD].item() == 0.0


@pytest.mark.parametrize(("problem", "kind", "stage", "cls"), SINGLE_CLASS_RULES)
def test_agents_of_the_wrong_class_do_nothing(problem, kind, stage, cls):
    """c firing agents of every other class (2c agents in all) do not advance the ore."""
    c = 2
    agents = []
    for other in range(3):
        if other != cls:
            agents += ring(other, c)
    agents = [(a[0], 50.0 + 0.5 * i, 50.0) for i, a in enumerate(agents)]  # all within 2 of the ore
    env, td = build(problem, agents, [(50.0, 50.0, kind, stage)], coupling=c)
    nxt = step(env, td, [FIRE] * len(agents))
    assert stages(nxt) == [stage]
    assert class_fitness(nxt) == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("fire", [0.0, -0.5, -1.0, -7.0])
@pytest.mark.parametrize(("problem", "kind", "stage", "cls"), SINGLE_CLASS_RULES[:4])
def test_agents_in_range_not_firing_do_nothing(problem, kind, stage, cls, fire):
    """Agents in range whose fire component is <= 0 (0 exactly included) do not count."""
    env, td = build(problem, ring(cls, 2), [(50.0, 50.0, kind, stage)], coupling=2)
    nxt = step(env, td, [(0.0, 0.0, fire)] * 2)
    assert stages(nxt) == [stage]
    nxt = step(env, td, [(0.0, 0.0, fire), FIRE])
    assert stages(nxt) == [stage]


@pytest.mark.parametrize("fire", [1e-6, 0.5, 1.0, 3.0])
def test_any_positive_fire_counts(fire):
    """A fire component > 0 fires, however small, and out-of-range values are clipped, not refused."""
    env, td = build(CM, ring(ROVER, 2), [(50.0, 50.0, 0, 0)], coupling=2)
    nxt = step(env, td, [(0.0, 0.0, fire)] * 2)
    assert stages(nxt) == [1]


def test_interaction_radius_boundary_is_inclusive():
    """An agent at raw distance exactly interaction_radius counts; one a quarter unit beyond does not."""
    on = [(ROVER, 53.0, 50.0), (ROVER, 50.0, 47.0)]  # distance 3.0 = interaction_radius
    env, td = build(CM, on, [(50.0, 50.0, 0, 0)], coupling=2, interaction_radius=3.0)
    assert stages(step(env, td, [FIRE, FIRE])) == [1]
    beyond = [(ROVER, 53.0, 50.0), (ROVER, 50.0, 46.75)]
    env, td = build(CM, beyond, [(50.0, 50.0, 0, 0)], coupling=2, interaction_radius=3.0)
    assert stages(step(env, td, [FIRE, FIRE])) == [0]
    diagonal = [(ROVER, 53.0, 54.0), (ROVER, 46.0, 47.0)]  # (3, 4) and (-4, -3): distance exactly 5
    env, td = build(CM, diagonal, [(50.0, 50.0, 0, 0)], coupling=2, interaction_radius=5.0)
    assert stages(step(env, td, [FIRE, FIRE])) == [1]
    env, td = build(CM, diagonal, [(50.0, 50.0, 0, 0)], coupling=2, interaction_radius=4.875)
    assert stages(step(env, td, [FIRE, FIRE])) == [0]


def test_interaction_is_judged_after_moving():
    """Agents that move into range during the step count; agents that move out of range do not."""
    far = [(ROVER, 54.0, 50.0), (ROVER, 46.0, 50.0)]  # distance 4 > 3, one 2-unit move brings them to 2
    env, td = build(CM, far, [(50.0, 50.0, 0, 0)], coupling=2, max_speed=2.0)
    assert stages(step(env, td, [(-1.0, 0.0, 1.0), (1.0, 0.0, 1.0)])) == [1]
    near = [(ROVER, 52.0, 50.0), (ROVER, 48.0, 50.0)]
    env, td = build(CM, near, [(50.0, 50.0, 0, 0)], coupling=2, max_speed=2.0)
    assert stages(step(env, td, [(1.0, 0.0, 1.0), (-1.0, 0.0, 1.0)])) == [0]  # moved to distance 4


@pytest.mark.parametrize("coupling", [1, 2, 3])
def test_gold_needs_excavators_and_drillers_in_the_same_step(coupling):
    """Gold advances only when c excavators and c drillers fire at it in the same step: c excavators alone,
    c drillers alone, c excavators with c-1 drillers, and excavators one step then drillers the next all do
    nothing; both together add 1 to excavators' and 1 to drillers' class fitness."""
    c = coupling
    agents = ring(EXC, c) + ring(DRL, c, 50.5, 50.5)
    n = len(agents)
    ore = [(50.0, 50.0, GOLD, 0)]
    exc_only = [FIRE] * c + [IDLE] * c
    drl_only = [IDLE] * c + [FIRE] * c
    env, td = build(CIM, agents, ore, coupling=c)
    assert stages(step(env, td, exc_only)) == [0]
    assert stages(step(env, td, drl_only)) == [0]
    if c > 1:
        assert stages(step(env, td, [FIRE] * c + [FIRE] * (c - 1) + [IDLE])) == [0]
    t1 = step(env, td, exc_only)
    t2 = step(env, t1, drl_only)
    t3 = step(env, t2, exc_only)
    assert stages(t1) == stages(t2) == stages(t3) == [0]
    assert class_fitness(t3) == [0.0, 0.0, 0.0]
    both = step(env, t3, [FIRE] * n)
    assert stages(both) == [1]
    assert class_fitness(both) == [1.0, 1.0, 0.0]
    assert both[keys.TEAM_REWARD].item() == 0.0  # extracted, not refined yet


def test_gold_is_refined_by_refiners_only():
    """Extracted gold is refined by c refiners alone (no excavator or driller needed) and then counts 20."""
    env, td = build(CIM, ring(REF, 2), [(50.0, 50.0, GOLD, 1), (80.0, 80.0, IRON, 0)], coupling=2)
    nxt = step(env, td, [FIRE, FIRE])
    assert stages(nxt) == [2, 0]
    assert class_fitness(nxt) == [0.0, 0.0, 1.0]
    torch.testing.assert_close(nxt[keys.TEAM_FITNESS], torch.tensor([[20.0 / 25.0]]), **TOL)


@pytest.mark.parametrize(
    ("problem", "kind", "stage", "cls"),
    [
        (CM, 0, 0, CM_REF),  # refiner at a fresh ore
        (CM, 0, 0, CM_EXC),  # excavator at a fresh (unmarked) ore
        (CM, 0, 1, ROVER),  # rovers do not act on marked ores
        (CM, 0, 1, CM_REF),  # refiner at a marked (not excavated) ore
        (CM, 0, 2, ROVER),
        (CM, 0, 2, CM_EXC),
        (CIM, IRON, 0, REF),  # refiner at fresh iron
        (CIM, GOLD, 0, REF),
        (CIM, IRON, 1, EXC),  # excavator at extracted iron
        (CIM, CALCITE, 1, DRL),
        (CIM, IRON, 0, DRL),  # drillers do not extract iron
        (CIM, CALCITE, 0, EXC),  # excavators do not extract calcite
    ],
)
def test_stages_go_in_order(problem, kind, stage, cls):
    """A class acting on an ore that is not at its stage does nothing (no skipping, no repeating)."""
    env, td = build(problem, ring(cls, 3), [(50.0, 50.0, kind, stage)], coupling=2)
    nxt = step(env, td, [FIRE] * 3)
    assert stages(nxt) == [stage]
    assert class_fitness(nxt) == [0.0, 0.0, 0.0]


@pytest.mark.parametrize(("problem", "final", "kind"), [(CM, 3, 0), (CIM, 2, IRON), (CIM, 2, GOLD)])
def test_refined_ores_never_move_back_or_transition_again(problem, final, kind):
    """A refined ore stays refined for the whole episode while every class fires on it in strength."""
    agents = ring(0, 3) + ring(1, 3, 50.5, 50.0) + ring(2, 3, 50.0, 50.5)
    env, td = build(problem, agents, [(50.0, 50.0, kind, final)], coupling=2, max_steps=5)
    torch.testing.assert_close(td[keys.TEAM_FITNESS], torch.tensor([[1.0]]))
    for _ in range(5):
        td = step(env, td, [FIRE] * len(agents))
        assert stages(td) == [final]
        assert class_fitness(td) == [0.0, 0.0, 0.0]
        assert td[keys.TEAM_REWARD].item() == 0.0
        assert td[keys.TERMINATED].item()


@pytest.mark.parametrize(
    ("problem", "kind", "stage", "expected_stage", "expected_cf"),
    [
        (CM, 0, 0, 1, [1.0, 0.0, 0.0]),  # rovers, excavators, refiners at a fresh ore: marked only
        (CM, 0, 1, 2, [0.0, 1.0, 0.0]),  # all at a marked ore: excavated only
        (CIM, IRON, 0, 1, [1.0, 0.0, 0.0]),  # excavators + refiners at fresh iron: extracted only
        (CIM, GOLD, 0, 1, [1.0, 1.0, 0.0]),
    ],
)
def test_at_most_one_transition_per_ore_per_step(problem, kind, stage, expected_stage, expected_cf):
    """With every class present and firing, an ore advances one stage, judged on its start-of-step stage,
    and only the class(es) of that transition gain class fitness."""
    agents = ring(0, 2) + ring(1, 2, 50.5, 50.0) + ring(2, 2, 50.0, 50.5)
    env, td = build(problem, agents, [(50.0, 50.0, kind, stage)], coupling=2)
    nxt = step(env, td, [FIRE] * len(agents))
    assert stages(nxt) == [expected_stage]
    assert class_fitness(nxt) == expected_cf


def test_one_agent_counts_towards_several_ores():
    """c rovers within range of two fresh ores advance both in one step; rover class fitness +2."""
    agents = [(ROVER, 50.0, 50.0), (ROVER, 50.0, 50.5)]
    ores = [(48.0, 50.0, 0, 0), (52.0, 50.0, 0, 0), (60.0, 50.0, 0, 0)]  # third is out of range
    env, td = build(CM, agents, ores, coupling=2)
    nxt = step(env, td, [FIRE, FIRE])
    assert stages(nxt) == [1, 1, 0]
    assert class_fitness(nxt) == [2.0, 0.0, 0.0]


def test_teams_of_different_composition_in_one_batch():
    """Class ids are per row: the row with rovers marks its ore, the row without rovers does not."""
    rows = [ring(ROVER, 2), ring(CM_REF, 2)]
    env, td = build(CM, rows, [(50.0, 50.0, 0, 0)], coupling=2)
    assert env.batch_size == (2,)
    nxt = step(env, td, [[FIRE, FIRE], [FIRE, FIRE]])
    assert stages(nxt, 0) == [1]
    assert stages(nxt, 1) == [0]
    assert nxt[keys.CLASS_FITNESS].tolist() == [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]


# ---------------------------------------------------------------------------------------------- episode
def test_full_cm_episode_class_fitness_and_termination():
    """Rovers, then excavators, then refiners take one ore to refined: class fitness [1, 1, 1], phi 1,
    terminated at the last transition (not before), root reward 1 at that step only."""
    agents = ring(ROVER, 2) + ring(CM_EXC, 2, 50.5, 50.0) + ring(CM_REF, 2, 50.0, 50.5)
    env, td = build(CM, agents, [(50.0, 50.0, 0, 0)], coupling=2)
    plans = [[FIRE] * 2 + [IDLE] * 4, [IDLE] * 2 + [FIRE] * 2 + [IDLE] * 2, [IDLE] * 4 + [FIRE] * 2]
    for t, plan in enumerate(plans):
        td = step(env, td, plan)
        assert stages(td) == [t + 1]
        assert td[keys.TERMINATED].item() == (t == 2)
        assert td[keys.DONE].item() == (t == 2)
        assert not td[keys.TRUNCATED].item()
        assert td[keys.TEAM_REWARD].item() == (1.0 if t == 2 else 0.0)
    assert class_fitness(td) == [1.0, 1.0, 1.0]
    assert td[keys.TEAM_FITNESS].item() == 1.0


def test_root_rewards_sum_to_final_phi_minus_reset_phi():
    """Sum over an episode of the root reward equals phi at the end minus phi at reset (here phi0 = 5/35)."""
    agents = ring(EXC, 2) + ring(DRL, 2, 50.5, 50.0) + ring(REF, 2, 50.0, 50.5)
    ores = [(50.0, 50.0, GOLD, 0), (50.0, 51.0, IRON, 0), (20.0, 20.0, CALCITE, 2), (80.0, 80.0, CALCITE, 0)]
    env, td = build(CIM, agents, ores, coupling=2, max_steps=4)
    phi0 = td[keys.TEAM_FITNESS].item()
    assert phi0 == pytest.approx(5.0 / 35.0, abs=1e-6)
    plans = [[FIRE] * 4 + [IDLE] * 2, [IDLE] * 4 + [FIRE] * 2, [FIRE] * 6, [FIRE] * 6]
    total = 0.0
    rewards = []
    for plan in plans:
        td = step(env, td, plan)
        rewards.append(td[keys.TEAM_REWARD].item())
        total += rewards[-1]
    assert stages(td) == [2, 2, 2, 0]
    phi = td[keys.TEAM_FITNESS].item()
    assert phi == pytest.approx(30.0 / 35.0, abs=1e-6)
    assert total == pytest.approx(phi - phi0, abs=1e-6)
    assert rewards == pytest.approx([0.0, 25.0 / 35.0, 0.0, 0.0], abs=1e-6)
    assert class_fitness(td) == [2.0, 1.0, 2.0]  # gold (exc + drl), iron (exc); refine gold, refine iron
    assert td[keys.TRUNCATED].item() and not td[keys.TERMINATED].item()


def test_terminated_and_truncated_both_true_when_refined_at_the_last_step():
    """All ores refined at step max_steps: terminated, truncated and done are all true."""
    env, td = build(CM, ring(CM_REF, 2), [(50.0, 50.0, 0, 2)], coupling=2, max_steps=2)
    td = step(env, td, [IDLE, IDLE])
    assert not td[keys.TERMINATED].item() and not td[keys.TRUNCATED].item() and not td[keys.DONE].item()
    td = step(env, td, [FIRE, FIRE])
    assert td[keys.TERMINATED].item() and td[keys.TRUNCATED].item() and td[keys.DONE].item()
    assert td[keys.TERMINATED].shape == td[keys.TRUNCATED].shape == (1, 1)


def test_truncated_at_max_steps_only():
    """truncated is false before step max_steps and true at it; terminated stays false with ores left."""
    env, td = build(CM, ring(ROVER, 1), [(10.0, 10.0, 0, 0)], coupling=1, max_steps=3)
    flags = []
    for _ in range(3):
        td = step(env, td, [IDLE])
        flags.append((td[keys.TERMINATED].item(), td[keys.TRUNCATED].item(), td[keys.DONE].item()))
    assert flags == [(False, False, False), (False, False, False), (False, True, True)]


# ---------------------------------------------------------------------------------------------- sensors
def obs_of(td: TensorDict, agent: int, row: int = 0) -> torch.Tensor:
    return td[keys.OBSERVATION][row, agent]


def expected_obs(obs_dim: int, entries: dict[int, float]) -> torch.Tensor:
    out = torch.zeros(obs_dim)
    for i, v in entries.items():
        out[i] = v
    return out


def test_agent_sensor_quadrants_off_axis():
    """One neighbour per quadrant, at distance 5 (3-4-5 offsets): 1/5 in slot class*4 + quadrant."""
    agents = [
        (ROVER, 50.0, 50.0),
        (CM_EXC, 53.0, 54.0),  # dx>0, dy>0: q0
        (CM_REF, 47.0, 54.0),  # dx<0, dy>0: q1
        (ROVER, 46.0, 47.0),  # dx<0, dy<0: q2
        (CM_EXC, 54.0, 47.0),  # dx>0, dy<0: q3
    ]
    _, td = build(CM, agents, [(90.0, 90.0, 0, 0)])
    expected = expected_obs(
        16,
        {
            agent_slot(CM_EXC, 0): 0.2,
            agent_slot(CM_REF, 1): 0.2,
            agent_slot(ROVER, 2): 0.2,
            agent_slot(CM_EXC, 3): 0.2,
        },
    )
    torch.testing.assert_close(obs_of(td, 0), expected, **TOL)


def test_agent_sensor_quadrants_on_axes():
    """Offsets on the axes: dx=0,dy>0 -> q0; dx>0,dy=0 -> q0; dx<0,dy=0 -> q1; dx=0,dy<0 -> q3; and the
    same offsets seen from the other side (dx<0,dy=0 -> q1, dx=0,dy<0 -> q3 ...)."""
    agents = [
        (ROVER, 50.0, 50.0),
        (CM_EXC, 50.0, 52.0),  # (0, 2): q0, 1/2
        (CM_EXC, 54.0, 50.0),  # (4, 0): q0, 1/4
        (CM_REF, 45.0, 50.0),  # (-5, 0): q1, 1/5
        (CM_REF, 50.0, 42.0),  # (0, -8): q3, 1/8
    ]
    _, td = build(CM, agents, [(90.0, 90.0, 0, 0)])
    expected = expected_obs(
        16, {agent_slot(CM_EXC, 0): 0.5 + 0.25, agent_slot(CM_REF, 1): 0.2, agent_slot(CM_REF, 3): 0.125}
    )
    torch.testing.assert_close(obs_of(td, 0), expected, **TOL)
    # Agent 1 at (50, 52) sees the rover at (0, -2): q3; agent 2 at (54, 50) sees it at (-4, 0): q1.
    assert obs_of(td, 1)[agent_slot(ROVER, 3)].item() == pytest.approx(0.5)
    assert obs_of(td, 2)[agent_slot(ROVER, 1)].item() == pytest.approx(0.25)


def test_agent_sensor_radius_boundary_and_per_agent_radius():
    """'Within' is raw distance <= radius: a neighbour at exactly the radius counts, a quarter unit beyond
    does not; each agent uses its own radius (sensing is not symmetric)."""
    agents = [
        (ROVER, 50.0, 50.0, 5.0),
        (CM_EXC, 53.0, 54.0, 10.0),  # distance 5 = radius of agent 0: seen
        (CM_REF, 50.0, 44.75, 8.0),  # distance 5.25 > 5: not seen by agent 0; agent 2 (r=8) sees agent 0
    ]
    _, td = build(CM, agents, [(90.0, 90.0, 0, 0)])
    torch.testing.assert_close(obs_of(td, 0), expected_obs(16, {agent_slot(CM_EXC, 0): 0.2}), **TOL)
    assert obs_of(td, 2)[agent_slot(ROVER, 0)].item() == pytest.approx(1 / 5.25)
    # agent 2 also sees agent 1 at offset (3, 9.25): 9.72 > 8, not seen
    assert obs_of(td, 2)[agent_slot(CM_EXC, 0)].item() == 0.0


def test_agent_sensor_floor_at_one_coincident_and_self_excluded():
    """Distances < 1 count as 1 (0.5 away -> 1, coincident -> 1 in q0); an agent never senses itself."""
    agents = [
        (ROVER, 50.0, 50.0),
        (ROVER, 50.0, 50.0),  # coincident with agent 0
        (CM_EXC, 49.5, 50.0),  # 0.5 away, dx < 0: q1
        (CM_REF, 50.25, 49.75),  # ~0.35 away, q3
    ]
    _, td = build(CM, agents, [(90.0, 90.0, 0, 0)])
    expected = expected_obs(
        16, {agent_slot(ROVER, 0): 1.0, agent_slot(CM_EXC, 1): 1.0, agent_slot(CM_REF, 3): 1.0}
    )
    torch.testing.assert_close(obs_of(td, 0), expected, **TOL)
    torch.testing.assert_close(obs_of(td, 1), expected, **TOL)  # agent 1 sees agent 0, not itself


def test_lone_agent_senses_no_agents():
    """A team of one senses no agents at all (self excluded), even at distance 0."""
    _, td = build(CM, [(ROVER, 50.0, 50.0)], [(90.0, 90.0, 0, 0)])
    assert obs_of(td, 0)[:12].abs().sum().item() == 0.0


def test_cm_ore_sensor_counts_the_stage_of_the_observer_class():
    """CM ore sensor (slots 12..15): rovers see fresh ores, excavators marked, refiners excavated; value/d with
    the floor at 1; refined ores are seen by nobody; the boundary is inclusive."""
    ores = [
        (52.0, 50.0, 0, 0, 1.0),  # fresh, (2, 0) from agents: q0
        (50.0, 46.0, 0, 1, 2.0),  # marked, (0, -4): q3
        (46.0, 53.0, 0, 2, 4.0),  # excavated, (-4, 3): q1, d = 5
        (49.5, 49.5, 0, 3, 8.0),  # refined, right next to everyone
        (44.0, 42.0, 0, 0, 1.0),  # fresh, (-6, -8): d = 10 = radius, q2
    ]
    agents = [(ROVER, 50.0, 50.0), (CM_EXC, 50.0, 50.0), (CM_REF, 50.0, 50.0)]
    _, td = build(CM, agents, ores)
    ore_obs = td[keys.OBSERVATION][0, :, 12:]
    torch.testing.assert_close(ore_obs[0], torch.tensor([0.5, 0.0, 0.1, 0.0]), **TOL)  # rover
    torch.testing.assert_close(ore_obs[1], torch.tensor([0.0, 0.0, 0.0, 0.5]), **TOL)  # excavator: 2/4 in q3
    torch.testing.assert_close(ore_obs[2], torch.tensor([0.0, 0.8, 0.0, 0.0]), **TOL)  # refiner: 4/5 in q1


def test_ore_sensor_floor_and_radius():
    """An ore closer than 1 gives v / 1; an ore a quarter unit beyond the observer's radius gives 0."""
    ores = [(50.5, 50.0, 0, 0, 3.0), (50.0, 55.25, 0, 0, 1.0)]
    _, td = build(CM, [(ROVER, 50.0, 50.0, 5.0)], ores)
    torch.testing.assert_close(obs_of(td, 0)[12:], torch.tensor([3.0, 0.0, 0.0, 0.0]), **TOL)


def test_cim_ore_sensor_has_one_block_per_kind():
    """CIM: excavators and drillers see fresh ores of every kind (gold included), refiners extracted ones;
    each kind in its own block of 4 (iron 12..15, calcite 16..19, gold 20..23), value v/d."""
    ores = [
        (52.0, 50.0, IRON, 0),  # q0, 5/2
        (50.0, 54.0, CALCITE, 0),  # q0, 5/4
        (45.0, 50.0, GOLD, 0),  # q1, 20/5
        (50.0, 45.0, IRON, 1),  # q3, 5/5
        (54.0, 47.0, GOLD, 1),  # q3, 20/5
        (47.0, 46.0, CALCITE, 1),  # q2, 5/5
        (50.0, 51.0, IRON, 2),  # refined: never seen
    ]
    agents = [(EXC, 50.0, 50.0), (DRL, 50.0, 50.0), (REF, 50.0, 50.0)]
    _, td = build(CIM, agents, ores)
    fresh = expected_obs(24, {ore_slot(IRON, 0): 2.5, ore_slot(CALCITE, 0): 1.25, ore_slot(GOLD, 1): 4.0})
    extracted = expected_obs(24, {ore_slot(IRON, 3): 1.0, ore_slot(GOLD, 3): 4.0, ore_slot(CALCITE, 2): 1.0})
    for a in (0, 1):
        torch.testing.assert_close(obs_of(td, a)[12:], fresh[12:], **TOL)
    torch.testing.assert_close(obs_of(td, 2)[12:], extracted[12:], **TOL)
    # agent blocks: each sees the two others at distance 0 (floored to 1), q0
    others = expected_obs(12, {agent_slot(DRL, 0): 1.0, agent_slot(REF, 0): 1.0})
    torch.testing.assert_close(obs_of(td, 0)[:12], others, **TOL)


def test_sensor_sums_several_objects_in_one_slot():
    """Several agents of a class in a quadrant add up (1/2 + 1/4); several ores of a kind add up too."""
    agents = [(ROVER, 50.0, 50.0), (CM_EXC, 52.0, 50.0), (CM_EXC, 50.0, 54.0)]
    ores = [(51.0, 51.0, 0, 0, 1.0), (53.0, 54.0, 0, 0, 2.0)]  # sqrt(2) and 5
    _, td = build(CM, agents, ores)
    assert obs_of(td, 0)[agent_slot(CM_EXC, 0)].item() == pytest.approx(0.75)
    assert obs_of(td, 0)[ore_slot(0, 0)].item() == pytest.approx(1 / 2**0.5 + 0.4, abs=1e-6)


def test_observation_is_computed_after_moving_and_transitions():
    """After a step the sensors see the new positions and the new stages: rovers that marked an ore no longer
    sense it, excavators now do."""
    agents = [(ROVER, 50.0, 52.0), (ROVER, 50.0, 48.0), (CM_EXC, 56.0, 50.0)]
    env, td = build(CM, agents, [(50.0, 50.0, 0, 0)])
    assert obs_of(td, 2)[12:].abs().sum().item() == 0.0
    nxt = step(env, td, [FIRE, FIRE, (-1.0, 0.0, 0.0)])  # excavator moves 2 to (54, 50): ore at (-4, 0)
    assert stages(nxt) == [1]
    assert obs_of(nxt, 0)[12:].abs().sum().item() == 0.0
    torch.testing.assert_close(obs_of(nxt, 2)[12:], torch.tensor([0.0, 0.25, 0.0, 0.0]), **TOL)


# ---------------------------------------------------------------------------------------------- dense reward
def dense(td: TensorDict, row: int = 0) -> list[float]:
    return td[keys.AGENT_REWARD][row, :, 0].tolist()


def test_cm_dense_reward_targets_the_stage_of_the_class():
    """CM r_d = 1/max(d, 1) to the closest ore at the class's stage, over all ores whatever the observation
    radius; 0 when the class has no such ore."""
    ores = [(50.0, 54.0, 0, 0), (50.0, 90.0, 0, 1), (50.0, 50.5, 0, 3)]  # fresh at 4, marked at 40, refined
    agents = [(ROVER, 50.0, 50.0, 8.0), (CM_EXC, 50.0, 50.0, 8.0), (CM_REF, 50.0, 50.0, 8.0)]
    env, td = build(CM, agents, ores)
    nxt = step(env, td, [IDLE] * 3)
    assert dense(nxt) == pytest.approx([0.25, 1 / 40, 0.0], abs=1e-7)


def test_dense_reward_closest_ore_and_floor():
    """r_d uses the closest target (not the sum) and floors the distance at 1."""
    ores = [(50.0, 60.0, 0, 0), (50.0, 50.5, 0, 0), (53.0, 54.0, 0, 0)]
    env, td = build(CM, [(ROVER, 50.0, 50.0), (ROVER, 50.0, 64.0)], ores)
    nxt = step(env, td, [IDLE, IDLE])
    assert dense(nxt) == pytest.approx([1.0, 0.25], abs=1e-7)


def test_cim_dense_reward_excludes_gold():
    """CIM: excavators target fresh iron only, drillers fresh calcite only (gold, needing both, is excluded
    even when closest), refiners extracted ores of any kind (gold included)."""
    ores = [
        (50.0, 51.0, GOLD, 0),  # closest fresh ore: no one's target
        (50.0, 55.0, IRON, 0),  # d 5
        (50.0, 60.0, CALCITE, 0),  # d 10
        (50.0, 58.0, GOLD, 1),  # d 8: refiner target
        (50.0, 30.0, IRON, 1),  # d 20
        (50.0, 52.0, IRON, 2),  # refined
    ]
    agents = [(EXC, 50.0, 50.0), (DRL, 50.0, 50.0), (REF, 50.0, 50.0)]
    env, td = build(CIM, agents, ores)
    nxt = step(env, td, [IDLE] * 3)
    assert dense(nxt) == pytest.approx([0.2, 0.1, 0.125], abs=1e-7)


def test_cim_dense_reward_zero_with_only_gold():
    """Excavators and drillers with only fresh gold (and refined ores) left get r_d = 0; refiners with
    nothing extracted get 0."""
    ores = [(50.0, 55.0, GOLD, 0), (50.0, 52.0, IRON, 2)]
    env, td = build(CIM, [(EXC, 50.0, 50.0), (DRL, 50.0, 50.0), (REF, 50.0, 50.0)], ores)
    nxt = step(env, td, [IDLE] * 3)
    assert dense(nxt) == [0.0, 0.0, 0.0]


def test_dense_reward_follows_the_new_stage():
    """r_d is computed after the transitions: once the rovers mark the only ore their r_d drops to 0 and
    the excavator's becomes 1/d."""
    agents = [(ROVER, 50.0, 51.0), (ROVER, 50.0, 49.0), (CM_EXC, 50.0, 58.0)]
    env, td = build(CM, agents, [(50.0, 50.0, 0, 0)])
    idle = step(env, td, [IDLE] * 3)
    assert dense(idle) == pytest.approx([1.0, 1.0, 0.0])
    marked = step(env, td, [FIRE, FIRE, IDLE])
    assert dense(marked) == pytest.approx([0.0, 0.0, 0.125])


# ---------------------------------------------------------------------------------------------- movement
def test_movement_and_action_clipping():
    """Moves are max_speed * clip(action, -1, 1); positions are clipped to [0, world_size]."""
    agents = [
        (ROVER, 50.0, 50.0),
        (ROVER, 50.0, 50.0),
        (ROVER, 99.0, 1.0),
        (ROVER, 0.5, 99.75),
        (ROVER, 10.0, 10.0),
    ]
    env, td = build(CM, agents, [(90.0, 90.0, 0, 0)], max_speed=2.0)
    actions = [
        (0.25, -0.5, 0.0),  # plain move: (50.5, 49)
        (5.0, -3.0, 0.0),  # clipped to (1, -1): (52, 48)
        (1.0, -1.0, 0.0),  # (101, -1) -> (100, 0)
        (-7.0, 9.0, 0.0),  # (-1.5, 101.75) -> (0, 100)
        (-0.0, 0.0, 0.0),
    ]
    nxt = step(env, td, actions)
    expected = torch.tensor([[50.5, 49.0], [52.0, 48.0], [100.0, 0.0], [0.0, 100.0], [10.0, 10.0]])
    torch.testing.assert_close(nxt[keys.AGENT_POSITION][0], expected)
    # Clipped agents stay at the edge and can move back in.
    nxt2 = step(env, nxt, [IDLE, IDLE, (1.0, -1.0, 0.0), (-0.5, 0.5, 0.0), (0.0, 0.0, 0.0)])
    torch.testing.assert_close(nxt2[keys.AGENT_POSITION][0, 2:4], torch.tensor([[100.0, 0.0], [0.0, 100.0]]))
    nxt3 = step(env, nxt2, [IDLE, IDLE, (-1.0, 1.0, 0.0), (0.5, -0.5, 0.0), IDLE])
    torch.testing.assert_close(nxt3[keys.AGENT_POSITION][0, 2:4], torch.tensor([[98.0, 2.0], [1.0, 99.0]]))


def test_max_speed_scales_moves_and_ores_do_not_move():
    """With max_speed 3 a full action moves 3 units; ore positions never change."""
    env, td = build(CM, [(ROVER, 20.0, 20.0)], [(90.0, 90.0, 0, 0)], max_speed=3.0)
    nxt = step(env, td, [(1.0, 0.5, 1.0)])
    torch.testing.assert_close(nxt[keys.AGENT_POSITION][0], torch.tensor([[23.0, 21.5]]))
    torch.testing.assert_close(nxt[keys.ORE_POSITION][0], torch.tensor([[90.0, 90.0]]))


def test_override_positions_are_clamped_and_values_follow_kind():
    """Reset overrides: positions outside the world are clamped; kinds without values take the preset
    value (CIM 5/5/20); given values are kept."""
    _, td = build(CIM, [(EXC, -5.0, 120.0)], [(50.0, 50.0, GOLD, 0), (-1.0, 50.0, IRON, 0)])
    torch.testing.assert_close(td[keys.AGENT_POSITION][0], torch.tensor([[0.0, 100.0]]))
    torch.testing.assert_close(td[keys.ORE_POSITION][0], torch.tensor([[50.0, 50.0], [0.0, 50.0]]))
    torch.testing.assert_close(td[keys.ORE_VALUE][0], torch.tensor([20.0, 5.0]))
    _, td = build(CIM, [(EXC, 5.0, 5.0)], [(50.0, 50.0, GOLD, 0, 2.0), (1.0, 50.0, IRON, 0, 3.0)])
    torch.testing.assert_close(td[keys.ORE_VALUE][0], torch.tensor([2.0, 3.0]))
    assert td[keys.CLASS_FITNESS].tolist() == [[0.0, 0.0, 0.0]]


def test_reset_zeroes_class_fitness_and_step_count():
    """A new reset starts class fitness at 0 and the step count at 0 (truncation counts from the reset)."""
    env, td = build(CM, ring(ROVER, 2), [(50.0, 50.0, 0, 0)], max_steps=2)
    td = step(env, td, [FIRE, FIRE])
    assert class_fitness(td) == [1.0, 0.0, 0.0]
    td = env.reset(td.exclude(keys.ORES))
    assert class_fitness(td) == [0.0, 0.0, 0.0]
    td = step(env, td, [IDLE, IDLE])
    assert not td[keys.TRUNCATED].item()
    assert step(env, td, [IDLE, IDLE])[keys.TRUNCATED].item()
