"""The names of what runs log, with their meaning: every column of ``metrics.csv`` as a key pattern.

:data:`METRICS` is a declarative list of :class:`MetricDoc`, one per key pattern: which rows carry it
(``kind`` of ``metrics.csv``: ``generation``, ``iteration``, ``eval``; ``media`` for the images and the video that only
W&B and TensorBoard receive), which algorithms log it, what the code computes, and the option it needs when a run
with the defaults does not log it. A pattern's placeholders (:data:`PLACEHOLDERS`: ``<class>``, ``<i>``, ``<plot>``)
each stand for one path segment. :func:`describe` finds the pattern of a concrete key.
``tools/metrics_reference.py --write docs/metrics_reference.md`` renders the list as the docs' metrics reference, and
``tests/test_metric_names.py`` checks it against the columns that smoke runs of every algorithm write.

Every row's x axis is its ``frames`` column (:mod:`daim_torchrl.logging`). Formulas: ``docs/metrics.md``.

Examples:
    >>> describe("island/driller/es_novelty").pattern
    'island/<class>/es_novelty'
    >>> describe("mainland/best_phi").rows
    ('generation', 'iteration')
    >>> describe("mrl/share/rover/3").algorithms
    ('mrl',)
    >>> describe("island/plumber/es_novelty") is None  # not a class of either problem
    True
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from daim_torchrl.envs.config import CLASS_NAMES
from daim_torchrl.logging import FIXED_COLUMNS, ROW_KINDS

#: The rows a key can be carried by: ``metrics.csv``'s row kinds, then ``media`` (W&B history rows and TensorBoard
#: images only, never a column of ``metrics.csv``).
ROWS: tuple[str, ...] = (*ROW_KINDS, "media")
#: The algorithms of ``daim_torchrl.algorithms.ALGORITHMS`` (the recipes' and the compare methods' names).
ALGORITHM_NAMES: tuple[str, ...] = ("daim", "ccea", "merl", "im", "mrl", "learners_team")
#: The plots a recipe writes and sends as ``plots/<stem>`` (``recipe.write_plots``).
PLOT_NAMES: tuple[str, ...] = ("fitness", "mu", "eav", "behavior_space")

_CLASSES = tuple(dict.fromkeys(name for names in CLASS_NAMES.values() for name in names))
#: Placeholder -> (regular expression of the one segment it stands for, its meaning).
PLACEHOLDERS: dict[str, tuple[str, str]] = {
    "<class>": ("|".join(map(re.escape, _CLASSES)),
                "an agent class name: " + "; ".join(f"{', '.join(names)} on {problem.replace('_', ' ')}"
                                                     for problem, names in CLASS_NAMES.items())),
    "<i>": ("[0-9]+", "an index from 0 (MRL: the species of a class, 0 .. species_per_class - 1)"),
    "<plot>": ("|".join(PLOT_NAMES), "a plot of `recipe.write_plots`: " + ", ".join(PLOT_NAMES)),
}
_PLACEHOLDER = re.compile(r"<[a-z_]+>")

#: Family (a pattern's first segment, ``columns`` for the fixed columns, ``media`` for what only W&B and
#: TensorBoard receive) -> (heading, a note on the whole family or ""), in the reference's order.
FAMILIES: dict[str, tuple[str, str]] = {
    "columns": ("Fixed columns", "The first five columns of `metrics.csv`, in every row. W&B history rows carry `frames`, "
                "`iteration` and `generation` (its one x axis is `frames`); `kind` and `seed` stay in `metrics.csv`."),
    "mainland": ("mainland/: the teams' fitness", "The mainland's population for DA-IM, CCEA, MERL and IM; "
                 "MRL and the learners' team have no mainland and log the teams they play under the same names, so "
                 "that every method's curves read alike."),
    "alignment": ("alignment/: DA-IM's team composition (Algorithm 2 line 13)", ""),
    "island": ("island/: DA-IM's islands (Algorithm 4) and IM's islands",
               "DA-IM logs `island/<class>/...` for the classes whose island stepped this iteration (those present in "
               "the elite teams), and each key once it is defined (named in its row)."),
    "learner": ("learner/: MERL's and the learners' team's gradient learners", ""),
    "mrl": ("mrl/: MRL's islands and species", ""),
    "diag": ("diag/: diagnostics of the mechanisms", "Formulas and choices: [metrics.md](metrics.md#diagnostics-of-"
             "the-mechanisms-daim_torchrldiagnosticspy-issue-11) (DA-IM) and [baselines.md](baselines.md). DA-IM's "
             "are read from the iteration's last generation and draw no random number; a class absent from every "
             "elite team (its island did not step) has no `phi`, `fire`, `reach` or `migration` entry that "
             "iteration, and an undefined value is left out, never logged as NaN."),
    "eval": ("eval/: fresh-episode evaluation and Table 1's EAV", ""),
    "time": ("time/: wall-clock seconds", "Not reproducible: `tools/metrics_fingerprint.py` leaves them out."),
    "distributed": ("distributed/: Ray traffic", "Only with `backend=ray` ([distributed.md](distributed.md))."),
    "media": ("Media: W&B and TensorBoard only", "Not columns of `metrics.csv`: images and videos, each W&B row "
              "with `frames`, each TensorBoard summary at step `frames` ([logging.md](logging.md))."),
}


@dataclass(frozen=True)
class MetricDoc:
    """One key pattern of what runs log.

    Args:
        pattern: the key, with placeholders of :data:`PLACEHOLDERS` for the segments that vary
            (``"island/<class>/es_novelty"``).
        rows: the row kinds that carry it (of :data:`ROWS`).
        algorithms: the algorithms that log it (of :data:`ALGORITHM_NAMES`).
        meaning: what the code computes, with the paper section or algorithm line where one applies.
        condition: the option a key needs beyond the defaults, Markdown (``"`backend=ray`"``; "": a run of a listed
            algorithm with its defaults logs it, where it is defined).

    Examples:
        >>> doc = MetricDoc("alignment/mu/<class>", ("iteration",), ("daim",), "mu_i after the step.")
        >>> doc.matches("alignment/mu/refiner"), doc.matches("alignment/mu/refiner/x"), doc.family
        (True, False, 'alignment')
    """

    pattern: str
    rows: tuple[str, ...]
    algorithms: tuple[str, ...]
    meaning: str
    condition: str = ""
    _regex: re.Pattern = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        unknown = set(_PLACEHOLDER.findall(self.pattern)) - set(PLACEHOLDERS)
        if unknown:
            raise ValueError(f"MetricDoc {self.pattern!r}: unknown placeholders {sorted(unknown)}, "
                             f"allowed {sorted(PLACEHOLDERS)}")
        if not self.rows or set(self.rows) - set(ROWS):
            raise ValueError(f"MetricDoc {self.pattern!r}: rows must be a non-empty subset of {ROWS}, got {self.rows}")
        if not self.algorithms or set(self.algorithms) - set(ALGORITHM_NAMES):
            raise ValueError(f"MetricDoc {self.pattern!r}: algorithms must be a non-empty subset of "
                             f"{ALGORITHM_NAMES}, got {self.algorithms}")
        parts = re.split(r"(<[a-z_]+>)", self.pattern)
        regex = "".join(f"(?:{PLACEHOLDERS[p][0]})" if p in PLACEHOLDERS else re.escape(p) for p in parts)
        object.__setattr__(self, "_regex", re.compile(regex))

    def matches(self, key: str) -> bool:
        """Whether ``key`` is an instance of the pattern (each placeholder one segment of its kind)."""
        return self._regex.fullmatch(key) is not None

    @property
    def family(self) -> str:
        """The :data:`FAMILIES` key the pattern is listed under."""
        if self.pattern in FIXED_COLUMNS:
            return "columns"
        if self.rows == ("media",):
            return "media"
        return self.pattern.split("/", 1)[0]


def describe(key: str) -> MetricDoc | None:
    """The :class:`MetricDoc` of a concrete key (a ``metrics.csv`` column, a W&B history key), or None.

    Args:
        key: e.g. ``"island/driller/es_novelty"``, ``"eval/phi"``, ``"kind"``.
    """
    for doc in METRICS:
        if doc.matches(key):
            return doc
    return None


_ALL = ALGORITHM_NAMES
_MAINLANDS = ("daim", "ccea", "merl", "im")
_GEN = ("generation", "iteration")
_IT = ("iteration",)
_EVAL = ("eval",)
_LEARNERS = "`learners_team.episodes > 0` (DA-IM's preset `daim`, the recipes' default)"


def _m(pattern: str, rows: tuple[str, ...], algorithms: tuple[str, ...], meaning: str, condition: str = "") -> MetricDoc:
    return MetricDoc(pattern, rows, algorithms, " ".join(meaning.split()), condition)


#: Every key pattern runs log, by family (:data:`FAMILIES`).
METRICS: tuple[MetricDoc, ...] = (
    # ------------------------------------------------------------------ fixed columns
    _m("kind", (*ROW_KINDS,), _ALL, """What the row is: `generation` (one mainland generation inside an iteration;
       DA-IM and IM, whose iteration runs N generations), `iteration` (one `Algorithm.step`: a DA-IM or IM iteration;
       one generation for CCEA and MERL; one round of episodes and updates for MRL and the learners' team) or `eval`
       (the run's elite teams scored on fresh episodes, `evaluation.ChampionEval`, written after the iteration row it
       follows)."""),
    _m("frames", (*ROW_KINDS,), _ALL, """The x axis of every row: team-environment steps used so far by every
       rollout of the run (one frame = one step of one team's episode, until it ends): the mainland's teams, the
       learners' and islands' episodes, the ES candidates, the products' evaluation episodes; counted alike for every
       method (paper 4.4.3 compares methods against the number of environment steps). The `eval` rows' fresh episodes
       are not counted. `Algorithm.frames` when the row is written."""),
    _m("seed", (*ROW_KINDS,), _ALL, "The run's root seed (the algorithm config's `seed`, split per component)."),
    _m("iteration", (*ROW_KINDS,), _ALL, """`iteration` rows: iterations completed, this one included (1, 2, ...);
       `generation` rows: the iteration in progress (iterations completed + 1); `eval` rows: iterations completed
       when the evaluation ran."""),
    _m("generation", (*ROW_KINDS,), _ALL, """Mainland generations completed over the whole run (`Mainland.generation`);
       equal to `iteration` for CCEA and MERL (one generation per iteration) and for MRL and the learners' team (no
       mainland)."""),
    # ------------------------------------------------------------------ mainland
    _m("mainland/best_phi", _GEN, _ALL, """The best team fitness phi (equation 4, normalized: 1 = every ore refined)
       of the generation: paper 4.4.3's curve metric. A team's phi is its single episode's (the mean of
       `episodes_per_team` episodes where that is above 1, as MERL's 10). DA-IM and IM: each `generation` row its
       generation's, each `iteration` row the iteration's last generation's. MRL (no mainland): the best of the
       iteration's K x E teams over all islands, played with PPO's action noise (paper 4.4.3 reports MRL's best and
       average team). The learners' team: the best of its noisy episodes (uniform random actions during its first
       `random_frames`)."""),
    _m("mainland/best_phi_so_far", _GEN, _ALL, """The running maximum of `mainland/best_phi` over the run
       (`Algorithm.best_phi`; what `stop_phi` compares with)."""),
    _m("mainland/mean_phi", _GEN, _ALL, """The mean phi over the generation's population (the population in which
       MERL's and IM's migrants play). DA-IM: `generation` rows only. MRL: the mean over the iteration's K x E
       teams (paper 4.4.3's average team); the learners' team: the mean over its noisy episodes."""),
    _m("mainland/generation", _GEN, _MAINLANDS, """`Mainland.generation` after the generation's `tell`, the same
       number as the `generation` column. DA-IM: `generation` rows only."""),
    _m("mainland/best_transitions", _GEN, ("ccea", "merl", "im"), """The most ore transitions one team of the
       generation took part in: the maximum over teams of sum_i f_i, where f_i (`("team", "class_fitness")`, paper
       4.4.1) counts +1 per transition that class i's agents were required for."""),
    _m("mainland/mutated", _GEN, ("ccea", "merl", "im"), """Policies created by mutation for the next population's
       children (Algorithm 3 lines 9 and 11; `Generation.mutated`)."""),
    # ------------------------------------------------------------------ alignment
    _m("alignment/f/<class>", _IT, ("daim",), """Line 13's f_i as fed to `TeamComposition.update`: the ore
       transitions class i took part in (`("team", "class_fitness")`, paper 4.4.1), summed over every team of the
       iteration's N generations."""),
    _m("alignment/mu/<class>", _IT, ("daim",), """mu_i, the probability of class i in a team drawn for lines
       14-15, after line 13's step `w <- w + alpha sum_i grad mu_i (f_i - nu log mu_i)` (paper 3.3)."""),
    _m("alignment/entropy", _IT, ("daim",), """H(mu) = -sum_i mu_i log mu_i in nats after line 13's step (log 3 for
       the uniform composition)."""),
    # ------------------------------------------------------------------ island: DA-IM
    _m("island/<class>/behavior_loss", _IT, ("daim",), """Algorithm 4 line 2: the autoencoder's mean reconstruction
       error (masked MSE on the standardized step features) over the last epoch of this step's refit on the class's
       episodes in the episode store. Logged when the store holds episodes of the class."""),
    _m("island/<class>/es_novelty", _IT, ("daim",), """Algorithm 4 lines 4-5: the novelty psi (equation 1: mean
       distance to the k nearest descriptors of the novelty archive A^N_i) of the ES candidates, mean over the
       candidates and the N ES steps. Logged when the island ran an ES (`island.es_steps > 0` and a fitted behavior
       space)."""),
    _m("island/<class>/ddpg_loss_actor", _IT, ("daim",), """Algorithm 4 line 6: theta^pg's DDPG actor loss, mean
       over the step's `island.num_updates` minibatches from R_i (the learner reward where `island.reward` shapes
       r_d). Logged when R_i holds transitions."""),
    _m("island/<class>/ddpg_loss_value", _IT, ("daim",), """Algorithm 4 line 6: the DDPG critic's loss, mean over
       the same minibatches."""),
    _m("island/<class>/pg_rollout_frames", _IT, ("daim",), """Frames of theta^pg's own noisy episodes in the elite
       teams this step (`Explorer.explore`, the first `random_frames` with uniform random actions), counted in
       `frames` and in `island/<class>/frames`.""",
       "`island.explore.rollouts > 0` (DA-IM's presets `daim_fixes` and `daim`)"),
    _m("island/<class>/product_phi_pg", _IT, ("daim",), """Algorithm 4 line 7: theta^pg's phi, the mean over the
       `island.product_episodes` elite teams it played in, in place of a class slot (`Island.evaluate_policies`; the
       same value as `diag/phi/<class>/pg`). Logged once the behavior space is fitted (the products are archived
       then)."""),
    _m("island/<class>/product_phi_es", _IT, ("daim",), """The same for theta^n, the ES's product (the same value
       as `diag/phi/<class>/es`)."""),
    _m("island/<class>/product_rd_pg", _IT, ("daim",), """theta^pg's mean dense reward r_d (paper 4.4.1) per valid
       step of its own slots in those evaluation episodes."""),
    _m("island/<class>/product_rd_es", _IT, ("daim",), "The same for theta^n."),
    _m("island/<class>/elite_size", _IT, ("daim",), """The size of A^E_i: policies in the island's elite archive at the end
       of its step (before line 12 adds the mainland's elite policies)."""),
    _m("island/<class>/novelty_size", _IT, ("daim",), "The size of A^N_i: policies in its novelty archive, at the same time."),
    _m("island/<class>/frames", _IT, ("daim",), """Frames the island's step used (ES candidates' episodes,
       theta^pg's own episodes, the products' evaluation episodes), all counted in `frames`."""),
    # ------------------------------------------------------------------ island: IM
    _m("island/phi_mean", _IT, ("im",), """IM: the mean phi of the islands' team (every class-c slot plays island
       c's actor) over its `island_rollouts` episodes, with N(0, ppo.action_std^2) noise on every action."""),
    _m("island/phi_best", _IT, ("im",), "IM: the best phi of those episodes."),
    _m("island/<class>/rd_mean", _IT, ("im",), """IM: the env's per-agent reward (r_d, paper 4.4.1) per valid step of
       the class's slots in those episodes (the stored reward, also where `reward` shapes what PPO trains on)."""),
    _m("island/<class>/loss_objective", _IT, ("im",), """IM: the island's PPO clipped-surrogate loss (TorchRL
       `ClipPPOLoss`), mean over the update's minibatches."""),
    _m("island/<class>/loss_critic", _IT, ("im",), "IM: the island's PPO critic loss, mean over the same minibatches."),
    # ------------------------------------------------------------------ learner
    _m("learner/phi_mean", _IT, ("merl",), """MERL: the mean phi of the learners' team (every class-c slot plays
       learner c) over its `learner_rollouts` episodes with N(0, learner_noise^2) action noise (MERL's pg
       rollouts; their frames count)."""),
    _m("learner/phi_best", _IT, ("merl",), "MERL: the best phi of those episodes."),
    _m("learner/<class>/loss_value", _IT, ("merl", "learners_team"), """The class's learner's critic loss, mean over
       this step's minibatches: MERL's TD3 (`grad_steps_per_frame` x the generation's new frames steps, on r_d x
       `reward_scale`), the learners' team's DDPG (`updates` minibatches, on the learner reward). Logged when the
       learner stepped (MERL: its buffer holds `burn_in` rows)."""),
    _m("learner/<class>/loss_actor", _IT, ("merl", "learners_team"), """The learner's actor loss: MERL's TD3 mean
       over its delayed actor steps (0 when none), the learners' team's DDPG mean over its minibatches."""),
    _m("learner/<class>/updates", _IT, ("merl",), "MERL: the TD3 learner's critic steps so far in the run."),
    # ------------------------------------------------------------------ mrl
    _m("mrl/best_island_mean_phi", _IT, ("mrl",), """The best island's mean phi: the maximum over the K islands of
       the mean phi of its E teams this iteration."""),
    _m("mrl/share/<class>/<i>", _IT, ("mrl",), """Species i's share softmax(w[k, c])_i of the class, averaged over
       the K islands, after this iteration's Malthusian step (`composition_gradient`, as DA-IM's line 13). Classes
       of the team's composition only."""),
    # ------------------------------------------------------------------ diag: DA-IM (docs/metrics.md)
    _m("diag/phi/<class>/pg", _IT, ("daim",), """Phi of this iteration's theta^pg: mean phi of the
       `island.product_episodes` elite teams it was played in, in place of one slot of its class (the same value as
       `island/<class>/product_phi_pg`)."""),
    _m("diag/phi/<class>/es", _IT, ("daim",), "The same for theta^n (`island/<class>/product_phi_es`)."),
    _m("diag/phi/<class>/elite_teams", _IT, ("daim",), """Mean phi of the last generation's elite teams that hold
       the class (the teams the products were played in)."""),
    _m("diag/phi/elite_mean", _IT, ("daim",), "Mean phi of the last generation's elite teams."),
    _m("diag/reach/<class>/share", _IT, ("daim",), """Share of the valid states of the class's slots in the elite
       trajectories that are within reach (an ore the class acts on in view)."""),
    _m("diag/fire/<class>/pg", _IT, ("daim",), """Share of the within-reach states (at most 512, an even stride
       through the elite trajectories) on which theta^pg fires (`fire > 0`). Left out when no state is within
       reach."""),
    _m("diag/fire/<class>/es", _IT, ("daim",), "The same share for theta^n."),
    _m("diag/fire/<class>/elites", _IT, ("daim",), """The same share for each distinct elite policy of the class
       (the policies in the elite teams), averaged over them."""),
    _m("diag/migration/<class>/elite_policies", _IT, ("daim", "merl", "im"), """Distinct policies of the class in
       the last generation's elite teams. DA-IM: classes present in them; MERL and IM: every class (0 when
       absent)."""),
    _m("diag/migration/<class>/island_products", _IT, ("daim",), """Of those, how many are island products (theta^pg
       or theta^n of some island, drawn from A^E by lines 14-15)."""),
    _m("diag/migration/<class>/from_island", _IT, ("daim", "im"), """Of those, how many are island products or
       descend from one through the mainland's mutations (`descends_from` on the run's lineage). IM: island
       migrants (the islands' actors and their mutations, `island_pg` and `island_mutation`)."""),
    _m("diag/migration/<class>/from_learner", _IT, ("daim", "merl"), """Of those, how many are, or descend from, a
       learners' team migrant (lineage origin `learner`): DA-IM's generation learners, MERL's learners' team.""",
       f"{_LEARNERS} for DA-IM; MERL always logs it"),
    _m("diag/best_team/<class>/transitions", _IT, ("daim",), """Ore transitions the class took part in, f_i =
       `("team", "class_fitness")`, of the best team of the last generation."""),
    _m("diag/elite_teams/<class>/transitions", _IT, ("daim",), "The same, mean over the elite teams."),
    _m("diag/generation_learners/phi", _IT, ("daim",), """The learners' team's phi in its noisy episodes, mean over
       the iteration's generations.""", _LEARNERS),
    _m("diag/generation_learners/migrant_rank", _IT, ("daim",), """Where the learners' team migrated after a
       generation ranked in the next one (0 = best of the population), mean over the iteration.""", _LEARNERS),
    _m("diag/generation_learners/migrant_best_rank", _IT, ("daim",), "The same, best over the iteration.",
       _LEARNERS),
    # ------------------------------------------------------------------ diag: baselines
    _m("diag/migrant_rank", _IT, ("merl",), """MERL: the rank (0 = best) in this generation of the learners' team
       migrated into the population's last row at the previous one; from the second generation on."""),
    _m("diag/migrant_phi", _IT, ("merl",), "MERL: that migrant team's phi in this generation."),
    _m("diag/migrant_best_rank", _IT, ("im",), """IM: the best rank (0 = best) of the `migrants` teams migrated at
       the end of the previous iteration, in the first generation after their migration; from the second iteration
       on."""),
    # ------------------------------------------------------------------ eval
    _m("eval/phi", _EVAL, _ALL, """The champion on fresh episodes: the first of the run's elite teams (the top of
       its own latest ranking) played for `eval_episodes` fresh episodes on the run's map, in an env seeded apart
       from training (`EVAL_SEED`, the same spawns for every method), its mean phi. Every `eval_every` frames
       (checked at iteration ends) and at the end of the run; the headline metric of the comparisons."""),
    _m("eval/elite_mean", _EVAL, _ALL, """The mean over the run's elite teams of each one's mean phi on those fresh
       episodes (mainland methods: the last generation's `num_elites` elites; MRL: its `reported_elites` best teams
       of the iteration; the learners' team: its one noiseless team)."""),
    _m("eval/elite_best", _EVAL, _ALL, "The best of the elite teams' mean phi on those fresh episodes."),
    _m("eval/episodes", _EVAL, _ALL, "Fresh episodes per elite team in the evaluation (`eval_episodes`)."),
    _m("eval/eav/<class>", _IT, ("daim",), """Table 1's expected action variance (paper 4.4.3; docs/metrics.md) of
       the class's elite archive A^E_i on up to `eav_states` states drawn from the last generation's elite teams'
       trajectories; NaN with fewer than two policies or no state. Not Table 1 of `recipes/compare.py`, which
       scores the final elite teams' policies. `eav_states=0` turns it off."""),
    # ------------------------------------------------------------------ time
    _m("time/mainland", _IT, ("daim",), """Seconds of the iteration's line 10: its N generations with everything
       their hooks do (the learners' team, the generation rows' logging, checkpoints by time)."""),
    _m("time/islands", _IT, ("daim",), "Seconds of line 11, from submitting the islands' steps to gathering them."),
    _m("time/islands/es", _IT, ("daim",), """Seconds of the one ES search shared by every island (each island's
       `time/island/<class>/es` is then 0).""", "`island_batching=true`"),
    _m("time/island/<class>/total", _IT, ("daim",), "Seconds of the island's whole step (in its Ray actor under "
       "`backend=ray`)."),
    _m("time/island/<class>/projection", _IT, ("daim",), """Seconds of Algorithm 4 line 2: the autoencoder's refit
       and the archives' re-encoding."""),
    _m("time/island/<class>/es", _IT, ("daim",), "Seconds of lines 4-5, the ES on novelty."),
    _m("time/island/<class>/ddpg", _IT, ("daim",), "Seconds of line 6: theta^pg's own episodes and DDPG updates."),
    _m("time/island/<class>/archive", _IT, ("daim",), """Seconds of line 7: the products' evaluation episodes,
       encoding and archiving."""),
    # ------------------------------------------------------------------ distributed
    _m("distributed/bytes_sent", _IT, ("daim", "merl", "im", "mrl"), """Bytes of the tensors sent to the Ray actors
       (DA-IM's islands, the baselines' learners) since the last `iteration` row (`ray_actors.nbytes`).""",
       "`backend=ray`"),
    _m("distributed/bytes_received", _IT, ("daim", "merl", "im", "mrl"), """Bytes of the tensors received from them
       since the last `iteration` row.""", "`backend=ray`"),
    _m("distributed/restarts", _IT, ("daim", "merl", "im", "mrl"), """Actor restarts so far (an actor lost and
       rebuilt from the driver's state).""", "`backend=ray`"),
    # ------------------------------------------------------------------ media
    _m("plots/<plot>", ("media",), _ALL, """A PNG of the run directory as a W&B image or a TensorBoard image, every
       `media_every` iterations and at the end: `fitness` (the `mainland/` phi curves), `mu` (`alignment/mu/`),
       `eav` (`eval/eav/`), `behavior_space` (the elite archives' descriptors, Figure 6). A plot without data is not
       written.""", "`logger=wandb` or `logger=tensorboard` (and `plots=true`, the default)"),
    _m("eval/best_team", ("media",), _ALL, """A video (GIF) of the run's best team (`Algorithm.best_team`: the last
       generation's best; MRL: the iteration's; the learners' team: its noiseless team) playing one episode
       (`rollout.render_team`), with the plots; also `best_team.gif` in the run directory at the end.""",
       "`logger=wandb` or `logger=tensorboard` (and `plots=true`, the default)"),
)

__all__ = ["ALGORITHM_NAMES", "FAMILIES", "METRICS", "PLACEHOLDERS", "PLOT_NAMES", "ROWS", "MetricDoc", "describe"]
