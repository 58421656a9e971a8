"""CCEA: the mainland alone (Algorithm 3) evolving teams of fixed composition on the team fitness.

This is the first real learning loop and the ablation "DA-IM without islands".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms.mainland_based import MainlandAlgorithm
from daim_torchrl.config import check_device
from daim_torchrl.envs import EnvConfig
from daim_torchrl.mainland import Mainland, MainlandConfig
from daim_torchrl.operators import tie_break_keys
from daim_torchrl.policies import ActorConfig
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.seeding import split_seeds
from daim_torchrl.validation import Validated, param


@dataclass
class CCEAConfig(Validated):
    """The mainland-only algorithm."""

    env: EnvConfig = field(default_factory=EnvConfig)
    mainland: MainlandConfig = field(default_factory=MainlandConfig)
    hidden_dim: int = param(64, ge=1)
    """Width of the actor's 3 hidden layers (paper: not given)."""
    episodes_per_team: int = param(1, ge=1)
    """Episodes averaged into each team's phi."""
    tie_break: Literal["none", "transitions", "transitions_dense"] = "none"
    """How teams with equal phi are ranked. "none": phi alone (Algorithm 3 line 4). "transitions": then by the
    number of ore transitions (sum of f_i). "transitions_dense": then also by the dense-reward return. Not in the
    paper: with phi alone the mainland cannot start, as every random team has phi = 0 (docs/mainland.md)."""
    shared_init: bool = True
    """Start each team with one random policy per class (see ``Mainland.random``)."""
    compile: bool = False
    """``torch.compile`` the mainland's env rules (``MiningEnv(compile_rules=True)``) and its policy forward
    (``GatheredPolicies(compile=True)``): the same run to float tolerance (not bit-identical to eager), faster
    generations after a one-off compilation at the first one (docs/performance.md)."""
    seed: int = 0
    """Root seed, split into one seed per component (``split_seeds``): same seed, same run on CPU."""
    device: str = "cpu"
    """torch device: "cpu", "cuda", "cuda:<index>" or "mps"; checked against what this machine has."""

    def check(self) -> None:
        check_device(self.device, f"{type(self).__name__}.device")


class CCEA(MainlandAlgorithm):
    """Mainland only: each ``step()`` is one generation (Algorithm 3 lines 3-11).

    Examples:
        >>> from daim_torchrl.mainland import MainlandConfig
        >>> algo = CCEA(CCEAConfig(mainland=MainlandConfig(population_size=8, num_elites=2)))
        >>> metrics = algo.step()
        >>> algo.frames == 8 * 50, metrics["iteration"]
        (True, 1.0)
    """

    kind = "ccea"

    def __init__(self, config: CCEAConfig) -> None:
        super().__init__()
        self.config = config
        seeds = split_seeds(config.seed, ("env", "mainland"))
        P, E = config.mainland.population_size, config.episodes_per_team
        self.env = config.env.make(P * E, device=config.device, seed=seeds["env"], compile_rules=config.compile)
        actor = ActorConfig(obs_dim=self.env.config.obs_dim, hidden_dim=config.hidden_dim)
        self.generator = torch.Generator(device=config.device).manual_seed(seeds["mainland"])
        self.mainland = Mainland.random(
            config.mainland,
            actor,
            self.env.config.default_classes,
            shared_init=config.shared_init,
            device=config.device,
            generator=self.generator,
        )
        self._workspace: dict = {}
        #: The told :class:`~daim_torchrl.mainland.Generation` of the last step (read right after it; not saved).
        self.last_told = None

    def _step(self) -> dict[str, float]:
        teams = self.mainland.ask()
        result = evaluate_teams(
            self.env,
            self.mainland.pools,
            teams,
            episodes_per_team=self.config.episodes_per_team,
            record_trajectories=False,
            workspace=self._workspace,
            compile_policies=self.config.compile,
        )
        told = self.mainland.tell(result[keys.PHI], tie_break=tie_break_keys(result, self.config.tie_break))
        self.last_told = told
        self.frames += int(result["frames"].sum())
        self.best_phi = max(self.best_phi, told.best_phi)
        return self.generation_metrics(result, told)

    def state_dict(self) -> dict:
        return {"mainland": self.mainland.state_dict(), "env": self.env.get_rng_state(), "best_phi": self.best_phi}

    def load_state_dict(self, state: dict) -> None:
        self.mainland.load_state_dict(state["mainland"])
        self.env.set_rng_state(state["env"])
        self.best_phi = state["best_phi"]
