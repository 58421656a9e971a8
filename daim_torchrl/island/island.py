"""The island of one agent class (Algorithm 4): :class:`Island`."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.archives import EliteArchive, NoveltyArchive
from daim_torchrl.behavior import BehaviorSpace
from daim_torchrl.buffers import EpisodeStore
from daim_torchrl.diagnostics import actable_kinds
from daim_torchrl.envs import MiningConfig, MiningEnv
from daim_torchrl.es import OpenAIES
from daim_torchrl.explorer import Explorer
from daim_torchrl.island.candidates import candidate_teams, slot_episodes
from daim_torchrl.island.config import IslandConfig
from daim_torchrl.island.search import DiversitySearch
from daim_torchrl.island.state import EliteContext, IslandError
from daim_torchrl.learner_reward import learner_reward
from daim_torchrl.learners import DDPGLearner
from daim_torchrl.lineage import Lineage
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.seeding import split_seeds
from daim_torchrl.teams import TeamBatch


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

    def candidate_teams(self, n: int, teams: TeamBatch, pools: Sequence[PolicyPool]):
        """:func:`~daim_torchrl.island.candidates.candidate_teams` of this island's class, drawn with its generator
        (``config.candidate_slots``)."""
        return candidate_teams(n, teams, pools, self.class_index, slots=self.config.candidate_slots,
                               generator=self.generator, device=self.device)

    def start_search(self, theta: torch.Tensor, context: EliteContext) -> DiversitySearch:
        """The ES on novelty from ``theta`` (P,) (Algorithm 4 lines 4-5; Algorithm 1), ready to be asked: the Z
        perturbations replace one class slot each of Z teams drawn from ``context`` (drawn once per island step)."""
        teams, pools = self._teams_with_class(context.teams), context.pools
        Z = self.config.es.num_perturbations
        es = OpenAIES(theta.to(self.device), self.config.es, generator=self.es_generator)
        es_teams, local_pools, slot, first, _ = self.candidate_teams(Z, teams, pools)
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
        es_teams, local_pools, slot, first, played = self.candidate_teams(n, teams, pools)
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
        episodes = slot_episodes(result[keys.TRAJECTORIES], slot)[::E]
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


__all__ = ["Island", "IslandStep"]
