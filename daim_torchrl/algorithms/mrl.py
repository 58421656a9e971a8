"""MRL, Malthusian Reinforcement Learning (Leibo et al. 2019), as DA-IM's paper runs it (section 4.4).

One :meth:`MRL.step` is one iteration::

    on each of K islands (env instances), E teams: every class-c slot     the islands' populations
        is an individual of a species of class c, drawn from the island's
        species shares softmax(w[k, c])
    every species: one PPO update on its individuals' episodes on every    species pool experience across islands
        island, on the env's mixed reward (1 - w) r_d + w (team reward)
    w[k, c] <- w[k, c] + alpha * composition_gradient(w[k, c], f[k, c], nu)  Malthusian: a species' share on an
                                                                           island grows with its fitness there

No mainland and no evolution: the species are the only policies. The fitness f[k, c, n] of species n on island k
is its individuals' mean episode return there. DA-IM's paper gives MRL 5 islands, alpha = 1e-5 and nu = 0.01 and
reports the average and the best team; the other choices are in docs/baselines.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms.base import Algorithm
from daim_torchrl.alignment import composition_gradient
from daim_torchrl.config import check_device
from daim_torchrl.envs import EnvConfig, MiningEnv
from daim_torchrl.learner_reward import LearnerReward, RewardConfig
from daim_torchrl.learners import LearnerGroup, PPOConfig, PPOLearner
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.seeding import split_seeds
from daim_torchrl.teams import TeamBatch
from daim_torchrl.validation import Validated, param


@dataclass
class MRLConfig(Validated):
    """Malthusian RL on the mining problems (docs/baselines.md)."""

    env: EnvConfig = field(default_factory=EnvConfig)
    islands: int = param(5, ge=1)
    """K, environment instances with their own species shares (DA-IM's paper: 5)."""
    episodes_per_island: int = param(8, ge=1)
    """Teams (episodes) per island per iteration."""
    species_per_class: int = param(4, ge=1)
    """Species (policies) of each class."""
    alpha: float = param(1e-5, ge=0)
    """Adaptation rate of the species shares (DA-IM's paper, for DA-IM and MRL: 1e-5)."""
    nu: float = param(0.01, ge=0)
    """Regularization rate of the species shares (DA-IM's paper: 0.01)."""
    team_weight: float = param(0.5, ge=0, le=1)
    """w of the mixed reward ``(1 - w) r_d + w * team reward`` the species train on (the env's
    ``agent_reward="mixed"``; the paper gives no value)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Terms added to the species' reward (:mod:`daim_torchrl.learner_reward`, DA-IM's learner reward; not MRL's:
    the ``mrl_shaped`` comparison method). Both 0: none."""
    reported_elites: int = param(5, ge=1)
    """The iteration's best teams that :meth:`MRL.elite_teams` returns (Table 1's EAV; the mainlands' 5 elites)."""
    hidden_dim: int = param(64, ge=1)
    """Width of the actor's 3 hidden layers (the paper's actor)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    seed: int = 0
    """Root seed, split into one seed per component (``split_seeds``)."""
    device: str = "cpu"
    """torch device, checked against what this machine has."""

    def check(self) -> None:
        check_device(self.device, f"{type(self).__name__}.device")


class MRL(Algorithm):
    """Malthusian RL: ``step()`` plays every island's teams, updates every species and the species shares.

    Attributes:
        env: one batched env of ``islands x episodes_per_island`` rows (row r is on island ``r // E``), with the
            mixed agent reward.
        w: (K, 3, N) float64 species weights; ``shares`` = softmax over the last dim.
        learners: ``learners[c][n]``, the :class:`PPOLearner` of species n of class c.
        pools: one :class:`PolicyPool` of N species actors per class (refreshed every iteration).
    """

    kind = "mrl"

    def __init__(self, config: MRLConfig) -> None:
        super().__init__()
        self.config = config
        K, E, N = config.islands, config.episodes_per_island, config.species_per_class
        device = torch.device(config.device)
        mining = dataclasses.replace(config.env.mining_config(), agent_reward="mixed",
                                     team_reward_weight=float(config.team_weight))
        num_classes = mining.num_classes
        names = ("env", "draw", "noise", *(f"species{c}_{n}" for c in range(num_classes) for n in range(N)))
        seeds = split_seeds(config.seed, names)
        self.env = MiningEnv(mining, num_envs=K * E, device=device, seed=seeds["env"])
        self.actor = ActorConfig(obs_dim=mining.obs_dim, hidden_dim=config.hidden_dim)
        self.learners = [[PPOLearner(self.actor, config.ppo, device=device, seed=seeds[f"species{c}_{n}"])
                          for n in range(N)] for c in range(num_classes)]
        #: Updates every species' learner as one batched stack (one after another in Ray actors).
        self.learner_group = LearnerGroup(notify=lambda message: self.notify(message))
        #: Per class, the species' reward on their episodes (``learner_reward``), or None: the stored one.
        self.rewards = [None] * num_classes
        if config.reward.shaped:
            self.rewards = [LearnerReward.of(c, config.reward, self.env.rules) for c in range(num_classes)]
        self.pools = [PolicyPool(self.actor, N, device=device) for _ in range(num_classes)]
        self._refresh_pools()
        self.w = torch.zeros(K, num_classes, N, dtype=torch.float64, device=device)
        self.draw_generator = torch.Generator(device=device).manual_seed(seeds["draw"])
        self.noise_generator = torch.Generator(device=device).manual_seed(seeds["noise"])
        #: (S,) every team's composition: the problem's default.
        self._composition = torch.as_tensor(mining.default_classes, dtype=torch.long, device=device)
        #: (K * E,) the island of every env row.
        self._island = torch.arange(K, device=device).repeat_interleave(E)
        self._best: TeamBatch | None = None
        self._elites: TeamBatch | None = None

    @property
    def env_config(self):
        return self.env.config

    @property
    def shares(self) -> torch.Tensor:
        """(K, 3, N) float64: each island's share of each class's species, softmax(w)."""
        return torch.softmax(self.w, dim=-1)

    def _refresh_pools(self) -> None:
        for pool, species in zip(self.pools, self.learners, strict=True):
            flats = torch.stack([learner.actor_flat() for learner in species])
            if len(pool) == 0:
                pool.add(flats)
            else:
                pool.set_flat(torch.arange(len(pool), device=flats.device), flats)

    def draw_teams(self) -> TeamBatch:
        """(K * E, S) teams: row r on island ``r // E``, each class-c slot a species drawn from that island's
        shares of class c."""
        rows = self._island.numel()
        classes = self._composition.unsqueeze(0).expand(rows, -1)
        probs = self.shares[self._island.unsqueeze(1), classes]  # (rows, S, N)
        flat = torch.multinomial(probs.reshape(-1, probs.shape[-1]).float(), 1, generator=self.draw_generator)
        return TeamBatch(classes.clone(), flat.view(rows, -1))

    def _step(self) -> dict[str, float]:
        cfg = self.config
        K, N = cfg.islands, cfg.species_per_class
        teams = self.draw_teams()
        result = evaluate_teams(self.env, self.pools, teams, action_noise=cfg.ppo.action_std, clip_noise=False,
                                generator=self.noise_generator)
        self.frames += int(result[keys.FRAMES].sum())
        trajectories = result[keys.TRAJECTORIES][:, 0]  # (K E, S, T)
        valid = trajectories.get(keys.VALID)
        returns = (trajectories.get(keys.NEXT_AGENT_REWARD).squeeze(-1) * valid).sum(-1)  # (K E, S)
        metrics: dict[str, float] = {}
        names = self.env.config.class_names
        # One PPO update per species, on all its islands' individuals; every species at once.
        playing, episodes, rewards = [], [], []
        for c, species in enumerate(self.learners):
            for n, learner in enumerate(species):
                mine = (teams.classes == c) & (teams.policy_ids == n)  # (K E, S)
                if bool(mine.any()):
                    playing.append(learner)
                    episodes.append(trajectories[mine])
                    rewards.append(self.rewards[c])
        self.learner_group.update(playing, episodes, reward_fns=rewards)
        self.update_shares(teams, returns)
        self._refresh_pools()
        phi = result[keys.PHI]
        best = int(phi.argmax())
        self._best = teams[best : best + 1]
        self._elites = teams[torch.argsort(phi, descending=True, stable=True)[: self.config.reported_elites]]
        self.best_phi = max(self.best_phi, float(phi[best]))
        island_phi = phi.view(K, -1).mean(1)
        metrics.update({"mainland/best_phi": float(phi[best]), "mainland/mean_phi": float(phi.mean()),
                        "mainland/best_phi_so_far": self.best_phi, "mrl/best_island_mean_phi": float(island_phi.max())})
        shares = self.shares.mean(0)  # (3, N) over islands
        for c, name in enumerate(names):
            if bool((self._composition == c).any()):
                for n in range(N):
                    metrics[f"mrl/share/{name}/{n}"] = float(shares[c, n])
        return metrics

    def update_shares(self, teams: TeamBatch, returns: torch.Tensor) -> torch.Tensor:
        """The Malthusian step: ``w[k, c] += alpha * composition_gradient(w[k, c], f[k, c], nu)`` for every island k
        and every class c of the composition, with f = :meth:`species_fitness`. Returns f (K, 3, N)."""
        fitness = self.species_fitness(teams, returns)
        for c in range(len(self.learners)):
            if bool((self._composition == c).any()):
                self.w[:, c] += self.config.alpha * composition_gradient(self.w[:, c], fitness[:, c], self.config.nu)
        return fitness

    def species_fitness(self, teams: TeamBatch, returns: torch.Tensor) -> torch.Tensor:
        """(K, 3, N) float64: mean episode return of each species' individuals on each island, from ``teams``
        (K E, S) as :meth:`draw_teams` and their slots' ``returns`` (K E, S); a species absent from an island
        gets the share-weighted mean of the present ones (no push either way)."""
        K, N, C = self.config.islands, self.config.species_per_class, len(self.learners)
        island = self._island.unsqueeze(1).expand_as(teams.classes)
        index = (island * C + teams.classes) * N + teams.policy_ids  # (K E, S) into (K, C, N)
        total = torch.zeros(K * C * N, dtype=torch.float64, device=returns.device)
        count = torch.zeros_like(total)
        total.index_add_(0, index.reshape(-1), returns.reshape(-1).to(torch.float64))
        count.index_add_(0, index.reshape(-1), torch.ones(index.numel(), dtype=torch.float64, device=returns.device))
        total, count = total.view(K, C, N), count.view(K, C, N)
        present = count > 0
        mean = total / count.clamp_min(1)
        weights = self.shares * present
        fallback = (weights * mean).sum(-1, keepdim=True) / weights.sum(-1, keepdim=True).clamp_min(1e-300)
        return torch.where(present, mean, fallback)

    def best_team(self):
        return None if self._best is None else (self.pools, self._best)

    def elite_teams(self):
        """The iteration's ``reported_elites`` best teams (best first) and the species pools."""
        return None if self._elites is None else (self.pools, self._elites)

    def state_dict(self) -> dict:
        return {
            "learners": [[learner.state_dict() for learner in species] for species in self.learners],
            "w": self.w.clone(),
            "env": self.env.get_rng_state(),
            "draw_generator": self.draw_generator.get_state(),
            "noise_generator": self.noise_generator.get_state(),
            "best": None if self._best is None else (self._best.classes.clone(), self._best.policy_ids.clone()),
            "elites": None if self._elites is None else (self._elites.classes.clone(), self._elites.policy_ids.clone()),
            "best_phi": self.best_phi,
        }

    def load_state_dict(self, state: dict) -> None:
        for species, saved in zip(self.learners, state["learners"], strict=True):
            for learner, s in zip(species, saved, strict=True):
                learner.load_state_dict(s)
        self._refresh_pools()
        self.w.copy_(state["w"])
        self.env.set_rng_state(state["env"])
        self.draw_generator.set_state(state["draw_generator"])
        self.noise_generator.set_state(state["noise_generator"])
        self._best = None if state["best"] is None else TeamBatch(*state["best"])
        self._elites = None if state["elites"] is None else TeamBatch(*state["elites"])
        self.best_phi = state["best_phi"]


__all__ = ["MRL", "MRLConfig"]
