"""Configuration of the two asymmetric mining problems (paper sections 4.1, 4.2, 4.4.1).

``MiningConfig`` is a frozen dataclass with real defaults; :meth:`MiningConfig.cooperative` and
:meth:`MiningConfig.common_interest` are the presets. Every value the paper does not give is marked as our
choice in its field docstring and in ``docs/environments.md``.

The processing rules of a problem are expressed as three boolean tables, built once by :func:`mining_rules`:

* ``required[kind, stage, cls]``: class ``cls`` must contribute ``coupling`` firing agents for an ore of
  ``kind`` at ``stage`` to advance to ``stage + 1``.
* ``senses[cls, kind, stage]``: the ore sensor of ``cls`` counts ores of ``kind`` at ``stage`` (the stage that
  class acts on).
* ``rewarded[cls, kind, stage]``: the dense island reward r_d of ``cls`` looks at ores of ``kind`` at
  ``stage``: the ores the class can advance *on its own* (gold, which needs two classes, is excluded: this is
  the misalignment of common interest mining).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import torch

from daim_torchrl.validation import Validated, param

Problem = Literal["cooperative_mining", "common_interest_mining"]
PROBLEMS: tuple[str, ...] = ("cooperative_mining", "common_interest_mining")
AgentReward = Literal["dense", "team", "mixed"]
#: What ``("agents", "reward")`` can be (see ``MiningConfig.agent_reward``).
AGENT_REWARDS: tuple[str, ...] = ("dense", "team", "mixed")

NUM_CLASSES = 3

CLASS_NAMES: dict[str, tuple[str, ...]] = {
    "cooperative_mining": ("rover", "excavator", "refiner"),
    "common_interest_mining": ("excavator", "driller", "refiner"),
}
ORE_KIND_NAMES: dict[str, tuple[str, ...]] = {
    "cooperative_mining": ("ore",),
    "common_interest_mining": ("iron", "calcite", "gold"),
}
#: Number of processing steps until an ore is refined (its final stage).
NUM_STAGES: dict[str, int] = {"cooperative_mining": 3, "common_interest_mining": 2}
#: Stage each class acts on (paper sections 4.1 and 4.2).
ACT_STAGE: dict[str, tuple[int, ...]] = {
    "cooperative_mining": (0, 1, 2),  # rover marks fresh, excavator extracts marked, refiner refines
    "common_interest_mining": (0, 0, 1),  # excavator and driller extract fresh, refiner refines extracted
}


class MiningRules(NamedTuple):
    """Boolean rule tables of one problem (see the module docstring). Plain tensors on ``device``."""

    required: torch.Tensor  # (num_kinds, num_stages, 3) bool
    senses: torch.Tensor  # (3, num_kinds, num_stages + 1) bool
    rewarded: torch.Tensor  # (3, num_kinds, num_stages + 1) bool
    act_stage: torch.Tensor  # (3,) int64


def mining_rules(problem: str, device: torch.device | str = "cpu") -> MiningRules:
    """Build the rule tables of ``problem`` ("cooperative_mining" or "common_interest_mining")."""
    if problem not in PROBLEMS:
        raise ValueError(f"problem must be one of {PROBLEMS}, got {problem!r}")
    nk = len(ORE_KIND_NAMES[problem])
    ns = NUM_STAGES[problem]
    required = torch.zeros(nk, ns, NUM_CLASSES, dtype=torch.bool)
    if problem == "cooperative_mining":
        for stage in range(ns):  # stage s is advanced by class s: mark, excavate, refine
            required[0, stage, stage] = True
    else:
        iron, calcite, gold = 0, 1, 2
        excavator, driller, refiner = 0, 1, 2
        required[iron, 0, excavator] = True
        required[calcite, 0, driller] = True
        required[gold, 0, excavator] = True
        required[gold, 0, driller] = True
        required[:, 1, refiner] = True
    act_stage = torch.tensor(ACT_STAGE[problem], dtype=torch.long)
    senses = torch.zeros(NUM_CLASSES, nk, ns + 1, dtype=torch.bool)
    senses[torch.arange(NUM_CLASSES), :, act_stage] = True
    # Dense reward: ores whose next transition this class can trigger alone.
    alone = required & (required.sum(-1, keepdim=True) == 1)  # (nk, ns, 3)
    rewarded = torch.zeros(NUM_CLASSES, nk, ns + 1, dtype=torch.bool)
    rewarded[:, :, :ns] = alone.permute(2, 0, 1)
    return MiningRules(
        required.to(device), senses.to(device), rewarded.to(device), act_stage.to(device)
    )


@dataclass(frozen=True)
class MiningConfig(Validated):
    """One mining problem, fully specified. Build it with a preset; see ``docs/environments.md``.

    Examples:
        >>> cfg = MiningConfig.common_interest(coupling=3)
        >>> cfg.team_size, cfg.obs_dim, cfg.num_ores
        (12, 24, 6)
        >>> MiningConfig.cooperative(coupling=2, max_speed=3.0).max_speed
        3.0
    """

    problem: Problem = "cooperative_mining"
    """Which problem: "cooperative_mining" (CM, section 4.1) or "common_interest_mining" (CIM, 4.2)."""
    coupling: int = param(3, ge=1)
    """c: agents of a required class that must fire within ``interaction_radius`` of an ore (paper: 3 or 6)."""
    team_size: int | None = None
    """Agent slots per team. ``None`` means ``4 * coupling`` (our choice, as the issue asks; the paper gives none)."""
    world_size: float = param(100.0, gt=0, finite=False)
    """Side of the square world, paper 100x100."""
    max_steps: int = param(50, ge=1)
    """Episode length, paper 50."""
    max_speed: float = param(2.0, gt=0, finite=False)
    """Our choice: an action (dx, dy) moves an agent by ``max_speed * (dx, dy)``, so 100 units per episode."""
    interaction_radius: float = param(3.0, gt=0, finite=False)
    """Our choice: raw distance within which a firing agent counts for an ore (> max_speed, so a straight
    approach cannot step over it)."""
    observation_radius_range: tuple[float, float] = (8.0, 12.0)
    """Observation radius drawn uniformly per agent per episode, paper [8, 12]."""
    ore_counts: tuple[int, ...] = (4,)
    """Our choice: ores of each kind (CM: 4 ores; CIM: 2 iron, 2 calcite, 2 gold)."""
    ore_values: tuple[float, ...] = (1.0,)
    """Value v_k of each kind. CIM 5/5/20 as in the paper; CM 1 per ore (our choice: only ratios matter)."""
    spawn_radius: float = param(3.0, ge=0, finite=False)
    """Our choice: agents start uniformly in a disc of this radius around the world centre."""
    ore_distance_range: tuple[float, float] = (5.0, 10.0)
    """Our choice: ores lie at a distance from the world centre drawn uniformly in this range, at evenly
    spread angles with jitter: mostly inside the agents' view (radius 8-12) at spawn, so that randomly
    initialised teams occasionally meet the coupling (about 1 in 5 makes an ore transition) and evolution has
    something to select from, while uniformly random actions still score about 0."""
    randomize_layout: bool = False
    """False: one ore map shared by all rows, drawn at construction and by ``set_seed``. True: a new map for
    every row at every reset."""
    classes: tuple[int, ...] | None = None
    """Default class of each slot. ``None`` means ``s % 3`` for slot ``s``. Overridable per reset."""
    class_names: tuple[str, ...] = field(default=CLASS_NAMES["cooperative_mining"])
    """Names of the three classes (for logs, plots and rendering)."""
    ore_kind_names: tuple[str, ...] = field(default=ORE_KIND_NAMES["cooperative_mining"])
    """Names of the ore kinds."""
    agent_reward: AgentReward = "dense"
    """What the env's reward key ``("agents", "reward")`` is, per agent: "dense" the island reward r_d (DA-IM's
    islands train on it), "team" the team reward (increase of phi) for every agent, "mixed"
    ``(1 - team_reward_weight) * r_d + team_reward_weight * team reward``. Our addition, for running standard
    multi-agent RL on the env; the team reward itself is always ``("team", "reward")``."""
    team_reward_weight: float = param(0.5, ge=0, le=1)
    """Weight w of the team reward in ``agent_reward="mixed"``, in [0, 1] (our choice; unused otherwise)."""

    def check(self) -> None:
        if self.team_size is None:
            object.__setattr__(self, "team_size", 4 * self.coupling)
        if self.team_size < self.coupling:
            self.fail("team_size", f"an integer >= coupling ({self.coupling})")
        lo, hi = self.observation_radius_range
        if not 0 < lo <= hi:
            self.fail("observation_radius_range", "a pair (low, high) with 0 < low <= high")
        nk = len(ORE_KIND_NAMES[self.problem])
        if len(self.ore_counts) != nk or any(n < 0 for n in self.ore_counts):
            self.fail("ore_counts", f"an integer >= 0 for each of the {nk} ore kinds")
        if sum(self.ore_counts) < 1:
            self.fail("ore_counts", "counts that place at least one ore")
        if len(self.ore_values) != nk or any(v <= 0 for v in self.ore_values):
            self.fail("ore_values", f"a number > 0 for each of the {nk} ore kinds")
        dlo, dhi = self.ore_distance_range
        if not 0 <= dlo <= dhi or dhi > self.world_size / 2:
            self.fail("ore_distance_range", "a pair (low, high) with 0 <= low <= high <= world_size / 2")
        if self.classes is not None:
            if len(self.classes) != self.team_size:
                self.fail("classes", f"team_size={self.team_size} class ids")
            if any(c not in range(NUM_CLASSES) for c in self.classes):
                self.fail("classes", f"class ids in [0, {NUM_CLASSES})")

    # ------------------------------------------------------------------ presets
    @classmethod
    def cooperative(cls, coupling: int = 3, **overrides) -> MiningConfig:
        """Cooperative mining (paper section 4.1): rovers mark, excavators excavate, refiners refine."""
        return cls._preset("cooperative_mining", coupling, overrides, ore_counts=(4,), ore_values=(1.0,))

    @classmethod
    def common_interest(cls, coupling: int = 3, **overrides) -> MiningConfig:
        """Common interest mining (paper section 4.2): iron, calcite and gold (5/5/20)."""
        return cls._preset(
            "common_interest_mining", coupling, overrides, ore_counts=(2, 2, 2), ore_values=(5.0, 5.0, 20.0)
        )

    @classmethod
    def from_name(cls, name: str, **overrides) -> MiningConfig:
        """Preset by registered problem name (:data:`PROBLEMS`: "cooperative_mining", "common_interest_mining")."""
        if name not in PROBLEMS:
            raise ValueError(f"unknown env {name!r}; registered: {sorted(PROBLEMS)}")
        return PROBLEMS[name](**overrides)

    @classmethod
    def _preset(cls, problem: str, coupling: int, overrides: dict, **defaults) -> MiningConfig:
        check_fields(overrides)
        for fixed in ("problem", "class_names", "ore_kind_names"):
            if fixed in overrides:
                raise ValueError(f"{fixed!r} is fixed by the preset and cannot be overridden")
        kwargs = dict(
            problem=problem,
            coupling=coupling,
            class_names=CLASS_NAMES[problem],
            ore_kind_names=ORE_KIND_NAMES[problem],
            **defaults,
        )
        kwargs.update(overrides)
        return cls(**kwargs)

    # ------------------------------------------------------------------ derived sizes
    @property
    def num_classes(self) -> int:
        """Agent classes (3: rovers / scouts, excavators / drillers, refiners)."""
        return len(self.class_names)

    @property
    def num_kinds(self) -> int:
        return len(self.ore_kind_names)

    @property
    def num_stages(self) -> int:
        """Final stage (refined): CM 3, CIM 2."""
        return NUM_STAGES[self.problem]

    @property
    def num_ores(self) -> int:
        return sum(self.ore_counts)

    @property
    def obs_dim(self) -> int:
        """4 quadrants x (3 agent classes + ore kinds): CM 16, CIM 24 (paper section 4.4.1)."""
        return 4 * (NUM_CLASSES + self.num_kinds)

    @property
    def default_classes(self) -> tuple[int, ...]:
        assert self.team_size is not None
        return self.classes if self.classes is not None else tuple(s % NUM_CLASSES for s in range(self.team_size))

    def replace(self, **overrides) -> MiningConfig:
        """A copy with ``overrides`` applied (validated, unknown fields rejected by name).

        A team size that was the default ``4 * coupling`` follows a new ``coupling`` unless given too.
        """
        check_fields(overrides)
        if "coupling" in overrides and "team_size" not in overrides and self.team_size == 4 * self.coupling:
            overrides = {**overrides, "team_size": None}
        return dataclasses.replace(self, **overrides)


#: The one table of problems by name -> preset constructor (``envs.ENVS`` is this dict).
PROBLEMS = {
    "cooperative_mining": MiningConfig.cooperative,
    "common_interest_mining": MiningConfig.common_interest,
}


def check_fields(overrides: dict) -> None:
    """Raise ``ValueError`` naming any key of ``overrides`` that is not a ``MiningConfig`` field."""
    known = {f.name for f in dataclasses.fields(MiningConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown MiningConfig field(s) {unknown}; known fields: {sorted(known)}")
