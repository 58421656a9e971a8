"""Running an algorithm as a recipe: run directory, logger, progress bar, checkpoints, resume, plots.

A recipe script is a hydra entry point that hands its config dict to :func:`run_recipe`. Everything a run
writes goes to ``<run.out_dir>/<name>/``: ``config.yaml``, ``checkpoint.pt``, the logger's files
(``<name>/scalars/*.csv`` for the CSV logger) and ``*.png`` plots.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
from tqdm.auto import tqdm

from daim_torchrl.algorithms import ALGORITHMS, load_checkpoint, run, save_checkpoint
from daim_torchrl.config import ConfigError, field_docs, from_dict, leaves, parse_frames, to_dict
from daim_torchrl.cores import thread_warning
from daim_torchrl.envs import MiningEnv
from daim_torchrl.evaluation import ChampionEval
from daim_torchrl.logging import METRICS_CSV, LoggerKind, RunLogger, read_metrics
from daim_torchrl.plots import plot_behavior_spaces, plot_series, save_gif
from daim_torchrl.rollout import render_team
from daim_torchrl.rundir import (
    CHECKPOINT_NAME,
    RunLock,
    check_same_run,
    check_writable,
    claim_new,
    resolve_resume,
    run_directory,
    write_config,
)
from daim_torchrl.stopping import StopOnSignal
from daim_torchrl.validation import Validated, param


@dataclass
class WandbConfig:
    """W&B run settings, passed to ``wandb.init`` (as CleanRL and BenchMARL expose them)."""

    project: str = "daim-torchrl"
    """W&B project."""
    entity: str | None = None
    """W&B entity (user or team); null: the account's default."""
    group: str | None = None
    """Run group; null: "<name>-<problem>-c<coupling>", so the seeds of one experiment group together."""
    name: str | None = None
    """Run name; null: "<name>-seed<seed>"."""
    tags: tuple[str, ...] = ()
    """Run tags."""
    job_type: str = "train"
    """W&B job type."""
    mode: Literal["online", "offline", "disabled"] | None = None
    """null: W&B's own choice (``WANDB_MODE``), and "offline" when no API key is configured."""
    artifact: bool | None = None
    """Log the final checkpoint as a W&B artifact; null: only when online."""


@dataclass
class RunConfig(Validated):
    """How long to run and where to write (not part of the algorithm)."""

    max_frames: int | None = param(1_000_000, ge=0)
    """Frame budget (team-environment steps). Written as 3000000, 3M or 500k. Checked at every generation
    boundary: a DA-IM iteration is cut after the generation that reaches it (the log says so; ``resume=`` with a
    larger budget finishes it)."""
    max_iterations: int | None = param(None, ge=0)
    """Iteration budget (generations for CCEA); the first of the two budgets to run out stops the run."""
    stop_phi: float | None = param(None, gt=0, le=1)
    """Also stop at the first generation boundary where the best team's phi (running max) reaches this; 1.0: once
    a team refines every ore, when the fitness curve cannot rise any more. null: run the whole budget."""
    eval_every: int = param(100_000, ge=0)
    """Frames between evaluations of the run's elite teams on fresh episodes (``evaluation.ChampionEval``: an
    env of its own, frames not counted), at the first iteration end past each multiple and at the end of the run;
    ``eval`` rows of ``metrics.csv`` (``eval/phi``: the champion's mean phi). 0: never."""
    eval_episodes: int = param(64, ge=1)
    """Fresh episodes per elite team in each evaluation."""
    stop_eval_phi: float | None = param(None, gt=0, le=1)
    """Also stop at the first evaluation whose champion phi (``eval/phi``) reaches this (0.99: the champion
    refines almost every ore on fresh episodes). Needs ``eval_every > 0``; not with ``stop_phi``."""
    logger: LoggerKind = "csv"
    """"csv" (default, no account), "wandb" (offline without an API key), "tensorboard", "none". Every logger
    also writes ``metrics.csv``."""
    out_dir: str = "runs"
    """Runs go to ``<out_dir>/<name>/seed<seed>/``."""
    checkpoint_every: int = param(10, ge=0)
    """Iterations between checkpoints (0: only by time, on a signal and at the end)."""
    checkpoint_seconds: float | None = param(300.0, gt=0, finite=False)
    """Also checkpoint at the first generation boundary this many seconds after the last one (null: never by
    time). A SIGKILL loses at most this much, plus the iteration's island phase in progress."""
    checkpoint_buffers: bool = True
    """Save the replay buffers and the episode store in checkpoints (DA-IM). Needed for a resume that repeats the
    uninterrupted run exactly; False makes checkpoints much smaller and a resumed run refills them."""
    resume: str | None = None
    """A run directory (or its checkpoint file) to continue; "auto": this run's own directory if it holds a
    checkpoint, else a new run. The recipe, problem and config must match the saved ones."""
    threads: int = param(1, ge=1)
    """torch intra-op threads (of this process, and of each island actor under ``backend=ray``). 1 by default: the
    run keeps its speed beside another busy process, where 2 threads spin (docs/performance.md, "Threads"). A run
    whose threads outnumber the free cores says so at start."""
    backend: Literal["local", "ray"] = "local"
    """"local": everything in this process. "ray": DA-IM's islands (``algorithms.daim_ray``), or IM's, MERL's and
    MRL's learners (``algorithms.learners_ray``), in Ray actors, all at once, with the same results (``pip install
    'daim-torchrl[distributed]'``; docs/distributed.md). CCEA has nothing to distribute."""
    ray_address: str = ""
    """``backend=ray``: a running cluster's "host:port" (``ray start --head``); "": a local cluster on loopback."""
    progress: bool = True
    """Show a tqdm progress bar (updated every generation)."""
    plots: bool = True
    """Write PNG plots and the best team's GIF every ``media_every`` iterations and at the end."""
    media_every: int = param(10, ge=0)
    """Iterations between plots and videos (also sent to W&B / TensorBoard); 0: only at the end."""
    wandb: WandbConfig = field(default_factory=lambda: WandbConfig())
    """W&B settings (``logger=wandb``): ``wandb.project=...``, ``wandb.tags=[a,b]``, ..."""

    def check(self) -> None:
        if self.max_frames is None and self.max_iterations is None:
            self.fail("max_frames", "set when max_iterations is null (at least one of the two budgets)")
        if self.stop_phi is not None and self.stop_eval_phi is not None:
            self.fail("stop_eval_phi", "null when stop_phi is set (set one of stop_phi, the best single episode, and "
                      "stop_eval_phi, the champion on fresh episodes)")
        if self.stop_eval_phi is not None and self.eval_every == 0:
            self.fail("stop_eval_phi", "null when eval_every=0 (it needs evaluations: set eval_every > 0)")


def recipe_schema(algorithm: str) -> dict[str, Any]:
    """The full default config of a recipe for ``algorithm`` as one flat dict (hydra's schema).

    The algorithm's fields (``env``, ``mainland``, ``seed``, ...) and the run's fields (``max_frames``,
    ``logger``, ``resume``, ...) share the top level (their names never collide), so overrides read
    ``env.coupling=6 logger=wandb seed=3``.
    """
    _, config_cls = ALGORITHMS[algorithm]
    return {"name": algorithm, **to_dict(config_cls()), **to_dict(RunConfig())}


#: Recipe scripts in ``recipes/``: name -> (algorithm, problem).
RECIPES = {
    "daim_cim": ("daim", "common_interest_mining"),
    "daim_cm": ("daim", "cooperative_mining"),
    "ccea_cim": ("ccea", "common_interest_mining"),
    "ccea_cm": ("ccea", "cooperative_mining"),
    "merl_cim": ("merl", "common_interest_mining"),
    "merl_cm": ("merl", "cooperative_mining"),
    "im_cim": ("im", "common_interest_mining"),
    "im_cm": ("im", "cooperative_mining"),
    "mrl_cim": ("mrl", "common_interest_mining"),
    "mrl_cm": ("mrl", "cooperative_mining"),
}


def register_hydra_configs() -> None:
    """Register with hydra every algorithm's schema (``<algorithm>_schema``), its ``--help`` page and the presets.

    The schema is ``recipe_schema(algorithm)``; it selects ``hydra/help: <algorithm>_help``, whose template is
    :func:`help_text` (every field with its default and docstring). A preset (group ``preset``, package
    ``_global_``) is only the override dict of ``PRESETS[name]``, so it changes exactly the fields it names; the
    presets' earlier names (``PRESET_ALIASES``) are registered as the same dicts.
    """
    from hydra.core.config_store import ConfigStore

    from daim_torchrl.algorithms import PRESETS
    from daim_torchrl.algorithms.daim import PRESET_ALIASES

    store = ConfigStore.instance()
    for algorithm in ALGORITHMS:
        text = help_text(algorithm).replace("${", "$ {").replace("$", "$$")  # literal for OmegaConf and string.Template
        store.store(group="hydra/help", name=f"{algorithm}_help", node={
            "app_name": "${hydra.job.name}",
            "header": f"${{hydra.help.app_name}}: the {algorithm} recipe (daim-torchrl), run with hydra.",
            "footer": "--cfg job prints the composed config without running; --hydra-help lists hydra's own flags.",
            "template": "${hydra.help.header}\n\n== Config groups (group=option) ==\n$APP_CONFIG_GROUPS\n\n"
                        f"{text}\n\n${{hydra.help.footer}}\n",
        })
        node = {"defaults": [{"override /hydra/help": f"{algorithm}_help"}, "_self_"], **recipe_schema(algorithm)}
        store.store(name=f"{algorithm}_schema", node=node)
    for preset, overrides in PRESETS.items():
        store.store(group="preset", name=preset, node=to_dict(overrides), package="_global_")
    for alias, preset in PRESET_ALIASES.items():  # the presets' earlier names
        store.store(group="preset", name=alias, node=to_dict(PRESETS[preset]), package="_global_")


def help_text(algorithm: str, composed: dict[str, Any] | None = None, source: str = "") -> str:
    """The fields of a recipe for ``algorithm``, grouped by sub-config: ``name=value  docstring`` per line, then the
    presets and the fields each one changes.

    The docstrings are the dataclasses' field docstrings (:func:`daim_torchrl.config.field_docs`). The values are
    the dataclasses' defaults, or, given ``composed`` (the flat recipe config a command would run: hydra's
    composition of the recipe's YAML, its preset and the overrides), that config's, each followed by the default
    where it differs; ``source`` says where they come from (``"preset daim, daim_cim.yaml"``).
    """
    from daim_torchrl.algorithms import PRESETS
    from daim_torchrl.algorithms.daim import PRESET_ALIASES

    _, config_cls = ALGORITHMS[algorithm]
    if composed is None:
        name, algo, run = algorithm, config_cls(), RunConfig()
        where = ("Values shown are the dataclass defaults; the recipe's YAML (daim_torchrl/configs/) and the preset "
                 "change some of them.")
    else:
        name, algo, run = parse(algorithm, composed)
        where = (f"Values shown are what this command runs ({source}); where one differs from the dataclass default, "
                 "the default follows in brackets.")
    lines = [
        textwrap.fill("Set any field below as name=value (nested: env.coupling=6); an unknown key or a bad value stops "
                      "the run before any work. " + where, width=116),
        "",
        *_help_group(algo, "", field_docs(config_cls), f"{algorithm} ({config_cls.__name__})",
                     None if composed is None else config_cls()),
        *_help_group(run, "", field_docs(RunConfig), "run (RunConfig): how long to run and where to write",
                     None if composed is None else RunConfig()),
    ]
    lines.insert(lines.index("== run (RunConfig): how long to run and where to write ==") + 1,
                 _wrap(f"name={name}", "The run's name (each recipe's YAML sets its own): it writes to `<out_dir>/<name>/`."))
    if hasattr(config_cls, "preset"):
        lines.append("== presets (preset=<name>): the fields each one changes ==")
        for preset, overrides in PRESETS.items():
            changes = " ".join(f"{k}={_help_value(v)}" for k, v in leaves(overrides))
            aliases = [a for a, p in PRESET_ALIASES.items() if p == preset]
            also = f" (also preset={', '.join(aliases)})" if aliases else ""
            lines.append(_wrap(f"{preset}:", (changes or "(the defaults)") + also))
    return "\n".join(lines).rstrip()


def _help_group(obj: Any, prefix: str, docs: dict[str, str], title: str, default: Any = None) -> list[str]:
    """``== title ==`` and a line per field of ``obj`` (``key=value  docstring``), then its nested configs; a value
    that differs from ``default``'s (the same dataclass at its defaults; None: no comparison) shows the default."""
    scalars, nested = [], []
    for f in dataclasses.fields(obj):
        value, key = getattr(obj, f.name), prefix + f.name
        base = None if default is None else getattr(default, f.name)
        if dataclasses.is_dataclass(value):
            nested.append((key, value, base))
        else:
            shown = f"{key}={_help_value(value)}"
            if default is not None and _help_value(value) != _help_value(base):
                shown += f" [{_help_value(base)}]"
            scalars.append(_wrap(shown, docs.get(key, "")))
    out = [f"== {title} ==", *scalars, ""] if scalars else []
    for key, value, base in nested:
        summary = " ".join((type(value).__doc__ or "").strip().split("\n\n")[0].split()).split(". ")[0].rstrip(".")
        sub = _help_group(value, key + ".", docs, f"{key} ({type(value).__name__}): {summary}",
                          base if isinstance(base, type(value)) else (None if default is None else type(value)()))
        if key in docs and sub:
            sub.insert(1, _wrap("", docs[key]))
        out += sub
    return out


def _help_value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_help_value(v) for v in value) + "]"
    return str(value)


def _wrap(head: str, doc: str = "") -> str:
    import textwrap

    doc = " ".join(doc.replace("``", "`").split())
    text = f"{head}  {doc}" if head and doc else head or doc
    return textwrap.fill(text, width=116, initial_indent="  ", subsequent_indent="      ", break_long_words=False,
                         break_on_hyphens=False)


def parse(algorithm: str, data: dict[str, Any]):
    """Validate a flat recipe config dict, before any work.

    Raises:
        ConfigError: the first bad field, named by its dotted path (``env.coupling: must be an integer >= 1,
            got 0``): an unknown key, a value of the wrong type or out of range, a device this machine lacks.

    Returns:
        (name, algorithm config, RunConfig).
    """
    if algorithm not in ALGORITHMS:
        raise ConfigError("algorithm", f"expected one of {', '.join(map(repr, ALGORITHMS))}, got {algorithm!r}")
    _, config_cls = ALGORITHMS[algorithm]
    algo_fields = {f.name for f in dataclasses.fields(config_cls)}
    run_fields = {f.name for f in dataclasses.fields(RunConfig)}
    data = dict(data)
    unknown = sorted(set(data) - algo_fields - run_fields - {"name"}, key=str)
    if unknown:
        also = f" (also unknown: {', '.join(map(str, unknown[1:]))})" if len(unknown) > 1 else ""
        allowed = ", ".join(sorted(algo_fields | run_fields | {"name"}))
        raise ConfigError(str(unknown[0]), f"unknown key{also}; allowed at the top level: {allowed}")
    name = data.get("name", algorithm)
    if not isinstance(name, str | int) or isinstance(name, bool) or not str(name):
        raise ConfigError("name", f"expected a non-empty string (the run's directory name), got {name!r}")
    if isinstance(data.get("max_frames"), str):  # max_frames=3M, 500k, as compare.py's frames=
        frames = parse_frames("max_frames", data["max_frames"])
        data["max_frames"] = data["max_frames"] if frames is None else frames
    algo = from_dict(config_cls, {k: v for k, v in data.items() if k in algo_fields})
    run_cfg = from_dict(RunConfig, {k: v for k, v in data.items() if k in run_fields})
    return str(name), algo, run_cfg


class RunInterrupted(Exception):
    """A run stopped by SIGINT / SIGTERM after writing its checkpoint. ``exit_code``: 128 + the signal."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def run_recipe(algorithm: str, data: dict[str, Any]) -> Path:
    """Build, run (or resume), log, checkpoint and plot one run. Returns its run directory.

    The run lives in ``<out_dir>/<name>/seed<seed>/`` (:mod:`daim_torchrl.rundir`): a new run refuses a
    directory that holds another run's files, ``resume=`` continues one after checking recipe, problem and
    config. SIGINT or SIGTERM stop at the next generation boundary, write a checkpoint and raise
    :class:`RunInterrupted`; checkpoints are also written every ``checkpoint_every`` iterations and every
    ``checkpoint_seconds``.

    Raises:
        ConfigError: a bad field (before any work).
        RunError: the run directory or the resume cannot be used (before any work).
        RunInterrupted: a signal stopped the run (its checkpoint is written).
    """
    name, algo_cfg, run_cfg = parse(algorithm, data)
    if run_cfg.backend == "ray":
        if algorithm == "ccea":
            raise ConfigError("backend", "backend=ray runs DA-IM's islands and the baselines' learners in Ray "
                              "actors; the ccea recipe has neither (one mainland, one batched rollout): use "
                              "backend=local (compare.py backend=ray spreads whole runs over a cluster)")
        if algorithm == "daim":
            from daim_torchrl.algorithms.daim_ray import RayIslands

            RayIslands.check(algo_cfg)
    seed = algo_cfg.seed
    own_dir = run_directory(run_cfg.out_dir, name, seed)
    explicit = run_cfg.resume not in (None, "", "auto")  # resume=<dir or checkpoint>
    run_dir = resolve_resume(run_cfg.resume, own_dir) if explicit else own_dir
    with RunLock(run_dir):
        # "auto" decides under the lock: a run that just ended there may have checkpointed
        resume_dir = run_dir if explicit else (resolve_resume("auto", own_dir) if run_cfg.resume else None)
        return _run_locked(algorithm, name, algo_cfg, run_cfg, run_dir, resume_dir)


def _run_locked(algorithm: str, name: str, algo_cfg, run_cfg: RunConfig, run_dir: Path, resume_dir: Path | None) -> Path:
    """:func:`run_recipe`'s run, in ``run_dir`` (its :class:`~daim_torchrl.rundir.RunLock` held)."""
    seed = algo_cfg.seed
    saved = {"name": name, "algorithm": algorithm, "config": to_dict(algo_cfg), "run": to_dict(run_cfg)}
    if resume_dir is not None:
        check_same_run(resume_dir, saved, to_dict(ALGORITHMS[algorithm][1]()))
    else:
        claim_new(run_dir)
    check_writable(run_dir)

    torch.set_num_threads(run_cfg.threads)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # TorchRL logs every storage allocation at INFO
    say = _run_log(run_dir)
    algo_cls, _ = ALGORITHMS[algorithm]
    algo = algo_cls(algo_cfg)
    algo.notify = say
    logger_state = None
    if resume_dir is not None:
        extra = load_checkpoint(resume_dir, algo)
        logger_state = extra.get("logger")
        say(f"resumed {run_dir} at iteration {algo.iteration}, {algo.frames:,} frames"
            + (" (inside an iteration cut at a generation boundary)" if algo.mid_iteration else ""))
    else:
        say(f"new run in {run_dir}")
    crowded = thread_warning(run_cfg.threads)
    if crowded is not None:
        say(f"warning: {crowded}")
    runner = None
    if run_cfg.backend == "ray" and algorithm == "daim":
        from daim_torchrl.algorithms.daim_ray import RayIslands

        runner = RayIslands.attach(algo, address=run_cfg.ray_address, threads=run_cfg.threads, notify=say)
        say(f"backend=ray: {len(algo.islands)} islands in {runner.num_workers} Ray actors")
    elif run_cfg.backend == "ray":
        from daim_torchrl.algorithms.learners_ray import RayLearners

        runner = RayLearners.attach(algo, address=run_cfg.ray_address, threads=run_cfg.threads, notify=say)
        say(f"backend=ray: {len(runner.proxies)} learners in {runner.num_workers} Ray actors")
    write_config(run_dir, saved)
    env_cfg = algo_cfg.env
    wandb = {**to_dict(run_cfg.wandb)}
    wandb["group"] = wandb["group"] or f"{name}-{env_cfg.name}-c{env_cfg.coupling}"
    wandb["name"] = wandb["name"] or f"{name}-seed{seed}"
    artifact = wandb.pop("artifact")
    logger = RunLogger(run_cfg.logger, run_dir, exp_name=name, config=saved, seed=seed, wandb=wandb, state=logger_state)

    def row(kind: str, a, metrics: dict) -> None:
        iteration = a.iteration if kind == "iteration" else a.iteration + 1
        values = {k: v for k, v in metrics.items() if k not in ("frames", "iteration")}
        logger.log(kind, values, frames=a.frames, iteration=iteration, generation=a.generation)

    def media(final: bool = False) -> None:
        if run_cfg.plots:
            write_plots(algo, name, run_dir, logger, video=final or run_cfg.logger in ("wandb", "tensorboard"))

    evaluate = ChampionEval(run_cfg.eval_every, episodes=run_cfg.eval_episodes, start=algo.frames)
    if resume_dir is not None and extra.get("eval") is not None:  # where the schedule stood at the checkpoint
        evaluate.load_state_dict(extra["eval"])

    def evaluation(a) -> None:
        metrics = evaluate(a)
        if metrics:
            logger.log("eval", metrics, frames=a.frames, iteration=a.iteration, generation=a.generation)

    def on_iteration(a, metrics: dict) -> None:
        if runner is not None and algorithm != "daim":  # DA-IM logs its islands' bytes itself
            metrics = {**metrics, **runner.metrics()}
        row("iteration", a, metrics)
        if evaluate.due(a):
            evaluation(a)
        if run_cfg.media_every and a.iteration % run_cfg.media_every == 0:
            media()

    algo.on_iteration(on_iteration)
    algo.on_generation(lambda a, metrics: row("generation", a, metrics))
    algo.checkpoint_buffers = run_cfg.checkpoint_buffers

    def checkpoint() -> None:
        try:
            save_checkpoint(run_dir / CHECKPOINT_NAME, algo, {"logger": logger.state_dict(), "eval": evaluate.state_dict()})
        except OSError as err:  # a full disk: the previous checkpoint is intact; the run goes on
            say(f"checkpoint not written ({err.strerror or err}); {run_dir / CHECKPOINT_NAME} is still the previous one")

    try:
        with StopOnSignal(notify=say) as stop:
            result = run(
                algo,
                max_frames=run_cfg.max_frames,
                max_iterations=run_cfg.max_iterations,
                progress=run_cfg.progress,
                on_checkpoint=checkpoint,
                checkpoint_every=run_cfg.checkpoint_every,
                checkpoint_seconds=run_cfg.checkpoint_seconds,
                stop=stop,
                stop_phi=run_cfg.stop_phi if run_cfg.stop_eval_phi is None else run_cfg.stop_eval_phi,
                score=None if run_cfg.stop_eval_phi is None else lambda: evaluate.latest,
            )
        if run_cfg.eval_every and evaluate.last_frames != algo.frames and result.reason != "stopped":
            evaluation(algo)  # the end of the run
        where = f"iteration {algo.iteration}, generation {algo.generation}, {algo.frames:,} frames"
        if result.reason == "stopped":
            raise RunInterrupted(
                f"interrupted at {where}: checkpoint written to {run_dir / CHECKPOINT_NAME}; "
                f"continue with resume={run_dir}", stop.exit_code,
            )
        if result.reason == "stop_phi" and run_cfg.stop_eval_phi is not None:
            say(f"finished (stop_eval_phi) at {where}: champion phi {evaluate.latest:.3f} on "
                f"{run_cfg.eval_episodes} fresh episodes >= stop_eval_phi={run_cfg.stop_eval_phi:g}")
        elif result.reason == "stop_phi":
            say(f"finished (stop_phi) at {where}: best phi {algo.best_phi:.3f} >= stop_phi={run_cfg.stop_phi:g}")
        elif algo.mid_iteration:
            say(f"max_frames={run_cfg.max_frames:,} reached inside an iteration: stopped at {where}, a generation "
                "boundary (resume with a larger max_frames to finish the iteration)")
        else:
            say(f"finished ({result.reason}) at {where}")
        media(final=True)
        if run_cfg.logger == "wandb" and (artifact if artifact is not None else logger.online):
            logger.log_artifact(run_dir / CHECKPOINT_NAME, name=f"{wandb['name']}-checkpoint")
    finally:
        logger.close()
        if runner is not None:
            runner.close()
    return run_dir


def _run_log(run_dir: Path):
    """``say(message)``: one line to the terminal (above the progress bar) and to ``<run_dir>/log.txt``."""
    path = run_dir / "log.txt"

    def say(message: str) -> None:
        tqdm.write(message, file=sys.stderr)
        with path.open("a") as fh:
            fh.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}\n")

    return say


def write_plots(algo, name: str, run_dir: Path, logger: RunLogger | None = None, *, video: bool = True) -> list[Path]:
    """Figures from ``metrics.csv`` (fitness, mu, EAV), the behavior spaces, the best team's GIF; sent to the
    logger as images and a video where it takes them."""
    history = read_metrics(run_dir / METRICS_CSV)
    env_cfg = algo.config.env
    title = f"{name}: {env_cfg.name}, c={env_cfg.coupling}, seed {algo.config.seed}"
    names = algo.env_config.class_names
    fitness = [h for h in history if "mainland/mean_phi" in h]
    paths = [
        plot_series(fitness, ["mainland/best_phi_so_far", "mainland/best_phi", "mainland/mean_phi"], run_dir / "fitness.png",
                    title=title, ylabel="team fitness phi"),
        plot_series(history, [f"alignment/mu/{n}" for n in names], run_dir / "mu.png", title=title, ylabel="mu (team composition)"),
        plot_series(history, [f"eval/eav/{n}" for n in names], run_dir / "eav.png", title=title, ylabel="EAV"),
        plot_behavior_spaces(algo.behavior_spaces(), names, run_dir / "behavior_space.png", title=title),
    ]
    paths = [p for p in paths if p is not None]
    if logger is not None:
        logger.log_images(paths, frames=algo.frames)
    best = algo.best_team() if video else None
    if best is not None:
        pools, team = best
        env = MiningEnv(algo.env_config, num_envs=1, device=pools[0].device, seed=0)
        frames = render_team(env, pools, team)
        paths.append(save_gif(frames, run_dir / "best_team.gif"))
        if logger is not None:
            logger.log_video("eval/best_team", frames, frames=algo.frames)
    return paths


__all__ = ["RECIPES", "RunConfig", "RunInterrupted", "WandbConfig", "help_text", "parse", "recipe_schema",
           "register_hydra_configs", "run_recipe", "write_plots"]
