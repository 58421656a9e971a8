"""IM, the Island Model for asymmetric agents (Dixit and Tumer; DA-IM's reference [11] and baseline).

One :meth:`IM.step` is one iteration::

    the mainland (CCEA, Algorithm 3): N generations on phi              mainland experience stays there
    the islands' team plays R episodes, N(0, std^2) on every action      the islands' own rollouts (frames count)
    each class's island: one PPO update on its slots' episodes, on r_d   on-policy, never mainland experience
    k migrant teams replace the mainland's last teams                     island actors, then weight perturbations

As DA-IM describes it (section 5.1): the islands train "a collection of policies ... using an on-policy gradient
method" and use "weight perturbation for mutation ... to increase coverage", and the islands and the mainland
"learn independently from disjoint experiences". IM's code is not public; every choice is in docs/baselines.md.
Every slot of class c in the islands' team plays island c's actor (one batched env call for all islands), and
migrant team j > 0 plays the mainland's mutation operator applied to each island's actor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms.base import StopRequested
from daim_torchrl.algorithms.ccea import CCEA, CCEAConfig
from daim_torchrl.algorithms.mainland_based import MainlandAlgorithm
from daim_torchrl.config import check_device
from daim_torchrl.diagnostics import actable_kinds, migration_counts
from daim_torchrl.envs import EnvConfig
from daim_torchrl.learner_reward import LearnerReward, RewardConfig
from daim_torchrl.learners import LearnerGroup, PPOConfig, PPOLearner
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.operators import perturb
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_learners
from daim_torchrl.seeding import split_seeds
from daim_torchrl.validation import Validated, param


def _im_mainland() -> MainlandConfig:
    """The mainland of the ``daim_fixes`` comparison (population 50, 5 elites, class-block crossover, one
    policy per class and team): IM's paper gives none, and the pair then differs in its islands only."""
    return MainlandConfig(population_size=50, num_elites=5, crossover="class_blocks", mutation_unit="team_policy")


@dataclass
class IMConfig(Validated):
    """The Island Model. The mainland is CCEA's; the islands are PPO learners (docs/baselines.md)."""

    env: EnvConfig = field(default_factory=EnvConfig)
    mainland: MainlandConfig = field(default_factory=_im_mainland)
    generations: int = param(10, ge=1)
    """Mainland generations per iteration, between two migrations (DA-IM's laptop N)."""
    hidden_dim: int = param(64, ge=1)
    """Width of the actor's 3 hidden layers (the paper's actor)."""
    tie_break: Literal["none", "transitions", "transitions_dense"] = "transitions"
    """Mainland ranking of equal-phi teams (``CCEAConfig.tie_break``; the ``ccea_fixes`` comparison's)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    island_rollouts: int = param(32, ge=1)
    """Episodes of the islands' team per iteration (each island learns from its class's slots in them)."""
    migrants: int = param(5, ge=1)
    """Teams migrated per iteration: the islands' actors, then ``migrants - 1`` teams of their mutations."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Terms added to r_d (:mod:`daim_torchrl.learner_reward`, DA-IM's learner reward; both 0: the paper's r_d)."""
    seed: int = 0
    """Root seed, split into one seed per component (``split_seeds``)."""
    device: str = "cpu"
    """torch device, checked against what this machine has."""

    def check(self) -> None:
        room = self.mainland.population_size - self.mainland.num_elites
        if self.migrants > room:
            self.fail("migrants", f"<= mainland.population_size - mainland.num_elites = {room} (the migrants "
                      "replace non-elite teams)")
        check_device(self.device, f"{type(self).__name__}.device")


class IM(MainlandAlgorithm):
    """The Island Model: ``step()`` is N mainland generations, one PPO update per island, one migration.

    Attributes:
        ccea: the mainland (a :class:`CCEA`; ``mainland`` and ``env`` are its).
        island_env: the islands' env (``island_rollouts`` rows) on the mainland's map.
        learners: one :class:`PPOLearner` per class (island).
    """

    kind = "im"

    def __init__(self, config: IMConfig) -> None:
        super().__init__()
        self.config = config
        seeds = split_seeds(config.seed, ("mainland", "island_env", "noise", "mutation", "learner0", "learner1",
                                          "learner2"))
        device = torch.device(config.device)
        self.ccea = CCEA(CCEAConfig(env=config.env, mainland=config.mainland, hidden_dim=config.hidden_dim,
                                    tie_break=config.tie_break, seed=seeds["mainland"], device=config.device))
        self.mainland, self.env = self.ccea.mainland, self.ccea.env
        mining = self.env.config
        self.island_env = config.env.make(config.island_rollouts, device=device, seed=seeds["island_env"])
        self.island_env.set_layout(self.env.layout)  # one problem: the islands play the mainland's map
        self.actor = ActorConfig(obs_dim=mining.obs_dim, hidden_dim=config.hidden_dim)
        self.learners = [PPOLearner(self.actor, config.ppo, device=device, seed=seeds[f"learner{c}"])
                         for c in range(mining.num_classes)]
        #: Updates every island's learner as one batched stack (one after another in Ray actors).
        self.learner_group = LearnerGroup(notify=lambda message: self.notify(message))
        self._pools = [PolicyPool(self.actor, 1, device=device) for _ in self.learners]
        for pool, learner in zip(self._pools, self.learners, strict=True):
            pool.add(learner.actor_flat().unsqueeze(0))
        #: (S,) the islands' team's and the migrants' composition: the problem's default.
        self._composition = torch.as_tensor(mining.default_classes, dtype=torch.long, device=device)
        self.noise_generator = torch.Generator(device=device).manual_seed(seeds["noise"])
        self.mutation_generator = torch.Generator(device=device).manual_seed(seeds["mutation"])
        self._actable = actable_kinds(self.env.rules)
        #: Generations of the current iteration done (a stop inside the iteration resumes after them).
        self._generations_done = 0
        #: Mainland metrics of the iteration's last generation.
        self._last_generation: dict[str, float] = {}
        self._migrated = False
        #: The best rank of the last migrants in the generation after their migration (None before one).
        self._migrant_rank: int | None = None

    @property
    def mid_iteration(self) -> bool:
        return self._generations_done > 0

    def reward(self, class_index: int):
        """Island ``class_index``'s reward on episodes (B, T), the learner reward of ``config.reward`` applied step-wise;
        None when it is the stored r_d."""
        if not self.config.reward.shaped:
            return None
        return LearnerReward(class_index, self.config.reward, self._actable)

    def _step(self) -> dict[str, float]:
        metrics: dict[str, float] = {}
        while self._generations_done < self.config.generations:  # the mainland, on phi alone
            if self._generations_done > 0 and self.should_stop():
                raise StopRequested
            frames = self.ccea.frames
            self._last_generation = {k: v for k, v in self.ccea.step().items() if k.startswith("mainland/")}
            if self._migrated and self._generations_done == 0:
                self._migrant_rank = self._best_migrant_rank()
            self.frames += self.ccea.frames - frames
            self.best_phi = max(self.best_phi, self.ccea.best_phi)
            self._generations_done += 1
            for hook in self.generation_hooks:
                hook(self, {**self._last_generation, "frames": float(self.frames)})
        if self._migrant_rank is not None:
            metrics["diag/migrant_best_rank"] = float(self._migrant_rank)
        metrics.update(self._islands())
        elites, lineage = self.mainland.elites, self.mainland.lineage
        metrics.update(migration_counts(elites.classes, self.mainland.team_uids(elites), lineage,
                                        lineage.uids_of("island_pg", "island_mutation"), self.env.config.class_names,
                                        "island"))
        self._migrate()
        self._generations_done = 0
        metrics.update({**self._last_generation, "mainland/best_phi_so_far": self.best_phi})
        return metrics

    def _islands(self) -> dict[str, float]:
        """The islands' team plays ``island_rollouts`` noisy episodes; each island's PPO update on its slots."""
        cfg = self.config
        flats = [learner.actor_flat() for learner in self.learners]
        result = evaluate_learners(self.island_env, self._pools, flats, self._composition, cfg.island_rollouts,
                                   action_noise=cfg.ppo.action_std, clip_noise=False, generator=self.noise_generator)
        self.frames += int(result[keys.FRAMES].sum())
        trajectories = result[keys.TRAJECTORIES][:, 0]  # (R, S, T)
        metrics = {"island/phi_mean": float(result[keys.PHI].mean()), "island/phi_best": float(result[keys.PHI].max())}
        names = self.env.config.class_names
        classes, episodes = [], []
        for c in range(len(self.learners)):
            slots = (self._composition == c).nonzero().squeeze(1)
            if slots.numel() > 0:
                classes.append(c)
                episodes.append(trajectories[:, slots].reshape(-1, trajectories.shape[-1]))  # (R * m_c, T)
        # Every island at once: one batched stack, or (learners in Ray actors) all sent before any is read.
        stats = self.learner_group.update([self.learners[c] for c in classes], episodes,
                                          reward_fns=[self.reward(c) for c in classes])
        for c, data, update in zip(classes, episodes, stats, strict=True):
            rd = data.get(keys.NEXT_AGENT_REWARD).squeeze(-1)[data.get(keys.VALID)]
            metrics[f"island/{names[c]}/loss_objective"] = update["loss_objective"]
            metrics[f"island/{names[c]}/loss_critic"] = update["loss_critic"]
            metrics[f"island/{names[c]}/rd_mean"] = float(rd.mean())
        return metrics

    def _migrate(self) -> None:
        """``migrants`` teams replace the next population's last teams: team 0 plays the islands' actors, team
        j > 0 a mutation of each (the mainland's operator); each policy gets a lineage uid (the actors
        ``island_pg``, their mutations ``island_mutation`` with the actor's uid as parent)."""
        k, lineage, generation = self.config.migrants, self.mainland.lineage, self.mainland.generation
        classes = self._composition.unsqueeze(0).expand(k, -1)
        policies = []
        for c, learner in enumerate(self.learners):
            m = int((self._composition == c).sum())
            if m == 0:
                policies.append(None)
                continue
            actor = learner.actor_flat().unsqueeze(0)
            mutants = actor[:0]
            if k > 1:
                mutants, _ = perturb(actor.expand(k - 1, -1), self.config.mainland, self.mutation_generator)
            uids = lineage.new_uids(k)
            lineage.record(uids[:1], torch.full_like(uids[:1], -1), class_index=c, generation=generation, origin="island_pg")
            if k > 1:
                lineage.record(uids[1:], uids[:1].expand(k - 1), class_index=c, generation=generation, origin="island_mutation")
            flats = torch.cat([actor, mutants])
            policies.append((flats.repeat_interleave(m, 0), uids.to(self.mainland.device).repeat_interleave(m)))
        self.mainland.migrate(classes, policies)
        self._migrated = True

    def _best_migrant_rank(self) -> int:
        """The best rank (0: best) in this generation of the teams migrated before it (its last rows)."""
        told = self.ccea.last_told
        P, k = self.config.mainland.population_size, self.config.migrants
        return min(told.rank_of(row) for row in range(P - k, P))

    def state_dict(self) -> dict:
        return {
            "ccea": self.ccea.state_dict(),
            "ccea_frames": self.ccea.frames,
            "ccea_iteration": self.ccea.iteration,
            "learners": [learner.state_dict() for learner in self.learners],
            "island_env": self.island_env.get_rng_state(),
            "noise_generator": self.noise_generator.get_state(),
            "mutation_generator": self.mutation_generator.get_state(),
            "generations_done": self._generations_done,
            "last_generation": dict(self._last_generation),
            "migrated": self._migrated,
            "migrant_rank": self._migrant_rank,
            "best_phi": self.best_phi,
        }

    def load_state_dict(self, state: dict) -> None:
        self.ccea.load_state_dict(state["ccea"])
        self.ccea.frames, self.ccea.iteration = state["ccea_frames"], state["ccea_iteration"]
        for learner, s in zip(self.learners, state["learners"], strict=True):
            learner.load_state_dict(s)
        self.island_env.set_rng_state(state["island_env"])
        self.noise_generator.set_state(state["noise_generator"])
        self.mutation_generator.set_state(state["mutation_generator"])
        self._generations_done = state["generations_done"]
        self._last_generation = dict(state["last_generation"])
        self._migrated = state["migrated"]
        self._migrant_rank = state["migrant_rank"]
        self.best_phi = state["best_phi"]


__all__ = ["IM", "IMConfig"]
