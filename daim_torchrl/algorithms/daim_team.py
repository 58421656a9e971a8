"""The islands' learners trained and migrated as one team every mainland generation: MERL's structure inside DA-IM.

Not in the paper (docs/deviations.md), where the islands' products reach the mainland only through the archives.
:class:`GenerationTeam` is a generation hook (``Algorithm.on_generation``) that DA-IM attaches first when
``DAIMConfig.learners_team.episodes > 0``. After each ``Mainland.tell``::

    the islands' learners (theta^pg of each class) play ``episodes`` noisy episodes as one team,
        in the composition of the generation's best team; every transition -> R_i, every frame counted
    each island's learner: ``updates`` DDPG minibatches on R_i with its island's reward, all as one stack
    that team replaces the next population's last team (``Mainland.migrate_team``)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from daim_torchrl import keys
from daim_torchrl.policies import PolicyPool
from daim_torchrl.rollout import evaluate_learners
from daim_torchrl.validation import Validated, param


@dataclass
class GenerationTeamConfig(Validated):
    """The learners' team of every generation (``episodes`` 0: off, the paper)."""

    episodes: int = param(0, ge=0)
    """Noisy episodes the team plays per generation; their transitions go to R_i."""
    updates: int = param(100, ge=0)
    """DDPG minibatches of each island's learner per generation."""
    noise: float = param(0.3, ge=0)
    """Std of the Gaussian action noise of those episodes."""


class GenerationTeam:
    """The learners' team as a generation hook of a DA-IM run (``daim``, built up to its islands).

    Attributes:
        env: the team's env (``episodes`` rows) on the mainland's map; generator: its action noise.
        log: per generation of the current iteration, the team's mean ``phi`` and the ``rank`` (0 = best) its
            migrant got in the next generation (``diag/generation_learners/...``).
    """

    def __init__(self, daim, config: GenerationTeamConfig, seed: int) -> None:
        self.config = config
        device = torch.device(daim.config.device)
        self.env = daim.config.env.make(config.episodes, device=device, seed=seed)
        self.env.set_layout(daim.env.layout)
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self.pools = [PolicyPool(island.actor, 1, device=device) for island in daim.islands]
        for island, pool in zip(daim.islands, self.pools, strict=True):
            pool.add(island.learner.actor_flat().unsqueeze(0))
        self.log: dict[str, list[float]] = {"phi": [], "rank": []}

    def __call__(self, daim, metrics: dict[str, float]) -> None:
        """After generation ``daim._generations_done`` of the iteration was told (``daim._last``): log last
        generation's migrant's rank, play, train and migrate the team; ``metrics["frames"]`` counts its frames."""
        cfg, told = self.config, daim._last.told
        if daim._generations_done > 1:  # last generation's migrant is the last team of this one
            self.log["rank"].append(float(told.rank_of(daim.config.mainland.population_size - 1)))
        classes = daim.mainland.elites.classes[:1]  # the composition of this generation's best team
        flats = [island.learner.actor_flat() for island in daim.islands]
        result = evaluate_learners(self.env, self.pools, flats, classes[0], cfg.episodes, action_noise=cfg.noise,
                                   generator=self.generator)
        daim.frames += int(result[keys.FRAMES].sum())
        daim.buffers.extend(result[keys.TRAJECTORIES])
        self.log["phi"].append(float(result[keys.PHI].mean()))
        ready = [island for island in daim.islands if cfg.updates and len(daim.buffers[island.class_index]) > 0]
        daim.learner_group.update([island.learner for island in ready], [daim.buffers[island.class_index] for island in ready],
                                  cfg.updates, reward_fns=[island.reward_fn for island in ready])
        daim.mainland.migrate_team(classes[0], flats)
        metrics["frames"] = float(daim.frames)

    def take_log(self) -> dict[str, list[float]]:
        """This iteration's :attr:`log`, and a fresh one for the next."""
        log, self.log = self.log, {"phi": [], "rank": []}
        return log

    def state_dict(self) -> dict:
        return {"env": self.env.get_rng_state(), "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.env.set_rng_state(state["env"])
        self.generator.set_state(state["generator"])


__all__ = ["GenerationTeam", "GenerationTeamConfig"]
