"""MERL, Multiagent Evolutionary Reinforcement Learning (Majumdar et al., ICML 2020), following its public code.

One :meth:`MERL.step` is one generation of MERL's ``train(gen)`` (``Anonymous991/MERL``, ``train.py``)::

    the mainland's teams play E episodes each (phi = the mean)           evo rollouts
    the learners' team plays R noisy episodes                              pg rollouts (their frames count)
    every transition -> its class's replay buffer                          one buffer per learner
    each class's TD3 learner: grad_steps_per_frame x new frames steps     on r_d x reward_scale
    rank, select, cross over, mutate (the mainland, Algorithm 3)           SSNE's evolve
    the learners' team -> the next population's last team                 migration, every generation

No archives, no islands, no diversity search. One learner per class (MERL: one per agent, heads on a shared trunk):
every slot of class c in the learners' team plays learner c. Choices and MERL's values: docs/baselines.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms.mainland_based import MainlandAlgorithm
from daim_torchrl.buffers import ClassReplayBuffers, ReplayConfig
from daim_torchrl.config import ConfigError, check_device
from daim_torchrl.diagnostics import actable_kinds, migration_counts
from daim_torchrl.envs import EnvConfig
from daim_torchrl.learner_reward import LearnerReward, RewardConfig
from daim_torchrl.learners import LearnerGroup, TD3Config, TD3Learner
from daim_torchrl.lineage import Lineage
from daim_torchrl.mainland import Mainland, MainlandConfig
from daim_torchrl.operators import tie_break_keys
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_learners, evaluate_teams
from daim_torchrl.seeding import split_seeds
from daim_torchrl.validation import Validated, param


def _ssne_mainland() -> MainlandConfig:
    """MERL's SSNE as the mainland's operators (``core/neuroevolution.py``; docs/baselines.md)."""
    return MainlandConfig(
        population_size=10, num_elites=4, tournament_size=3, crossover="class_blocks", mutation_prob=0.9,
        mutation_unit="team_policy", mutation_frac=0.05, mutation_std=0.1, noise="proportional",
        super_mutation_prob=0.05, super_mutation_std=10.0, reset_prob=0.02, weight_limit=1e6,
    )


@dataclass
class MERLConfig(Validated):
    """MERL. Defaults are its public code's (docs/baselines.md) but ``grad_steps_per_frame``, which its
    value 1.0 makes 10 CPU hours per million frames here; the ``merl`` compare method sets 0.005."""

    env: EnvConfig = field(default_factory=EnvConfig)
    mainland: MainlandConfig = field(default_factory=_ssne_mainland)
    hidden_dim: int = param(100, ge=1)
    """Actor width (MERL: 100)."""
    num_hidden_layers: int = param(2, ge=1)
    """Actor hidden layers (MERL's ``MultiHeadActor``: 2)."""
    episodes_per_team: int = param(10, ge=1)
    """Episodes per mainland team per generation; phi is their mean (MERL: 10 per evo rollout)."""
    learner: TD3Config = field(default_factory=TD3Config)
    replay: ReplayConfig = field(default_factory=lambda: ReplayConfig(capacity=100_000, batch_size=512))
    """Per-class replay buffers (MERL: 1e5 transitions, batch 512); ``episode_capacity`` is unused."""
    learner_rollouts: int = param(50, ge=1)
    """Noisy episodes of the learners' team per generation (MERL's ``rollsize``: 50); their frames count."""
    learner_noise: float = param(0.4, ge=0)
    """Std of the Gaussian noise on the learners' actions in those episodes (MERL: 0.4)."""
    grad_steps_per_frame: float = param(1.0, ge=0)
    """TD3 steps of each learner per new frame (MERL's ``gradperstep``: 1.0); fractions carry over."""
    burn_in: int = param(5120, ge=1)
    """A learner steps once its class's buffer holds this many rows (MERL: 10 x the batch size)."""
    reward_scale: float = param(10.0, ge=0)
    """The learners' reward is r_d times this (MERL: 10)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Terms added to r_d before scaling (:mod:`daim_torchrl.learner_reward`, DA-IM's learner reward; both 0:
    MERL's r_d)."""
    tie_break: Literal["none", "transitions", "transitions_dense"] = "none"
    """Mainland ranking of equal-phi teams, as ``CCEAConfig.tie_break`` ("none": MERL's, fitness alone)."""
    shared_init: bool = True
    """Start each team with one random policy per class (``Mainland.random``)."""
    seed: int = 0
    """Root seed, split into one seed per component (``split_seeds``): same seed, same run on CPU."""
    device: str = "cpu"
    """torch device, checked against what this machine has."""

    def check(self) -> None:
        mainland = self.mainland
        if mainland.num_elites >= mainland.population_size:
            raise ConfigError(f"{type(self).__name__}.mainland.num_elites",
                              f"must be < mainland.population_size = {mainland.population_size} (MERL migrates its "
                              f"learners' team into a non-elite row), got {mainland.num_elites}")
        check_device(self.device, f"{type(self).__name__}.device")


class MERL(MainlandAlgorithm):
    """MERL: ``step()`` is one generation (mainland, learners' rollouts, TD3 updates, evolution, migration).

    Attributes:
        env: the mainland's batched env (population_size x episodes_per_team rows).
        learner_env: the learners' env (learner_rollouts rows), on the mainland env's map.
        mainland: the population of teams (SSNE's operators as Algorithm 3's).
        learners: one :class:`TD3Learner` per class.
        buffers: one replay buffer per class, filled by every rollout.
    """

    kind = "merl"

    def __init__(self, config: MERLConfig) -> None:
        super().__init__()
        self.config = config
        names = ("env", "mainland", "learner_env", "buffers", "noise", "learner0", "learner1", "learner2")
        seeds = split_seeds(config.seed, names)
        device = torch.device(config.device)
        P, E = config.mainland.population_size, config.episodes_per_team
        self.env = config.env.make(P * E, device=device, seed=seeds["env"])
        self.learner_env = config.env.make(config.learner_rollouts, device=device, seed=seeds["learner_env"])
        self.learner_env.set_layout(self.env.layout)  # one problem: the learners play the mainland's map
        mining = self.env.config
        self.actor = ActorConfig(obs_dim=mining.obs_dim, hidden_dim=config.hidden_dim,
                                 num_hidden_layers=config.num_hidden_layers)
        self.generator = torch.Generator(device=device).manual_seed(seeds["mainland"])
        self.lineage = Lineage(device)
        self.mainland = Mainland.random(config.mainland, self.actor, mining.default_classes, shared_init=config.shared_init,
                                        device=device, generator=self.generator, lineage=self.lineage)
        num_classes = mining.num_classes
        self.learners = [TD3Learner(self.actor, config.learner, device=device, seed=seeds[f"learner{c}"])
                         for c in range(num_classes)]
        self.buffers = ClassReplayBuffers(num_classes, config.replay, device=device, seed=seeds["buffers"])
        self.noise_generator = torch.Generator(device=device).manual_seed(seeds["noise"])
        #: Updates the learners as one batched stack (one after another when they are in Ray actors).
        self.learner_group = LearnerGroup(notify=lambda message: self.notify(message))
        self._learner_pools = [PolicyPool(self.actor, 1, device=device) for _ in range(num_classes)]
        for c, pool in enumerate(self._learner_pools):
            pool.add(self.learners[c].actor_flat().unsqueeze(0))
        #: (S,) the learners' team's composition: the problem's default.
        self._composition = torch.as_tensor(mining.default_classes, dtype=torch.long, device=device)
        self._actable = actable_kinds(self.env.rules)
        #: Fractional TD3 steps carried to the next generation (``grad_steps_per_frame``).
        self._step_credit = 0.0
        #: Whether the population's last team is the learners' team migrated at the last generation.
        self._migrated = False
        self._workspace: dict = {}

    def reward(self, class_index: int):
        """Class ``class_index``'s learner reward: ``reward_scale`` x the learner reward of ``config.reward``."""
        return LearnerReward(class_index, self.config.reward, self._actable, self.config.reward_scale)

    def _step(self) -> dict[str, float]:
        cfg = self.config
        flats = [learner.actor_flat() for learner in self.learners]  # the actors of this generation's pg rollouts
        teams = self.mainland.ask()
        result = evaluate_teams(self.env, self.mainland.pools, teams, episodes_per_team=cfg.episodes_per_team,
                                workspace=self._workspace)
        learner_result = evaluate_learners(self.learner_env, self._learner_pools, flats, self._composition,
                                           cfg.learner_rollouts, action_noise=cfg.learner_noise,
                                           generator=self.noise_generator)
        new_frames = int(result[keys.FRAMES].sum()) + int(learner_result[keys.FRAMES].sum())
        self.frames += new_frames
        self.buffers.extend(result[keys.TRAJECTORIES])
        self.buffers.extend(learner_result[keys.TRAJECTORIES])
        metrics: dict[str, float] = {}
        self._step_credit += cfg.grad_steps_per_frame * new_frames
        steps = int(self._step_credit)
        self._step_credit -= steps
        names = self.env.config.class_names
        ready = [c for c in range(len(self.learners)) if steps > 0 and len(self.buffers[c]) >= cfg.burn_in]
        stats = self.learner_group.update([self.learners[c] for c in ready], [self.buffers[c] for c in ready], steps,
                                          reward_fns=[self.reward(c) for c in ready])
        updates = dict(zip(ready, stats, strict=True))
        for c, learner in enumerate(self.learners):
            if c in updates:
                metrics[f"learner/{names[c]}/loss_value"] = updates[c]["loss_value"]
                metrics[f"learner/{names[c]}/loss_actor"] = updates[c]["loss_actor"]
            metrics[f"learner/{names[c]}/updates"] = float(learner.num_updates)
        phi = result[keys.PHI]
        team_uids = self.mainland.team_uids(teams)  # (P, S), before tell renumbers the pools
        told = self.mainland.tell(phi, tie_break=tie_break_keys(result, cfg.tie_break))
        if self._migrated:  # where last generation's migrant ranked in this one (0: best)
            metrics["diag/migrant_rank"] = float(told.rank_of(phi.numel() - 1))
            metrics["diag/migrant_phi"] = float(phi[-1])
        metrics.update(migration_counts(teams.classes[told.elite_rows], team_uids[told.elite_rows], self.lineage,
                                        self.lineage.uids_of("learner"), self.env.config.class_names, "learner"))
        self._migrate(flats)
        self.best_phi = max(self.best_phi, told.best_phi)
        metrics["learner/phi_mean"] = float(learner_result[keys.PHI].mean())
        metrics["learner/phi_best"] = float(learner_result[keys.PHI].max())
        metrics.update(self.generation_metrics(result, told))
        return metrics

    def _migrate(self, flats: list[torch.Tensor]) -> None:
        """The learners' team (every class-c slot plays learner c's ``flats[c]``) replaces the next population's
        last team (MERL's ``evolve(..., migration=[rollout_actor])``, every generation)."""
        self.mainland.migrate_team(self._composition, flats)
        self._migrated = True

    def state_dict(self) -> dict:
        return {
            "mainland": self.mainland.state_dict(),
            "lineage": self.lineage.state_dict(),
            "learners": [learner.state_dict() for learner in self.learners],
            "buffers": self.buffers.state_dict() if self.checkpoint_buffers else None,
            "env": self.env.get_rng_state(),
            "learner_env": self.learner_env.get_rng_state(),
            "noise_generator": self.noise_generator.get_state(),
            "step_credit": self._step_credit,
            "migrated": self._migrated,
            "best_phi": self.best_phi,
        }

    def load_state_dict(self, state: dict) -> None:
        self.mainland.load_state_dict(state["mainland"])
        self.lineage.load_state_dict(state["lineage"])
        for learner, s in zip(self.learners, state["learners"], strict=True):
            learner.load_state_dict(s)
        if state["buffers"] is not None:
            self.buffers.load_state_dict(state["buffers"])
        self.env.set_rng_state(state["env"])
        self.learner_env.set_rng_state(state["learner_env"])
        self.noise_generator.set_state(state["noise_generator"])
        self._step_credit = state["step_credit"]
        self._migrated = state["migrated"]
        self.best_phi = state["best_phi"]


__all__ = ["MERL", "MERLConfig"]
