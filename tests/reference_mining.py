"""Pure-Python reference implementation of the two mining problems: the oracle of the property tests.

Written from the rules of issue 2 ("The environments", "Precise rules") and the field meanings of
:class:`~daim_torchrl.envs.config.MiningConfig`, not from the vectorized env. One team, one agent and one ore
at a time, plain Python floats and lists and :mod:`math`; the processing rules are spelled out with if/else per
problem below and never read from the env's rule tables.

The state is a :class:`State` (agents, ores, class fitness, step count). :func:`step` advances it by one step
and returns a :class:`StepResult`; :func:`observe` gives the observations of a state (as at reset),
:func:`dense_rewards` its dense island rewards r_d and :func:`fitness` its phi.

The env stores positions as float32 (issue 2, "Shapes and dtypes"), so by default :func:`step` rounds every
moved position to the nearest float32, the stored value; all other arithmetic is in Python (double) floats.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field, replace

from daim_torchrl.envs.config import MiningConfig

CM = "cooperative_mining"
CIM = "common_interest_mining"

# Cooperative mining classes and stages.
ROVER, CM_EXCAVATOR, CM_REFINER = 0, 1, 2
FRESH, MARKED, EXCAVATED, CM_REFINED = 0, 1, 2, 3
# Common interest mining classes, kinds and stages.
EXCAVATOR, DRILLER, REFINER = 0, 1, 2
IRON, CALCITE, GOLD = 0, 1, 2
EXTRACTED, CIM_REFINED = 1, 2

NUM_CLASSES = 3


@dataclass
class Agent:
    """One agent slot: class id, position (x, y) and observation radius."""

    cls: int
    x: float
    y: float
    radius: float


@dataclass
class Ore:
    """One ore: position (x, y), kind, stage (processing steps completed) and value."""

    x: float
    y: float
    kind: int
    stage: int
    value: float


@dataclass
class State:
    """State of one team's episode."""

    agents: list[Agent]
    ores: list[Ore]
    class_fitness: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    step_count: int = 0

    def copy(self) -> State:
        return State(
            [replace(a) for a in self.agents],
            [replace(o) for o in self.ores],
            list(self.class_fitness),
            self.step_count,
        )


@dataclass
class StepResult:
    """What :func:`step` returns (also unpackable as a tuple, in this order)."""

    state: State
    observations: list[list[float]]
    dense_rewards: list[float]
    team_reward: float
    fitness: float
    class_fitness: list[float]
    terminated: bool
    truncated: bool
    in_range: list[float] = field(default_factory=list)
    """Per agent 1.0 where it stood within the interaction radius of an ore at a stage its class acts on (a named
    field only, not in the tuple order)."""

    def __iter__(self):
        return iter(
            (
                self.state,
                self.observations,
                self.dense_rewards,
                self.team_reward,
                self.fitness,
                self.class_fitness,
                self.terminated,
                self.truncated,
            )
        )


# ---------------------------------------------------------------------------------------------- rules
def final_stage(cfg: MiningConfig) -> int:
    """Stage of a refined ore: CM 3 (fresh, marked, excavated, refined), CIM 2 (fresh, extracted, refined)."""
    if cfg.problem == CM:
        return CM_REFINED
    return CIM_REFINED


def num_kinds(cfg: MiningConfig) -> int:
    if cfg.problem == CM:
        return 1
    return 3


def required_classes(cfg: MiningConfig, kind: int, stage: int) -> list[int]:
    """Classes that must each bring ``coupling`` firing agents for an ore of ``kind`` at ``stage`` to advance."""
    if cfg.problem == CM:
        if stage == FRESH:
            return [ROVER]
        if stage == MARKED:
            return [CM_EXCAVATOR]
        if stage == EXCAVATED:
            return [CM_REFINER]
        return []  # refined: nothing more happens
    if stage == FRESH:
        if kind == IRON:
            return [EXCAVATOR]
        if kind == CALCITE:
            return [DRILLER]
        if kind == GOLD:
            return [EXCAVATOR, DRILLER]
        raise ValueError(f"unknown CIM ore kind {kind}")
    if stage == EXTRACTED:
        return [REFINER]  # any kind
    return []


def act_stage(cfg: MiningConfig, cls: int) -> int:
    """Stage of the ores a class acts on (and senses)."""
    if cfg.problem == CM:
        if cls == ROVER:
            return FRESH
        if cls == CM_EXCAVATOR:
            return MARKED
        return EXCAVATED
    if cls in (EXCAVATOR, DRILLER):
        return FRESH
    return EXTRACTED


def is_dense_target(cfg: MiningConfig, cls: int, ore: Ore) -> bool:
    """Whether the dense reward r_d of ``cls`` looks at ``ore``: an ore this class can advance on its own now."""
    if cfg.problem == CM:
        if cls == ROVER:
            return ore.stage == FRESH
        if cls == CM_EXCAVATOR:
            return ore.stage == MARKED
        return ore.stage == EXCAVATED
    if cls == EXCAVATOR:
        return ore.kind == IRON and ore.stage == FRESH  # gold needs drillers too: excluded
    if cls == DRILLER:
        return ore.kind == CALCITE and ore.stage == FRESH
    return ore.stage == EXTRACTED  # refiner: any kind


# ---------------------------------------------------------------------------------------------- geometry
def to_float32(x: float) -> float:
    """Nearest float32 of ``x``, as a Python float."""
    return struct.unpack("f", struct.pack("f", x))[0]


def clip(x: float, lo: float, hi: float) -> float:
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


def quadrant(dx: float, dy: float) -> int:
    """Quadrant of the offset (dx, dy) = other minus self: q0 dx>=0,dy>=0; q1 dx<0,dy>=0; q2 dx<0,dy<0;
    q3 dx>=0,dy<0."""
    if dy >= 0:
        if dx >= 0:
            return 0
        return 1
    if dx < 0:
        return 2
    return 3


def distance(x0: float, y0: float, x1: float, y1: float) -> float:
    """Raw Euclidean distance (sqrt of the sum of squares: exact whenever the distance is representable)."""
    dx, dy = x1 - x0, y1 - y0
    return math.sqrt(dx * dx + dy * dy)


# ---------------------------------------------------------------------------------------------- sensors
def observe_agent(cfg: MiningConfig, state: State, i: int) -> list[float]:
    """Observation of agent ``i`` (equations 2 and 3): 4 quadrants x (3 classes + ore kinds)."""
    me = state.agents[i]
    obs = [0.0] * (4 * (NUM_CLASSES + num_kinds(cfg)))
    for j, other in enumerate(state.agents):
        if j == i:
            continue  # self excluded (by slot, not by position)
        dx, dy = other.x - me.x, other.y - me.y
        d = distance(me.x, me.y, other.x, other.y)
        if d <= me.radius:
            obs[4 * other.cls + quadrant(dx, dy)] += 1.0 / max(d, 1.0)
    my_stage = act_stage(cfg, me.cls)
    for ore in state.ores:
        if ore.stage != my_stage:
            continue
        dx, dy = ore.x - me.x, ore.y - me.y
        d = distance(me.x, me.y, ore.x, ore.y)
        if d <= me.radius:
            obs[4 * NUM_CLASSES + 4 * ore.kind + quadrant(dx, dy)] += ore.value / max(d, 1.0)
    return obs


def observe(cfg: MiningConfig, state: State) -> list[list[float]]:
    """Observations of every agent of ``state`` (what reset returns)."""
    return [observe_agent(cfg, state, i) for i in range(len(state.agents))]


def dense_reward_agent(cfg: MiningConfig, state: State, i: int) -> float:
    """r_d of agent ``i``: 1/max(d, 1) to the closest ore its class can advance alone, 0 if none (any range)."""
    me = state.agents[i]
    best = None
    for ore in state.ores:
        if not is_dense_target(cfg, me.cls, ore):
            continue
        d = distance(me.x, me.y, ore.x, ore.y)
        if best is None or d < best:
            best = d
    if best is None:
        return 0.0
    return 1.0 / max(best, 1.0)


def dense_rewards(cfg: MiningConfig, state: State) -> list[float]:
    return [dense_reward_agent(cfg, state, i) for i in range(len(state.agents))]


def fitness(cfg: MiningConfig, state: State) -> float:
    """phi: value of refined ores over total value (equation 4, normalized to [0, 1])."""
    total = 0.0
    refined = 0.0
    for ore in state.ores:
        total += ore.value
        if ore.stage == final_stage(cfg):
            refined += ore.value
    return refined / total


# ---------------------------------------------------------------------------------------------- dynamics
def step(
    cfg: MiningConfig,
    state: State,
    actions: list[list[float]] | list[tuple[float, float, float]],
    *,
    float32_positions: bool = True,
) -> StepResult:
    """One step of one team: move and clip, ore transitions, then sensors, rewards and fitness.

    ``actions[i] = (dx, dy, fire)`` for agent slot ``i``; finite values outside [-1, 1] are clipped. ``state``
    is not modified. With ``float32_positions`` moved positions are rounded to float32 (the stored dtype).
    """
    if len(actions) != len(state.agents):
        raise ValueError(f"need {len(state.agents)} actions, got {len(actions)}")
    new = state.copy()
    w = cfg.world_size

    # 1. Move and clip.
    fires = []
    for agent, action in zip(new.agents, actions, strict=True):
        ax = clip(float(action[0]), -1.0, 1.0)
        ay = clip(float(action[1]), -1.0, 1.0)
        fire = clip(float(action[2]), -1.0, 1.0) > 0.0
        x = clip(agent.x + cfg.max_speed * ax, 0.0, w)
        y = clip(agent.y + cfg.max_speed * ay, 0.0, w)
        if float32_positions:
            x, y = clip(to_float32(x), 0.0, w), clip(to_float32(y), 0.0, w)
        agent.x, agent.y = x, y
        fires.append(fire)

    # In range: within the interaction radius of an ore whose stage at the start of the step needs the class.
    in_range = [
        1.0 if any(agent.cls in required_classes(cfg, ore.kind, ore.stage)
                   and distance(agent.x, agent.y, ore.x, ore.y) <= cfg.interaction_radius for ore in state.ores)
        else 0.0
        for agent in new.agents
    ]

    # 2. Ore transitions, each ore on its own, on the stage at the start of the step (at most one per ore).
    for ore_before, ore in zip(state.ores, new.ores, strict=True):
        needed = required_classes(cfg, ore_before.kind, ore_before.stage)
        if not needed:
            continue
        all_met = True
        for cls in needed:
            count = 0
            for agent, fire in zip(new.agents, fires, strict=True):
                if agent.cls != cls or not fire:
                    continue
                if distance(agent.x, agent.y, ore.x, ore.y) <= cfg.interaction_radius:
                    count += 1
            if count < cfg.coupling:
                all_met = False
        if all_met:
            ore.stage = ore_before.stage + 1
            for cls in needed:
                new.class_fitness[cls] += 1.0
    new.step_count = state.step_count + 1

    # 3. Sensors, rewards and fitness on the new state.
    phi_before = fitness(cfg, state)
    phi = fitness(cfg, new)
    terminated = all(ore.stage == final_stage(cfg) for ore in new.ores)
    truncated = new.step_count >= cfg.max_steps
    return StepResult(
        state=new,
        observations=observe(cfg, new),
        dense_rewards=dense_rewards(cfg, new),
        team_reward=phi - phi_before,
        fitness=phi,
        class_fitness=list(new.class_fitness),
        terminated=terminated,
        truncated=truncated,
        in_range=in_range,
    )


class ReferenceMining:
    """The reference bound to one config: ``step(state, actions)`` and ``observe(state)``."""

    def __init__(self, cfg: MiningConfig, *, float32_positions: bool = True) -> None:
        self.cfg = cfg
        self.float32_positions = float32_positions

    def step(self, state: State, actions) -> StepResult:
        return step(self.cfg, state, actions, float32_positions=self.float32_positions)

    def observe(self, state: State) -> list[list[float]]:
        return observe(self.cfg, state)

    def dense_rewards(self, state: State) -> list[float]:
        return dense_rewards(self.cfg, state)

    def fitness(self, state: State) -> float:
        return fitness(self.cfg, state)
