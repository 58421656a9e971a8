"""DA-IM, the Diversity Aligned Island Model (Algorithm 2), composed from the shared parts.

One :meth:`DAIM.step` is one iteration of Algorithm 2's loop (lines 9-15)::

    mainland for N generations, experience -> R_i and the episode store     (line 10)
    island_i.step() for every class                                         (line 11)
    elite teams' policies -> A^E_i, every played policy -> A^N_i           (line 12)
    w <- w + alpha * sum_i grad mu(i) (f_i - nu log mu(i))                  (line 13)
    T' ~ Categorical^S_{A^E}(mu); T <- T[0:e] u T'                          (lines 14-15)

The islands run one after the other here, or all at once in Ray actors (``backend=ray``,
:mod:`daim_torchrl.algorithms.daim_ray`, the same results); the mainland runs before them, since line 11 reads the
experience of this iteration's line 10 ("do in parallel" in the paper; docs/distributed.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.algorithms.base import StopRequested
from daim_torchrl.algorithms.daim_islands import BatchedIslands, IslandOutcome, IslandsBegun, LocalIslands
from daim_torchrl.algorithms.daim_metrics import iteration_metrics
from daim_torchrl.algorithms.daim_team import GenerationTeam, GenerationTeamConfig
from daim_torchrl.algorithms.mainland_based import MainlandAlgorithm
from daim_torchrl.alignment import AlignmentConfig, TeamComposition
from daim_torchrl.buffers import ClassReplayBuffers, EpisodeStore, ReplayConfig
from daim_torchrl.config import ConfigError, apply_overrides, check_device, merge
from daim_torchrl.envs import EnvConfig, MiningEnv
from daim_torchrl.island import PRODUCT_FIELDS, EliteContext, Island, IslandConfig
from daim_torchrl.learners import LearnerGroup
from daim_torchrl.lineage import Lineage
from daim_torchrl.mainland import Generation, Mainland, MainlandConfig
from daim_torchrl.operators import tie_break_keys
from daim_torchrl.policies import ActorConfig
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.seeding import split_seeds
from daim_torchrl.teams import TeamBatch
from daim_torchrl.validation import Validated, param


@dataclass
class DAIMConfig(Validated):
    """All of DA-IM. Defaults are the paper's where it gives them (N = 1000, alpha, nu, m_p, m_f); use
    :meth:`daim_paper` for the paper's algorithm in about 10 minutes on 2 CPU cores, :meth:`daim` for the recipes' default."""

    env: EnvConfig = field(default_factory=EnvConfig)
    mainland: MainlandConfig = field(default_factory=MainlandConfig)
    generations: int = param(1000, ge=1)
    """N mainland generations per DA-IM iteration (paper 4.4.2: 1000)."""
    episodes_per_team: int = param(1, ge=1)
    """Episodes each mainland team plays per generation; its phi is their mean (the paper: 1; MERL: 10). Every
    episode's experience goes to R_i and the episode store; the archives take each team's first."""
    island: IslandConfig = field(default_factory=IslandConfig)
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    hidden_dim: int = param(64, ge=1)
    """Actor width (paper: not given)."""
    tie_break: Literal["none", "transitions", "transitions_dense"] = "none"
    """Mainland ranking of equal-phi teams, as in ``CCEAConfig.tie_break`` ("none": the paper's)."""
    learners_team: GenerationTeamConfig = field(default_factory=GenerationTeamConfig)
    """The islands' learners trained and migrated as one team every mainland generation, MERL's structure inside
    DA-IM (:mod:`daim_torchrl.algorithms.daim_team`; not in the paper). ``episodes`` 0: off."""
    shared_init: bool = True
    """Initial teams start with one random policy per class and team (``Mainland.random``)."""
    eav_states: int = param(256, ge=0)
    """States sampled from the elite teams' trajectories for the per-iteration EAV (0 disables it)."""
    compile: bool = False
    """``torch.compile`` the mainland's env rules and policy forward, as ``CCEAConfig.compile`` (the islands'
    rollouts stay eager)."""
    island_batching: bool = False
    """Evaluate every island's ES candidates in one ``evaluate_teams`` call per ES step (``island.run_searches``)
    instead of island after island. The same search up to the candidates' episodes' spawns, which come from one
    shared env on the mainland's map (a different random stream: docs/deviations.md)."""
    schedule: Literal["sequential", "parallel"] = "sequential"
    """When line 11 runs. "sequential": after line 10, on the experience the mainland has just collected.
    "parallel": Algorithm 2's "do in parallel" read literally: the islands of iteration k work on
    R_i, the episodes, the archives and the elite teams as they stand when iteration k starts, while the mainland
    runs its N generations (at the same time under ``backend=ray``); the first iteration is line 7's initial mainland
    run (no elite teams yet), and the islands' frames count when both are done. Other results than "sequential".
    Needs ``learners_team.episodes=0`` (the mainland would train theta^pg while its island does)."""
    seed: int = 0
    """Root seed, split into one seed per component (``split_seeds``): same seed, same run on CPU."""
    device: str = "cpu"
    """torch device: "cpu", "cuda", "cuda:<index>" or "mps"; checked against what this machine has."""

    def check(self) -> None:
        if self.schedule == "parallel" and self.learners_team.episodes:
            self.fail("schedule", f"'sequential' under learners_team.episodes={self.learners_team.episodes} ('parallel' "
                      "runs the islands while the mainland trains their learners: set learners_team.episodes=0)")
        if self.mainland.num_elites < 1:
            raise ConfigError(f"{type(self).__name__}.mainland.num_elites", "must be >= 1 for DA-IM (elite teams feed "
                              f"the archives and the islands), got {self.mainland.num_elites}")
        check_device(self.device, f"{type(self).__name__}.device")

    @classmethod
    def preset(cls, name: str, **overrides) -> DAIMConfig:
        """The default config with preset ``name``'s overrides (``PRESETS[name]``; ``name`` may be an alias of
        :data:`PRESET_ALIASES`), then ``overrides``, applied.

        ``overrides`` are fields (``generations=3``); a dict value changes only the sub-fields it names
        (``island={"num_updates": 10}``), a dataclass value replaces the whole sub-config.
        """
        name = PRESET_ALIASES.get(name, name)
        if name not in PRESETS:
            raise ConfigError("preset", f"expected one of {', '.join(map(repr, PRESETS))}, got {name!r}")
        return apply_overrides(apply_overrides(cls(), PRESETS[name]), overrides)

    @classmethod
    def paper(cls, **overrides) -> DAIMConfig:
        """The paper's settings (N = 1000 generations and island updates per iteration): the defaults."""
        return cls.preset("paper", **overrides)

    @classmethod
    def daim(cls, **overrides) -> DAIMConfig:
        """The recipes' default (``PRESETS["daim"]``): ``daim_fixes`` with the learners' team trained and migrated
        every generation, the transition bonus 10 and the firing term at weight 0.5 (:data:`LEARNERS`;
        docs/deviations.md)."""
        return cls.preset("daim", **overrides)

    @classmethod
    def daim_paper(cls, **overrides) -> DAIMConfig:
        """The paper's algorithm at laptop scale, a run of about 10 minutes on 2 CPU cores (``PRESETS["daim_paper"]``:
        smaller population, N = 10, short ES and fits). It keeps the island's ES settings (centred ranks, antithetic
        pairs) and changes only Z."""
        return cls.preset("daim_paper", **overrides)

    @classmethod
    def daim_fixes(cls, **overrides) -> DAIMConfig:
        """``daim_paper`` with the mainland's and islands' fixes (``PRESETS["daim_fixes"]``, :data:`FIXES`)."""
        return cls.preset("daim_fixes", **overrides)


#: Presets of the daim recipes (``preset=<name>``): nested dicts of the fields each one changes from the
#: defaults, applied by ``config.apply_overrides`` (and registered with hydra as these dicts only).
PRESETS: dict[str, dict[str, Any]] = {
    "daim_paper": {
        "mainland": {"population_size": 50, "num_elites": 5},
        "generations": 10,
        "island": {
            "num_updates": 100,
            "es_steps": 5,
            "es": {"num_perturbations": 8},
            "behavior": {"epochs": 3},
            "elite_capacity": 500,
            "novelty_capacity": 2000,
        },
        "replay": {"capacity": 50_000, "episode_capacity": 1024},
    },
    "paper": {},
}

#: The fixes, each an option off by default (docs/deviations.md): one policy per class and team, class-block
#: crossover, equal-phi teams ranked by ore transitions, the firing term in the learners' reward, theta^pg's own
#: noisy episodes.
FIXES: dict[str, Any] = {
    "mainland": {"crossover": "class_blocks", "mutation_unit": "team_policy"},
    "island": {"candidate_slots": "team_policy", "reward": {"fire_bonus": 2.0},
               "explore": {"rollouts": 16, "random_frames": 4000}},
    "tie_break": "transitions",
}
PRESETS["daim_fixes"] = merge(PRESETS["daim_paper"], FIXES)
#: MERL's structure on top of the fixes (docs/deviations.md): the islands' learners trained and migrated as one
#: team every generation, rewarded per ore transition of their class, the firing term at weight 0.5 (``daim_fixes``: 2).
LEARNERS: dict[str, Any] = {
    "learners_team": {"episodes": 16},  # its updates: 100
    "island": {"reward": {"transition_bonus": 10.0, "fire_bonus": 0.5}},
}
PRESETS["daim"] = merge(PRESETS["daim_fixes"], LEARNERS)

#: One line per preset: what it runs (``python -m daim_torchrl`` lists them).
PRESET_DOCS: dict[str, str] = {
    "daim_paper": "the paper's algorithm at laptop scale (compare method daim_paper)",
    "paper": "the paper's settings: N = 1000 generations and island updates per iteration",
    "daim_fixes": "daim_paper, with one policy per class and team, class-block crossover, the transitions tie-break, "
                  "the firing term and theta^pg's own episodes (compare method daim_fixes)",
    "daim": "daim_fixes, with the learners' team trained and migrated every generation, the transition bonus and "
            "the firing term at weight 0.5: "
            "the recipes' default (compare method daim)",
}

#: Earlier names of the presets, still accepted by ``preset=`` and :meth:`DAIMConfig.preset`.
PRESET_ALIASES: dict[str, str] = {"laptop": "daim_paper", "laptop_fixes": "daim_fixes", "laptop_learners": "daim"}


@dataclass
class LastGeneration:
    """The iteration's latest mainland generation: its ``evaluate_teams`` result and the :class:`Generation`
    ``Mainland.tell`` made of it (its pools and ranking)."""

    result: TensorDict
    told: Generation


class DAIM(MainlandAlgorithm):
    """DA-IM (Algorithm 2). ``step()`` is one iteration: N generations, the islands, alignment.

    Attributes:
        env: the mainland's batched env (``population_size`` rows).
        mainland: the CCEA (Algorithm 3).
        islands: one :class:`Island` per class (Algorithm 4).
        composition: mu(w) and team sampling (Algorithm 2 lines 6, 13, 14).
        buffers: R_i. episodes: the autoencoder dataset.
    """

    kind = "daim"

    def __init__(self, config: DAIMConfig) -> None:
        super().__init__()
        self.config = config
        names = ("env", "mainland", "composition", "buffers", "metrics", "island0", "island1", "island2", "learners",
                 "es_batch")
        seeds = split_seeds(config.seed, names)
        device = torch.device(config.device)
        P = config.mainland.population_size
        self.env = config.env.make(P * config.episodes_per_team, device=device, seed=seeds["env"],
                                   compile_rules=config.compile)
        mining = self.env.config
        actor = ActorConfig(obs_dim=mining.obs_dim, hidden_dim=config.hidden_dim)
        self.composition = TeamComposition.from_mining(
            mining, config.alignment, device=device, generator=torch.Generator(device=device).manual_seed(seeds["composition"])
        )
        # Lines 1-6: initial populations and teams drawn from mu.
        self.mainland_generator = torch.Generator(device=device).manual_seed(seeds["mainland"])
        classes = self.composition.sample_compositions(P)
        #: The run's one uid counter and phylogeny, shared by the mainland and the islands (Figure 5).
        self.lineage = Lineage(device)
        self.mainland = Mainland.random(
            config.mainland, actor, classes, shared_init=config.shared_init, device=device, generator=self.mainland_generator,
            lineage=self.lineage,
        )
        # Line 4: cyclic replay buffers R_i; the episode store feeds the autoencoders.
        num_classes = mining.num_classes
        self.buffers = ClassReplayBuffers(num_classes, config.replay, device=device, seed=seeds["buffers"])
        self.episodes = EpisodeStore(num_classes, config.replay, device=device, seed=seeds["buffers"])
        # Lines 1, 3: islands with their archives.
        self.islands = [
            Island(
                c, config.island, actor=actor, env_config=mining, replay=self.buffers[c], episodes=self.episodes,
                lineage=self.lineage, device=device, seed=seeds[f"island{c}"],
            )
            for c in range(num_classes)
        ]
        for island in self.islands:  # one problem: every island plays on the mainland's ore map
            island.es_env.set_layout(self.env.layout)
        #: ``island_batching``: the env of every island's ES candidates, one row per candidate (on the mainland's map).
        self.es_batch_env = None
        if config.island_batching:
            Z = config.island.es.num_perturbations
            self.es_batch_env = MiningEnv(mining, num_envs=Z * num_classes, device=device, seed=seeds["es_batch"])
            self.es_batch_env.set_layout(self.env.layout)
        self.metrics_generator = torch.Generator(device=device).manual_seed(seeds["metrics"])
        #: Updates the islands' learners of the learners' team as one batched stack.
        self.learner_group = LearnerGroup(notify=lambda message: self.notify(message))
        #: The learners' team of ``learners_team`` (the first generation hook), or None.
        self.learners_team = None
        if config.learners_team.episodes:
            self.learners_team = self.on_generation(GenerationTeam(self, config.learners_team, seeds["learners"]))
        self._workspace: dict = {}
        #: Generations of the current iteration already run, and the last one's ``evaluate_teams`` result with the
        #: :class:`Generation` ``Mainland.tell`` made of it (its pools and ranking; kept for a cut iteration).
        self._generations_done = 0
        self._last: LastGeneration | None = None
        #: The (num_classes,) float64 sum of ("team", "class_fitness") over every team of the iteration's generations so
        #: far (line 13's f_i).
        self._class_fitness_sum = torch.zeros(num_classes, dtype=torch.float64, device=device)
        #: schedule="parallel": the islands' outcomes of a cut iteration, or None.
        self._island_results: list[IslandOutcome] | None = None
        #: Who runs line 11 (:mod:`daim_torchrl.algorithms.daim_islands`): here, one island after the other, or
        #: batched under ``island_batching``; ``RayIslands.attach`` puts the islands in Ray actors.
        self.islands_runner = BatchedIslands(self.es_batch_env) if config.island_batching else LocalIslands()

    # ------------------------------------------------------------------ Algorithm 2
    def _step(self) -> dict[str, float]:
        """One iteration of Algorithm 2's loop (lines 10-15); a cut iteration goes on at its next generation."""
        timings: dict[str, float] = {}
        started = self._start_islands() if self._islands_alongside() else None  # line 11 begun (parallel)
        self._run_mainland(started, timings)                                 # line 10: N generations
        last, told, class_fitness, learner_log = self._end_mainland()
        stepped = self._step_islands(started, timings)                       # line 11
        self._archive_mainland(last, told.pools, told.elite_rows)            # line 12: A^E, A^N
        update = self.composition.update(class_fitness)                      # line 13: w, mu
        self._replace_non_elites()                                           # lines 14-15: T', T
        return iteration_metrics(self, last, told, update, stepped, timings, learner_log)

    def _islands_alongside(self) -> bool:
        """``schedule="parallel"``: line 11 runs beside this iteration's line 10 on its start state (not on line
        7's initial mainland run, which has no elite teams yet, nor in a cut iteration, begun before the cut)."""
        return self.config.schedule == "parallel" and self._generations_done == 0 and self.mainland.elites is not None

    def _run_mainland(self, started: IslandsBegun | None, timings: dict) -> None:
        """Line 10's generations left in the iteration; on a stop the islands begun beside it are kept with it."""
        clock = time.perf_counter()
        try:
            self._mainland(self.config.generations - self._generations_done)
            if self.should_stop():  # the N generations are kept; the next step starts at the islands
                raise StopRequested
        except StopRequested:
            if started is not None:
                self._island_results = self._finish_islands(started, timings)
            raise
        timings["time/mainland"] = time.perf_counter() - clock

    def _end_mainland(self) -> tuple[TensorDict, Generation, torch.Tensor, dict[str, list[float]]]:
        """The iteration's last generation (its result and ``Generation``), line 13's f_i (section 4.4.1: summed
        over every team of the N generations) and the learners' team's log; the counters start a new iteration."""
        (last, told), class_fitness = (self._last.result, self._last.told), self._class_fitness_sum
        self._generations_done, self._last = 0, None
        self._class_fitness_sum = torch.zeros_like(class_fitness)
        learner_log = {"phi": [], "rank": []} if self.learners_team is None else self.learners_team.take_log()
        return last, told, class_fitness, learner_log

    def _step_islands(self, started: IslandsBegun | None, timings: dict) -> list[IslandOutcome]:
        """Line 11: every stepped island's outcome, its frames counted. Sequential:
        the islands step now, on this iteration's experience; parallel: those begun beside line 10, or a cut
        iteration's saved results (none after line 7's initial run)."""
        if self.config.schedule == "sequential":
            stepped = self._finish_islands(self._start_islands(), timings)
        elif started is not None:
            stepped = self._finish_islands(started, timings)
        else:
            stepped = self._island_results or []
        self._island_results = None
        self.frames += sum(outcome.frames for outcome in stepped)
        return stepped

    def _start_islands(self) -> IslandsBegun:
        """Line 11 begun on the current elite teams by the islands runner."""
        elites = self.mainland.elites
        context = EliteContext(elites, self.mainland.pools, self.mainland.generation)
        active = [island for island in self.islands if bool((elites.classes == island.class_index).any())]
        # Every island's product uids, reserved in class order before any steps: the same numbering whichever
        # island finishes first.
        uids = self.lineage.new_uids(2 * len(active)).view(-1, 2)
        clock = time.perf_counter()
        return IslandsBegun(active, self.islands_runner.submit(active, context, uids), clock)

    def _finish_islands(self, started: IslandsBegun, timings: dict) -> list[IslandOutcome]:
        """Every stepped island's outcome, once line 11 is done."""
        out = self.islands_runner.gather(started.handle)
        timings["time/islands"] = time.perf_counter() - started.clock
        return [IslandOutcome(island.class_index, *o) for island, o in zip(started.islands, out, strict=True)]

    def behavior_spaces(self) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        return {i.class_index: (i.elite.descriptors, i.elite.phi) for i in self.islands if len(i.elite) > 0}

    @property
    def mid_iteration(self) -> bool:
        return self._generations_done > 0

    def _mainland(self, generations: int) -> None:
        """Line 10: N generations of Algorithm 3, every rollout's experience into R_i and the episode store.

        Keeps the last generation's ``evaluate_teams`` result and the pools its policy ids index in
        ``self._last``. Raises :class:`StopRequested` after a generation when ``should_stop()``: the state is
        then a consistent generation boundary, saved by :meth:`state_dict`."""
        for _ in range(generations):
            teams = self.mainland.ask()
            result = evaluate_teams(
                self.env, self.mainland.pools, teams, episodes_per_team=self.config.episodes_per_team,
                workspace=self._workspace, compile_policies=self.config.compile,
            )
            trajectories = result[keys.TRAJECTORIES]
            self.buffers.extend(trajectories)
            uids = self.mainland.team_uids(teams)
            self.episodes.extend(trajectories, policy_uid=uids.unsqueeze(1).expand(-1, trajectories.shape[1], -1))
            result.set(keys.POLICY_UID, uids)
            told = self.mainland.tell(result[keys.PHI], tie_break=tie_break_keys(result, self.config.tie_break))
            self._last = LastGeneration(result, told)
            self._class_fitness_sum += result[keys.CLASS_FITNESS].to(torch.float64).sum(0)
            self._generations_done += 1
            self.frames += int(result[keys.FRAMES].sum())
            self.best_phi = max(self.best_phi, told.best_phi)
            gen_metrics = {
                "mainland/best_phi": told.best_phi,
                "mainland/best_phi_so_far": self.best_phi,
                "mainland/mean_phi": told.mean_phi,
                "mainland/generation": float(self.mainland.generation),
                "frames": float(self.frames),
            }
            for hook in self.generation_hooks:
                hook(self, gen_metrics)
            if self.should_stop() and self._generations_done < self.config.generations:
                raise StopRequested

    def iteration_frames(self) -> int:
        """A lower bound of one iteration's frames: its ``generations`` mainland generations (population x steps)
        and the learners' team's episodes; the islands' rollouts come on top."""
        cfg = self.config
        steps = self.env.config.max_steps
        return cfg.generations * steps * (cfg.mainland.population_size * cfg.episodes_per_team + cfg.learners_team.episodes)

    def _archive_mainland(self, last: TensorDict, pools: list, elite_rows: torch.Tensor) -> None:
        """Line 12: elite teams' policies to A^E and A^N; every policy of the last generation to A^N."""
        phi = last[keys.PHI]
        is_elite = torch.zeros_like(phi, dtype=torch.bool)
        is_elite[elite_rows] = True
        trajectories = last[keys.TRAJECTORIES][:, 0]  # (T, S, steps)
        classes, ids, uids = last[keys.AGENT_CLASS], last[keys.POLICY_ID], last[keys.POLICY_UID]
        for island in self.islands:
            mask = classes == island.class_index
            if not bool(mask.any()):
                continue
            team_of_slot = torch.arange(phi.numel(), device=phi.device).unsqueeze(1).expand_as(mask)[mask]
            episodes = trajectories[mask].select(*EpisodeStore.EPISODE_KEYS)
            flat = pools[island.class_index].get_flat(ids[mask])
            for elite in (True, False):
                rows = is_elite[team_of_slot] if elite else torch.ones_like(team_of_slot, dtype=torch.bool)
                island.add_policies(
                    flat[rows], episodes[rows], phi[team_of_slot][rows], uids[mask][rows], elite=elite
                )

    def _replace_non_elites(self) -> None:
        """Lines 14-15: T' ~ Categorical^S_{A^E}(mu), drawn from the elite archives; T <- T[0:e] u T'."""
        n = self.config.mainland.population_size - self.config.mainland.num_elites
        archives = [island.elite for island in self.islands]
        if n == 0 or any(len(a) == 0 for a in archives):
            return  # an empty elite archive (first iterations): keep the mainland's own children
        per_team = self.config.mainland.mutation_unit == "team_policy"  # keep one policy per class and team
        sampled = self.composition.sample_teams(n, archives, per_team=per_team)
        policies = [None if d is None or d.flat.shape[0] == 0 else (d.flat, d.uids) for d in sampled.draws]
        self.mainland.replace_non_elites(sampled.classes, policies)

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict:
        return {
            "mainland": self.mainland.state_dict(),
            "lineage": self.lineage.state_dict(),
            "islands": [i.state_dict() for i in self.islands],
            "composition": self.composition.state_dict(),
            "buffers": self.buffers.state_dict() if self.checkpoint_buffers else None,
            "episodes": self.episodes.state_dict() if self.checkpoint_buffers else None,
            "env": self.env.get_rng_state(),
            "metrics_generator": self.metrics_generator.get_state(),
            "best_phi": self.best_phi,
            "cut_iteration": self._cut_iteration_state(),
            "learners": None if self.learners_team is None else self.learners_team.state_dict(),
            "es_batch_env": None if self.es_batch_env is None else self.es_batch_env.get_rng_state(),
        }

    def _cut_iteration_state(self) -> dict | None:
        if self._last is None:
            return None
        result, told = self._last.result, self._last.told
        return {
            "generations_done": self._generations_done,
            "last": result,
            "pools": [p.state_dict() for p in told.pools],
            "order": told.order.clone(),
            "mutated": told.mutated,
            "class_fitness_sum": self._class_fitness_sum.clone(),
            "learner_log": None if self.learners_team is None else {k: list(v) for k, v in self.learners_team.log.items()},
            "island_results": None if self._island_results is None else [o.as_saved() for o in self._island_results],
            # schedule="parallel": the stepped islands' products, read by the diagnostics when the iteration ends
            "island_products": None if self._island_results is None else [
                {name: getattr(i, name, None) for name in PRODUCT_FIELDS} for i in self.islands],
        }

    def load_state_dict(self, state: dict) -> None:
        self.mainland.load_state_dict(state["mainland"])
        for island, s in zip(self.islands, state["islands"], strict=True):
            island.load_state_dict(s)
        self.lineage.load_state_dict(state["lineage"])
        self.composition.load_state_dict(state["composition"])
        if state["buffers"] is not None:  # saved without buffers: they refill from the next generations
            self.buffers.load_state_dict(state["buffers"])
            self.episodes.load_state_dict(state["episodes"])
        self.env.set_rng_state(state["env"])
        self.metrics_generator.set_state(state["metrics_generator"])
        self.best_phi = state["best_phi"]
        if self.learners_team is not None:
            self.learners_team.load_state_dict(state["learners"])
        if self.es_batch_env is not None:
            self.es_batch_env.set_rng_state(state["es_batch_env"])
        cut = state.get("cut_iteration")
        self._generations_done, self._last, self._island_results = 0, None, None
        if self.learners_team is not None:
            self.learners_team.log = {"phi": [], "rank": []}
        self._class_fitness_sum = torch.zeros_like(self._class_fitness_sum)
        if cut is not None:
            pools = []
            for current, saved in zip(self.mainland.pools, cut["pools"], strict=True):
                pool = current.empty(1)
                pool.load_state_dict(saved)
                pools.append(pool)
            self._generations_done = cut["generations_done"]
            result = cut["last"].to(self.env.device)
            teams = TeamBatch(result[keys.AGENT_CLASS], result[keys.POLICY_ID])
            order, mutated = cut["order"].to(self.env.device), cut["mutated"]
            told = Generation(teams, pools, result[keys.PHI], order, self.config.mainland.num_elites, mutated,
                              self.mainland.generation)
            self._last = LastGeneration(result, told)
            self._class_fitness_sum = cut["class_fitness_sum"].to(self.env.device)
            if self.learners_team is not None:
                self.learners_team.log = {k: list(v) for k, v in cut["learner_log"].items()}
            saved = cut.get("island_results")
            self._island_results = None if saved is None else [IslandOutcome.from_saved(o) for o in saved]
            for island, products in zip(self.islands, cut.get("island_products") or [], strict=False):
                for name, value in products.items():
                    setattr(island, name, value)
