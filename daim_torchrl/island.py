"""The island of one agent class (paper section 3.2, Figure 2, Algorithm 4).

An island holds, for one class i: the class's replay buffer R_i (shared with the mainland's rollouts), a DDPG
learner, a behavior space (trajectory autoencoder), an elite archive A^E, a novelty archive A^N and an
OpenAI-ES. :meth:`Island.step` runs Algorithm 4:

1. ``update_projection``: refit the behavior space on the class's episodes, re-encode both archives (line 2);
2. draw a start policy theta^n from the elite archive with probability proportional to Phi (line 3);
3. N ES steps on novelty psi (equation 1): every perturbation is rolled out in place of a class-i slot of an
   elite team, all Z perturbations in one batched env call, its episode encoded and scored against A^N (line 5);
4. N DDPG minibatches from R_i on the dense reward (line 6);
5. theta^pg and theta^n are evaluated in elite teams and added to both archives (line 7).

How theta^pg's fire output is trained is :attr:`IslandConfig.fire`, its reward :attr:`IslandConfig.reward`
(:mod:`daim_torchrl.learner_reward`): r_d depends on distance only, so DDPG on r_d alone gives the fire output no
useful gradient (``docs/islands.md``).

The ES rollouts are the only environment use of an island; they go through
:func:`daim_torchrl.rollout.evaluate_teams`, and their frames are counted in ``Island.frames``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.archives import EliteArchive, NoveltyArchive
from daim_torchrl.behavior import BehaviorConfig, BehaviorSpace
from daim_torchrl.buffers import (
    EpisodeStore,
)
from daim_torchrl.diagnostics import actable_kinds
from daim_torchrl.envs import MiningConfig, MiningEnv
from daim_torchrl.es import ESConfig, OpenAIES
from daim_torchrl.explorer import ExploreConfig, Explorer
from daim_torchrl.learner_reward import RewardConfig, learner_reward
from daim_torchrl.learners import DDPGConfig, DDPGLearner
from daim_torchrl.lineage import Lineage
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.seeding import split_seeds
from daim_torchrl.teams import TeamBatch


@dataclass
class IslandConfig:
    """Hyperparameters of one island."""

    num_updates: int = 1000
    """N of Algorithm 4: DDPG minibatches per island step (paper 4.4.2: 1000)."""
    es_steps: int | None = None
    """ES gradient steps per island step; ``None`` means ``num_updates`` (the paper uses N for both)."""
    novelty_k: int = 10
    """K of equation 1 (paper: not given; 10 as in NS-ES, Conti et al. 2018)."""
    es: ESConfig = field(default_factory=lambda: ESConfig(rank_normalize=True, antithetic=True))
    """The island's ES. ``ESConfig``'s own defaults are Algorithm 1 as written; the island turns on centred
    ranks and antithetic pairs, since novelty is positive and its scale changes with every refit of the behavior
    space (measured in docs/islands.md)."""
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    elite_capacity: int = 1000
    """Policies kept in the elite archive (lowest Phi evicted; see ``archives.py``)."""
    novelty_capacity: int = 10_000
    """Policies kept in the novelty archive (least recently seen evicted)."""
    product_episodes: int = 2
    """Elite teams each island product (theta^pg, theta^n) is evaluated in to get its Phi and episode."""
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    """theta^pg's own noisy episodes in elite teams and their replay (:mod:`daim_torchrl.explorer`; ``rollouts`` 0:
    none, the paper)."""
    candidate_slots: Literal["one", "team_policy"] = "one"
    """Where a candidate (ES perturbation, product) plays in its elite team. "one": in place of one uniformly
    chosen class-i slot. "team_policy": in every class-i slot that holds the same policy as that slot (all of
    them in teams that share one policy per class, ``MainlandConfig.mutation_unit="team_policy"``)."""
    fire: Literal["learned", "parent"] = "learned"
    """How theta^pg's class action (the fire output, third action) is trained (ours; docs/deviations.md).

    * "learned": the paper as written: DDPG trains all three outputs of its own actor, one lineage that continues
      across iterations. On r_d alone (which depends on distance only) the fire output gets no useful gradient:
      ``reward.fire_bonus`` gives it one.
    * "parent": each iteration the DDPG actor starts from theta^n's start policy (the elite drawn by Algorithm 4
      line 3; its own weights while A^E is empty) and DDPG trains (dx, dy) only, with the fire output held as
      the parent's exact function of the state: the hidden layers and the last layer's fire row stay the
      parent's and only the last layer's (dx, dy) rows learn (``DDPGLearner.update(frozen_outputs=(2,))``).
      theta^pg's parent uid is then that elite's.
    """
    reward: RewardConfig = field(default_factory=RewardConfig)
    """The DDPG learner's reward (:mod:`daim_torchrl.learner_reward`; both bonuses 0: the paper's r_d)."""

    def __post_init__(self) -> None:
        for name in ("num_updates", "novelty_k", "elite_capacity", "novelty_capacity", "product_episodes"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (0 if name == "num_updates" else 1):
                raise ValueError(f"IslandConfig.{name} must be a positive integer, got {value!r}")
        if self.es_steps is not None and (not isinstance(self.es_steps, int) or self.es_steps < 0):
            raise ValueError(f"IslandConfig.es_steps must be a non-negative integer or None, got {self.es_steps!r}")
        if self.candidate_slots not in ("one", "team_policy"):
            raise ValueError(f"IslandConfig.candidate_slots must be 'one' or 'team_policy', got {self.candidate_slots!r}")
        if self.fire not in ("learned", "parent"):
            raise ValueError(f"IslandConfig.fire must be 'learned' or 'parent', got {self.fire!r}")

    @property
    def num_es_steps(self) -> int:
        return self.num_updates if self.es_steps is None else self.es_steps


@dataclass
class EliteContext:
    """Teams the island plays its candidates in: the mainland's elite teams and the pools they index."""

    teams: TeamBatch
    pools: Sequence[PolicyPool]
    generation: int = 0
    """The mainland generation the elites come from (the birth generation recorded for the island's products)."""


@dataclass
class DiversitySearch:
    """One island step's OpenAI-ES on novelty (Algorithm 4 lines 4-5) as ask/tell, as pyribs' emitters.

    :meth:`ask` writes the Z perturbations of this ES step into their candidate entries of :attr:`pools` and
    returns them (Z, P); the caller rolls :attr:`teams` out with :attr:`pools` (one env row per team, the
    candidate k playing in team k) and hands the result to :meth:`tell`, which scores each candidate's episode by
    equation 1 against the island's novelty archive and steps the ES. After ``steps`` tells :attr:`done` is True and
    :meth:`result` gives theta^n. The island's frames count every told row.
    """

    island: Island
    es: OpenAIES
    teams: TeamBatch
    """(Z, S) the candidates' teams (indices into :attr:`pools`)."""
    pools: list
    """Per class, the teams' policies: class i holds the team-mates of that class, then the Z candidates."""
    slot: torch.Tensor
    """(Z,) the slot whose episode scores each candidate."""
    ids: torch.Tensor
    """(Z,) the candidates' entries in ``pools[i]``."""
    steps: int
    step: int = 0
    novelty_sum: float = 0.0

    @property
    def done(self) -> bool:
        return self.step >= self.steps

    def ask(self) -> torch.Tensor:
        """(Z, P) this ES step's perturbed policies, also written into their entries of :attr:`pools`."""
        island = self.island
        candidates = self.es.ask()
        if not bool(torch.isfinite(candidates).all()):
            raise IslandError(f"island {island.class_index}, iteration {island.iterations}: ES step {self.step} is non-finite")
        self.pools[island.class_index].set_flat(self.ids, candidates)
        return candidates

    def tell(self, result: TensorDict) -> None:
        """Score the episodes of the asked candidates (``evaluate_teams`` of :attr:`teams`, (Z,) rows) and step."""
        island = self.island
        island.frames += int(result[keys.FRAMES].sum())
        descriptors = island.behavior.encode(island._slot_episodes(result[keys.TRAJECTORIES], self.slot))
        psi = island.novelty.novelty(descriptors, island.config.novelty_k)  # equation 1
        self.es.tell(psi)
        self.novelty_sum += float(psi.mean())
        self.step += 1

    def run(self, env: MiningEnv, *, workspace: dict | None = None) -> None:
        """Ask and tell to the end, every step's candidates rolled out in ``env`` (``Z`` rows: the island's own)."""
        while not self.done:
            self.ask()
            self.tell(evaluate_teams(env, self.pools, self.teams, workspace=workspace))

    def result(self) -> tuple[torch.Tensor, dict[str, float]]:
        """theta^n (P,) and ``{"es_novelty": mean psi over the steps}``."""
        return self.es.theta, {"es_novelty": self.novelty_sum / max(1, self.steps)}


@dataclass
class IslandStep:
    """What :meth:`Island.begin_step` hands to :meth:`Island.finish_step`."""

    context: EliteContext
    """The elite context, cut to the teams with a slot of the island's class."""
    frames_before: int
    metrics: dict = field(default_factory=dict)
    drawn: bool = False
    """theta^n's start was drawn from A^E (else the DDPG actor)."""
    parent_uid: int = -1
    start: torch.Tensor | None = None
    theta: torch.Tensor | None = None
    search: DiversitySearch | None = None
    es_seconds: float = 0.0
    """Wall-clock seconds of the search (set by whoever ran it)."""
    product_uids: torch.Tensor | None = None
    """(2,) the uids theta^pg and theta^n get if archived (drawn from the lineage then, when None)."""


def run_searches(searches: Sequence[DiversitySearch], env: MiningEnv, *, workspace: dict | None = None) -> None:
    """Run several islands' searches to their end with every ES step's candidates of all of them in one
    ``evaluate_teams`` call of ``env`` (Algorithm 2 runs the islands "in parallel").

    The searches' teams are stacked (search k's Z teams after the earlier ones'), and per class their pools are
    concatenated once, each team's policy ids shifted by the entries before its search's; each ES step writes
    every search's asked candidates into their merged entries, rolls all teams out in one call and tells each
    search its own rows. The result of search k equals :meth:`Island.diversity_search` on an env whose episodes
    are those rows (the spawns come from ``env``'s generator, not the island's own env: the random stream of the
    candidates' episodes differs from the sequential path).

    Args:
        searches: from :meth:`Island.start_search`, with equal ``steps``.
        env: a :class:`MiningEnv` of the problem (on the islands' map); ``num_envs`` = the total of the searches'
            Z fits them in one chunk.
    """
    if not searches:
        return
    if len({search.steps for search in searches}) != 1:
        raise ValueError(f"run_searches: the searches must take equal steps, got {[s.steps for s in searches]}")
    num_classes = len(searches[0].pools)
    merged, ids, offsets = [], [], [[0] * num_classes for _ in searches]
    for c in range(num_classes):
        flats = []
        for k, search in enumerate(searches):
            offsets[k][c] = sum(f.shape[0] for f in flats)
            pool = search.pools[c]
            flats.append(pool.get_flat(torch.arange(len(pool), device=pool.device)))
        pool = searches[0].pools[c].empty(max(1, sum(f.shape[0] for f in flats)))
        total = torch.cat(flats)
        if total.shape[0]:
            pool.add(total)
        merged.append(pool)
    shifted = []
    for k, search in enumerate(searches):
        teams = search.teams
        shift = torch.tensor(offsets[k], dtype=torch.long, device=teams.classes.device)[teams.classes]
        shifted.append(TeamBatch(teams.classes, teams.policy_ids + shift))
        ids.append(search.ids + offsets[k][search.island.class_index])
    teams = TeamBatch.cat(shifted)
    rows = torch.tensor([0] + [s.teams.num_teams for s in searches]).cumsum(0).tolist()
    while not searches[0].done:
        for search, merged_ids in zip(searches, ids, strict=True):
            merged[search.island.class_index].set_flat(merged_ids, search.ask())
        result = evaluate_teams(env, merged, teams, workspace=workspace)
        for k, search in enumerate(searches):
            search.tell(result[rows[k] : rows[k + 1]])


def compact_teams(teams: TeamBatch, pools: Sequence[PolicyPool]) -> tuple[TeamBatch, list[PolicyPool]]:
    """``teams`` (n, S) with each class's pool cut to the entries they use, in pool order (``PolicyPool.subset``;
    an empty pool where the class is absent), and the teams' ids remapped into the cut pools."""
    ids = teams.policy_ids.clone()
    local = []
    for c, pool in enumerate(pools):
        mask = teams.classes == c
        used = torch.unique(teams.policy_ids[mask])  # may be empty: the class is absent from these teams
        remap = torch.full((len(pool),), -1, dtype=torch.long, device=ids.device)
        remap[used] = torch.arange(used.numel(), device=ids.device)
        ids[mask] = remap[ids[mask]]  # masked: the pool may be empty
        local.append(pool.subset(used.to(pool.device)))
    return TeamBatch(teams.classes, ids), local


#: What an island's step leaves for the diagnostics (its products' parameters, Phi, uids and r_d).
PRODUCT_FIELDS = ("last_product_params", "last_product_phi", "last_product_uids", "last_product_rd")


class IslandError(RuntimeError):
    """A component of an island produced non-finite values; nothing was written to the archives."""


class Island:
    """One class's island (Algorithm 4).

    Args:
        class_index: the agent class i.
        config: island settings.
        actor: architecture of the class's policies.
        env_config: the mining problem (the ES evaluation env is built from it).
        replay: R_i, the class's replay buffer (a TorchRL replay buffer filled by the mainland).
        episodes: the episode store the behavior space trains on (class ``class_index`` is used).
        lineage: the run's :class:`~daim_torchrl.lineage.Lineage` (shared with the mainland: one uid counter, one
            phylogeny); the island draws its products' uids from it and records them.
        device: device of every component.
        seed: the island's seed (split into learner, behavior space, ES, env and sampling seeds).
    """

    def __init__(
        self,
        class_index: int,
        config: IslandConfig,
        *,
        actor: ActorConfig,
        env_config: MiningConfig,
        replay,
        episodes: EpisodeStore,
        lineage: Lineage,
        device: torch.device | str = "cpu",
        seed: int = 0,
    ) -> None:
        self.class_index = class_index
        self.config = config
        self.actor = actor
        self.device = torch.device(device)
        self.replay = replay
        self.episode_store = episodes
        self.lineage = lineage
        seeds = split_seeds(seed, ("ddpg", "behavior", "es", "env", "sample", "own_replay"))
        self.learner = DDPGLearner(actor, config.ddpg, device=device, seed=seeds["ddpg"])
        #: theta^pg's own episodes and their replay (``config.explore.rollouts`` > 0), or None.
        self.explorer = None
        if config.explore.rollouts:
            self.explorer = Explorer(config.explore, replay.batch_size, self.device, seeds["own_replay"])
        self.behavior = BehaviorSpace(
            actor.obs_dim, actor.action_dim, env_config.max_steps, config.behavior, device=device, seed=seeds["behavior"]
        )
        P = self.learner.actor_flat().numel()
        latent = config.behavior.latent_dim
        self.elite = EliteArchive(P, latent, capacity=config.elite_capacity, device=device)
        self.novelty = NoveltyArchive(P, latent, capacity=config.novelty_capacity, device=device)
        self.es_env = MiningEnv(env_config, num_envs=config.es.num_perturbations, device=device, seed=seeds["env"])
        self.generator = torch.Generator(device=self.device).manual_seed(seeds["sample"])
        self.es_generator = torch.Generator(device=self.device).manual_seed(seeds["es"])
        self.frames = 0
        self.iterations = 0
        self.ddpg_uid = int(lineage.new_uids(1)[0])  # the DDPG actor is one lineage; each archived copy gets a new uid
        #: (2, P) parameters and (2,) Phi of the last step's theta^pg and theta^n (archived or not), or None;
        #: (2,) their uids when they were archived, else None.
        self.last_product_params: torch.Tensor | None = None
        self.last_product_phi: torch.Tensor | None = None
        self.last_product_uids: torch.Tensor | None = None
        #: (3, num_kinds) bool: the ore kinds each class acts on (the reach test of the reward's firing term).
        self.actable = actable_kinds(self.es_env.rules)
        self._workspace: dict = {}

    # ------------------------------------------------------------------ Algorithm 4
    def step(self, context: EliteContext, product_uids: torch.Tensor | None = None) -> dict[str, float]:
        """One island iteration (Algorithm 4). Returns its metrics (``island/<i>/...`` names are the caller's).

        :meth:`begin_step` (lines 2-3), the ES on novelty in the island's own env (lines 4-5, :class:`DiversitySearch`
        asked and told in turn), then :meth:`finish_step` (lines 6-7). DA-IM with ``island_batching`` runs the three
        islands' searches in one env call per ES step instead (``daim_torchrl.algorithms.daim``).

        Args:
            context: the elite teams (each must contain at least one slot of this class) and their pools.
            product_uids: (2,) uids reserved for theta^pg and theta^n (DA-IM reserves every island's before any
                steps, so that the numbering does not depend on the order the islands run in); None: drawn from
                the lineage when they are archived.

        Raises:
            ValueError: no elite team has a slot of this class.
            IslandError: a non-finite loss, ES parameter vector or descriptor; names the component and the
                iteration. Nothing is added to the archives then.
        """
        state = self.begin_step(context, product_uids)
        if state.search is not None:
            clock = time.perf_counter()
            state.search.run(self.es_env, workspace=self._workspace)
            state.es_seconds = time.perf_counter() - clock
        return self.finish_step(state)

    def begin_step(self, context: EliteContext, product_uids: torch.Tensor | None = None) -> IslandStep:
        """Algorithm 4 lines 2-3: refit the behavior space and re-encode the archives, draw theta^n's start from
        A^E, and set up the ES on novelty (:class:`DiversitySearch`, None when there are no ES steps or no fitted
        space yet). Pass the returned state to :meth:`finish_step` once the search is done."""
        cfg = self.config
        teams = self._teams_with_class(context.teams)
        state = IslandStep(replace(context, teams=teams), self.frames, product_uids=product_uids)
        self.last_product_params = self.last_product_phi = self.last_product_uids = None
        clock = time.perf_counter()
        # Line 2: update_projection.
        if len(self.episode_store[self.class_index]) > 0:
            fit = self.behavior.fit(self.episode_store.episodes(self.class_index))
            state.metrics["behavior_loss"] = float(fit["loss"])
            self.elite.update_projection(self.behavior)
            self.novelty.update_projection(self.behavior)
        state.metrics["time_projection"] = time.perf_counter() - clock
        # Line 3: theta^n ~ Categorical(Phi / sum Phi) over A^E; the DDPG actor if A^E is still empty.
        state.drawn = len(self.elite) > 0
        if state.drawn:
            index, theta = self.elite.sample(1, generator=self.generator)
            state.parent_uid = int(self.elite.uids[index[0]])
            theta = theta[0]
        else:
            theta, state.parent_uid = self.learner.actor_flat(), self.ddpg_uid
        state.start, state.theta = theta.clone(), theta  # fire="parent": theta^pg's start
        # Lines 4-5: N ES steps on novelty.
        if cfg.num_es_steps and self.behavior.fitted:
            state.search = self.start_search(theta, state.context)
        return state

    def finish_step(self, state: IslandStep) -> dict[str, float]:
        """Algorithm 4 lines 6-7 after the search of :meth:`begin_step`: N DDPG minibatches from R_i, then theta^pg
        and theta^n evaluated in elite teams and added to both archives. Returns the step's metrics."""
        cfg = self.config
        context, metrics = state.context, state.metrics
        teams = context.teams
        theta, parent_uid, start, start_uid = state.theta, state.parent_uid, state.start, state.parent_uid
        if state.search is not None:
            theta, es_metrics = state.search.result()
            metrics.update(es_metrics)
        metrics["time_es"] = state.es_seconds
        clock = time.perf_counter()
        # Line 6: N DDPG minibatches from R_i (a documented no-op while R_i is empty).
        pg_parent = self.ddpg_uid
        if cfg.num_updates and len(self.replay) > 0:
            options = {}
            if cfg.fire == "parent":
                if state.drawn:  # DDPG starts from the elite; else it continues its own actor
                    self.learner.load_actor_flat(start)
                    pg_parent = start_uid
                options["frozen_outputs"] = (2,)
            if self.reward_fn is not None:
                options["reward_fn"] = self.reward_fn
            replay = self.replay
            if self.explorer is not None:
                metrics["pg_rollout_frames"] = float(self.explorer.explore(self, context))
                replay = self.explorer.minibatches(self.replay)
            try:
                stats = self.learner.update(replay, cfg.num_updates, **options)
            except (FloatingPointError, RuntimeError) as err:
                raise IslandError(f"island {self.class_index}, iteration {self.iterations}: DDPG failed: {err}") from err
            metrics.update({"ddpg_loss_actor": stats["loss_actor"], "ddpg_loss_value": stats["loss_value"]})
        metrics["time_ddpg"], clock = time.perf_counter() - clock, time.perf_counter()
        # Line 7: add theta^pg and theta^n to both archives.
        products = torch.stack([self.learner.actor_flat(), theta])
        if not bool(torch.isfinite(products).all()):
            raise IslandError(f"island {self.class_index}, iteration {self.iterations}: non-finite ES or DDPG parameters")
        phi, episodes = self.evaluate_policies(products, teams, context.pools)
        self.last_product_params, self.last_product_phi = products, phi
        if self.behavior.fitted:
            descriptors = self.behavior.encode(episodes)
            if not bool(torch.isfinite(descriptors).all()):
                raise IslandError(f"island {self.class_index}, iteration {self.iterations}: non-finite descriptors")
            uids = self.lineage.new_uids(2) if state.product_uids is None else state.product_uids
            uids = uids.to(self.device)
            self.last_product_uids = uids
            parents = torch.tensor([pg_parent, parent_uid], device=self.device)
            for archive in (self.elite, self.novelty):
                archive.add(products, phi, descriptors, episodes=episodes, uids=uids, parent_uids=parents)
            for k, origin in enumerate(("island_pg", "island_es")):
                self.lineage.record(uids[k : k + 1], parents[k : k + 1], class_index=self.class_index, generation=context.generation,
                                    origin=origin)
            metrics["product_phi_pg"], metrics["product_phi_es"] = float(phi[0]), float(phi[1])
            metrics["product_rd_pg"], metrics["product_rd_es"] = (float(x) for x in self.last_product_rd)
        metrics["time_archive"] = time.perf_counter() - clock
        metrics["elite_size"] = float(len(self.elite))
        metrics["novelty_size"] = float(len(self.novelty))
        metrics["frames"] = float(self.frames - state.frames_before)
        self.iterations += 1
        return metrics

    @property
    def reward_fn(self):
        """:meth:`shaped_reward` when ``config.reward`` shapes r_d, else None (the learner reads the stored r_d)."""
        return self.shaped_reward if self.config.reward.shaped else None

    def shaped_reward(self, batch: TensorDict) -> torch.Tensor:
        """The learner's reward, :func:`~daim_torchrl.learner_reward.learner_reward` for this island's class."""
        return learner_reward(batch, self.class_index, self.config.reward, self.actable)

    def _teams_with_class(self, teams: TeamBatch) -> TeamBatch:
        has = (teams.classes == self.class_index).any(1)
        if not bool(has.any()):
            raise ValueError(f"island {self.class_index}: no elite team has a slot of class {self.class_index}")
        return teams[has.nonzero().squeeze(1)]

    def _candidate_teams(self, n: int, teams: TeamBatch, pools: Sequence[PolicyPool]):
        """``n`` teams drawn from ``teams``, each with one class slot replaced by candidate k (k = 0..n-1).

        Returns the teams (indices into compact per-call pools), the pools (class ``class_index`` holds the team-mates
        of that class first, then ``n`` candidate entries), the (n,) chosen slot of each team, the first candidate
        entry, and the (n, S) bool slots where the candidate plays (``config.candidate_slots``).
        """
        g = self.generator
        pick = torch.randint(teams.num_teams, (n,), generator=g, device=self.device)
        chosen = teams.to(self.device)[pick]
        is_cls = (chosen.classes == self.class_index).float()
        slot = torch.multinomial(is_cls, 1, generator=g).squeeze(1)  # a uniform class slot of each team
        rows = torch.arange(n, device=self.device)
        played = torch.zeros_like(chosen.classes, dtype=torch.bool)  # (n, S): the candidate's slots
        if self.config.candidate_slots == "team_policy":
            played = (chosen.classes == self.class_index) & (chosen.policy_ids == chosen.policy_ids[rows, slot].unsqueeze(1))
        played[rows, slot] = True
        compact, local_pools = compact_teams(chosen, pools)
        ids = compact.policy_ids
        candidates = local_pools[self.class_index]
        first = len(candidates)
        candidates.add(torch.zeros(n, candidates.num_params, device=self.device))
        ids[played] = (first + rows).unsqueeze(1).expand_as(ids)[played]
        return TeamBatch(chosen.classes, ids), local_pools, slot, first, played

    def _slot_episodes(self, trajectories: TensorDict, slot: torch.Tensor) -> TensorDict:
        """Episode (n, T) of the candidate slot of each team from trajectories (n, E=1, S, T)."""
        rows = torch.arange(slot.numel(), device=self.device)
        picked = trajectories[:, 0][rows, slot]  # (n, T)
        return picked.select(*EpisodeStore.EPISODE_KEYS)

    def start_search(self, theta: torch.Tensor, context: EliteContext) -> DiversitySearch:
        """The ES on novelty from ``theta`` (P,) (Algorithm 4 lines 4-5; Algorithm 1), ready to be asked: the Z
        perturbations replace one class slot each of Z teams drawn from ``context`` (drawn once per island step)."""
        teams, pools = self._teams_with_class(context.teams), context.pools
        Z = self.config.es.num_perturbations
        es = OpenAIES(theta.to(self.device), self.config.es, generator=self.es_generator)
        es_teams, local_pools, slot, first, _ = self._candidate_teams(Z, teams, pools)
        ids = torch.arange(first, first + Z, device=self.device)
        return DiversitySearch(self, es, es_teams, local_pools, slot, ids, self.config.num_es_steps)

    def diversity_search(self, theta: torch.Tensor, context: EliteContext) -> tuple[torch.Tensor, dict]:
        """N OpenAI-ES steps from ``theta`` (P,) on novelty psi (Algorithm 4 lines 4-5; Algorithm 1), each
        perturbation rolled out in the island's own env (:meth:`start_search`, asked and told in turn).

        Returns:
            theta^n (P,) and ``{"es_novelty": mean psi over the steps}``.
        """
        search = self.start_search(theta, context)
        search.run(self.es_env, workspace=self._workspace)
        return search.result()

    def evaluate_policies(self, products: torch.Tensor, teams: TeamBatch, pools: Sequence[PolicyPool]):
        """Phi (n,) and one episode (n, T) of policies ``products`` (n, P) of this class, each played in
        ``product_episodes`` teams drawn from ``teams`` (its Phi is the mean over them)."""
        E = self.config.product_episodes
        n = products.shape[0] * E
        es_teams, local_pools, slot, first, played = self._candidate_teams(n, teams, pools)
        ids = torch.arange(first, first + n, device=self.device)
        local_pools[self.class_index].set_flat(ids, products.repeat_interleave(E, 0))
        env = self.es_env
        result = evaluate_teams(env, local_pools, es_teams, workspace=self._workspace)
        self.frames += int(result[keys.FRAMES].sum())
        phi = result[keys.PHI].view(-1, E).mean(1)
        trajectories = result[keys.TRAJECTORIES][:, 0]  # (n, S, T)
        steps = (trajectories.get(keys.VALID) & played.unsqueeze(-1)).float()  # (n, S, T)
        rd = (trajectories.get(keys.NEXT_AGENT_REWARD).squeeze(-1) * steps).sum((1, 2)) / steps.sum((1, 2)).clamp_min(1)
        #: (products,) mean dense reward r_d of each product's slots over its evaluation episodes (diagnostics).
        self.last_product_rd = rd.view(-1, E).mean(1)
        episodes = self._slot_episodes(result[keys.TRAJECTORIES], slot)[::E]
        return phi, episodes

    # ------------------------------------------------------------------ archives fed by the mainland
    def add_policies(
        self,
        flat: torch.Tensor,
        episodes: TensorDict,
        phi: torch.Tensor,
        uids: torch.Tensor,
        parent_uids: torch.Tensor | None = None,
        *,
        elite: bool,
    ) -> None:
        """Add mainland policies of this class (Algorithm 2 line 12): to A^N always, to A^E if ``elite``.

        Args:
            flat: (n, P) parameters. episodes: (n, T) one episode each. phi: (n,) team fitness of the team it
            played in. uids, parent_uids: (n,) int64.
        """
        if flat.shape[0] == 0 or not self.behavior.fitted:
            return
        descriptors = self.behavior.encode(episodes)
        archives = (self.elite, self.novelty) if elite else (self.novelty,)
        for archive in archives:
            archive.add(flat, phi, descriptors, episodes=episodes, uids=uids, parent_uids=parent_uids)

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict:
        return {
            "learner": self.learner.state_dict(),
            "behavior": self.behavior.state_dict(),
            # Compact forms; A^E's parameter vectors that A^N also holds are stored once.
            "elite": self.elite.compact_state_dict(shared=self.novelty),
            "novelty": self.novelty.compact_state_dict(),
            "env": self.es_env.get_rng_state(),
            "generator": self.generator.get_state(),
            "es_generator": self.es_generator.get_state(),
            "frames": self.frames,
            "explorer": None if self.explorer is None else self.explorer.state_dict(),
            "iterations": self.iterations,
            "ddpg_uid": self.ddpg_uid,
        }

    def load_state_dict(self, state: dict) -> None:
        self.learner.load_state_dict(state["learner"])
        self.behavior.load_state_dict(state["behavior"])
        self.novelty.load_state_dict(state["novelty"])
        self.elite.load_state_dict(state["elite"], shared=self.novelty)
        self.es_env.set_rng_state(state["env"])
        self.generator.set_state(state["generator"])
        self.es_generator.set_state(state["es_generator"])
        self.frames = state["frames"]
        if self.explorer is not None:
            self.explorer.load_state_dict(state["explorer"])
        self.iterations = state["iterations"]
        self.ddpg_uid = state["ddpg_uid"]


__all__ = ["PRODUCT_FIELDS", "DiversitySearch", "EliteContext", "Island", "IslandConfig", "IslandError", "IslandStep",
           "compact_teams", "run_searches"]

