"""The learners' team alone: one DDPG learner per class, trained on DA-IM's learner reward, no mainland, no islands.

The control of the comparison (docs/results.md): what DA-IM's islands' learners, trained and played as one team
every generation (``DAIMConfig.learners_team``), reach without the mainland's population, its experience,
the archives and the diversity search. Each ``step()``:

    the learners' team plays ``episodes`` noisy episodes              every class-c slot plays learner c
    every transition -> its class's replay buffer                      (uniform random actions first)
    each class's learner: ``updates`` DDPG minibatches     on the learner reward, all as one stack

The champion (:meth:`LearnersTeam.elite_teams`) is the learners' noiseless team. Every env step counts as a frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms.base import Algorithm
from daim_torchrl.buffers import ClassReplayBuffers, ReplayConfig
from daim_torchrl.config import check_device
from daim_torchrl.envs import EnvConfig
from daim_torchrl.learner_reward import LearnerReward, RewardConfig
from daim_torchrl.learners import DDPGConfig, DDPGLearner, LearnerGroup
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_learners
from daim_torchrl.seeding import split_seeds
from daim_torchrl.teams import TeamBatch
from daim_torchrl.validation import Validated, param


@dataclass
class LearnersTeamConfig(Validated):
    """The learners' team alone. Defaults are DA-IM's (``PRESETS["daim"]``): its generation learners'
    episodes, noise and updates, its islands' DDPG, replay and learner reward."""

    env: EnvConfig = field(default_factory=EnvConfig)
    hidden_dim: int = param(64, ge=1)
    """Actor width (DA-IM's actor)."""
    episodes: int = param(16, ge=1)
    """Noisy episodes of the learners' team per step (``DAIMConfig.learners_team.episodes``)."""
    updates: int = param(100, ge=0)
    """DDPG minibatches of each learner per step (``DAIMConfig.learners_team.updates``)."""
    noise: float = param(0.3, ge=0)
    """Std of the Gaussian action noise of those episodes (``DAIMConfig.learners_team.noise``)."""
    random_frames: int = param(4000, ge=0)
    """Uniform random actions in the first frames (``ExploreConfig.random_frames``): the learners' own
    exploration, where DA-IM's buffers start from the mainland's random population."""
    learner: DDPGConfig = field(default_factory=DDPGConfig)
    replay: ReplayConfig = field(default_factory=lambda: ReplayConfig(capacity=50_000, episode_capacity=1))
    """Per-class replay buffers (DA-IM's laptop presets: 50,000 rows, batch 256)."""
    reward: RewardConfig = field(default_factory=lambda: RewardConfig(fire_bonus=0.5, transition_bonus=10.0))
    """The learner reward (:mod:`daim_torchrl.learner_reward`), DA-IM's."""
    seed: int = 0
    """Root seed, split into one seed per component (``split_seeds``): same seed, same run on CPU."""
    device: str = "cpu"
    """torch device, checked against what this machine has."""

    def check(self) -> None:
        check_device(self.device, f"{type(self).__name__}.device")


class LearnersTeam(Algorithm):
    """The learners' team alone: ``step()`` is one round of noisy episodes and DDPG updates (module docstring).

    Attributes:
        env: the learners' env (``episodes`` rows).
        learners: one :class:`DDPGLearner` per class.
        buffers: one replay buffer per class, filled by the team's episodes.
    """

    kind = "learners_team"

    def __init__(self, config: LearnersTeamConfig) -> None:
        super().__init__()
        self.config = config
        seeds = split_seeds(config.seed, ("env", "buffers", "noise", "learner0", "learner1", "learner2"))
        device = torch.device(config.device)
        self.env = config.env.make(config.episodes, device=device, seed=seeds["env"])
        mining = self.env.config
        self.actor = ActorConfig(obs_dim=mining.obs_dim, hidden_dim=config.hidden_dim)
        num_classes = mining.num_classes
        self.learners = [DDPGLearner(self.actor, config.learner, device=device, seed=seeds[f"learner{c}"])
                         for c in range(num_classes)]
        self.buffers = ClassReplayBuffers(num_classes, config.replay, device=device, seed=seeds["buffers"])
        self.noise_generator = torch.Generator(device=device).manual_seed(seeds["noise"])
        self.learner_group = LearnerGroup(notify=lambda message: self.notify(message))
        self.pools = [PolicyPool(self.actor, 1, device=device) for _ in range(num_classes)]
        for pool, learner in zip(self.pools, self.learners, strict=True):
            pool.add(learner.actor_flat().unsqueeze(0))
        #: (S,) the team's composition: the problem's default.
        self.composition = torch.as_tensor(mining.default_classes, dtype=torch.long, device=device)
        self.rewards = [LearnerReward.of(c, config.reward, self.env.rules) for c in range(num_classes)]

    @property
    def env_config(self):
        return self.env.config

    def _step(self) -> dict[str, float]:
        cfg = self.config
        flats = [learner.actor_flat() for learner in self.learners]
        result = evaluate_learners(self.env, self.pools, flats, self.composition, cfg.episodes,
                                   action_noise=cfg.noise, generator=self.noise_generator,
                                   random_actions=self.frames < cfg.random_frames)
        self.frames += int(result[keys.FRAMES].sum())
        self.buffers.extend(result[keys.TRAJECTORIES])
        ready = [c for c in range(len(self.learners)) if cfg.updates and len(self.buffers[c]) > 0]
        stats = self.learner_group.update([self.learners[c] for c in ready], [self.buffers[c] for c in ready],
                                          cfg.updates, reward_fns=[self.rewards[c] for c in ready])
        phi = result[keys.PHI]
        self.best_phi = max(self.best_phi, float(phi.max()))
        metrics = {"mainland/best_phi": float(phi.max()), "mainland/best_phi_so_far": self.best_phi,
                   "mainland/mean_phi": float(phi.mean())}
        names = self.env.config.class_names
        for c, s in zip(ready, stats, strict=True):
            metrics[f"learner/{names[c]}/loss_value"] = s["loss_value"]
            metrics[f"learner/{names[c]}/loss_actor"] = s["loss_actor"]
        self._refresh_pools()
        return metrics

    def _refresh_pools(self) -> None:
        for pool, learner in zip(self.pools, self.learners, strict=True):
            pool.set_flat(0, learner.actor_flat().unsqueeze(0))

    def best_team(self):
        """The learners' noiseless team (every class-c slot plays learner c), or None before the first step."""
        if self.iteration == 0:
            return None
        classes = self.composition.unsqueeze(0).clone()
        return self.pools, TeamBatch(classes, torch.zeros_like(classes))

    def state_dict(self) -> dict:
        return {
            "learners": [learner.state_dict() for learner in self.learners],
            "buffers": self.buffers.state_dict() if self.checkpoint_buffers else None,
            "env": self.env.get_rng_state(),
            "noise_generator": self.noise_generator.get_state(),
            "best_phi": self.best_phi,
        }

    def load_state_dict(self, state: dict) -> None:
        for learner, s in zip(self.learners, state["learners"], strict=True):
            learner.load_state_dict(s)
        if state["buffers"] is not None:
            self.buffers.load_state_dict(state["buffers"])
        self.env.set_rng_state(state["env"])
        self.noise_generator.set_state(state["noise_generator"])
        self.best_phi = state["best_phi"]
        self._refresh_pools()


__all__ = ["LearnersTeam", "LearnersTeamConfig"]
