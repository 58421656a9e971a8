"""Running an algorithm as a recipe: run directory, logger, progress bar, checkpoints, resume, plots.

A recipe script is a hydra entry point that hands its config dict to :func:`run_recipe`. Everything a run
writes goes to ``<run.out_dir>/<name>/``: ``config.yaml``, ``checkpoint.pt``, the logger's files
(``<name>/scalars/*.csv`` for the CSV logger) and ``*.png`` plots.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from daim_torchrl.algorithms import ALGORITHMS, load_checkpoint, run, save_checkpoint
from daim_torchrl.algorithms.base import CHECKPOINT_NAME
from daim_torchrl.config import from_dict, to_dict
from daim_torchrl.envs import MiningEnv
from daim_torchrl.logging import (
    LOGGERS,
    log_metrics,
    make_logger,
    plot_behavior_spaces,
    plot_series,
    save_gif,
)
from daim_torchrl.rollout import render_team


@dataclass
class RunConfig:
    """How long to run and where to write (not part of the algorithm)."""

    max_frames: int | None = 1_000_000
    """Frame budget (team-environment steps)."""
    max_iterations: int | None = None
    """Iteration budget (generations for CCEA); the first of the two budgets to run out stops the run."""
    logger: str = "csv"
    """"csv" (default, no account), "wandb" (set WANDB_MODE=offline without an account), "tensorboard",
    "none"."""
    out_dir: str = "runs"
    """Runs go to ``<out_dir>/<name>/``."""
    checkpoint_every: int = 10
    """Iterations between checkpoints (0: only at the end)."""
    checkpoint_buffers: bool = True
    """Save the replay buffers and the episode store in checkpoints (DA-IM). Needed for a resume that repeats the
    uninterrupted run exactly; False makes checkpoints much smaller and a resumed run refills them."""
    resume: str | None = None
    """A run directory (or checkpoint file) to continue from; the config must match the saved one."""
    threads: int = 2
    """torch intra-op threads."""
    progress: bool = True
    """Show a tqdm progress bar."""
    plots: bool = True
    """Write PNG plots at the end."""

    def __post_init__(self) -> None:
        if self.logger not in LOGGERS:
            raise ValueError(f"logger must be one of {LOGGERS}, got {self.logger!r}")
        if self.max_frames is None and self.max_iterations is None:
            raise ValueError("max_frames or max_iterations must be set")
        for name in ("max_frames", "max_iterations"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 0):
                raise ValueError(f"{name} must be a non-negative integer or null, got {v!r}")
        if not isinstance(self.threads, int) or self.threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {self.threads!r}")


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
}


def register_hydra_configs() -> None:
    """Register every algorithm's schema (``<algorithm>_schema``) and DA-IM's presets with hydra."""
    from hydra.core.config_store import ConfigStore

    from daim_torchrl.algorithms import PRESETS

    store = ConfigStore.instance()
    for algorithm in ALGORITHMS:
        store.store(name=f"{algorithm}_schema", node=recipe_schema(algorithm))
    for preset, make in PRESETS.items():
        store.store(group="preset", name=preset, node=to_dict(make()), package="_global_")


def parse(algorithm: str, data: dict[str, Any]):
    """Validate a flat recipe config dict. Raises ValueError naming the first bad key, before any work.

    Returns:
        (name, algorithm config, RunConfig).
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; registered: {sorted(ALGORITHMS)}")
    _, config_cls = ALGORITHMS[algorithm]
    algo_fields = {f.name for f in dataclasses.fields(config_cls)}
    run_fields = {f.name for f in dataclasses.fields(RunConfig)}
    data = dict(data)
    unknown = sorted(set(data) - algo_fields - run_fields - {"name"})
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown}; allowed: {sorted(algo_fields | run_fields | {'name'})}")
    name = str(data.get("name", algorithm))
    algo = from_dict(config_cls, {k: v for k, v in data.items() if k in algo_fields})
    run_cfg = from_dict(RunConfig, {k: v for k, v in data.items() if k in run_fields})
    return name, algo, run_cfg


def run_recipe(algorithm: str, data: dict[str, Any]) -> Path:
    """Build, run (or resume), log, checkpoint and plot. Returns the run directory.

    Ctrl-C stops the run: the latest complete checkpoint stays valid (checkpoints are written atomically) and
    every logged scalar is already flushed to disk.
    """
    name, algo_cfg, run_cfg = parse(algorithm, data)
    torch.set_num_threads(run_cfg.threads)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # TorchRL logs every storage allocation at INFO
    run_dir = Path(run_cfg.out_dir) / name
    algo_cls, _ = ALGORITHMS[algorithm]
    saved = {"name": name, "algorithm": to_dict(algo_cfg)}
    algo = algo_cls(algo_cfg)
    logger_state, history = None, []
    if run_cfg.resume:
        resume = Path(run_cfg.resume)
        config_file = (resume if resume.is_dir() else resume.parent) / "config.json"
        if config_file.is_file():
            before = json.loads(config_file.read_text())
            if before.get("algorithm") != saved["algorithm"]:
                diff = _diff(before.get("algorithm", {}), saved["algorithm"], "")
                raise ValueError(f"resume: config differs from the saved run at {diff}")
        extra = load_checkpoint(resume, algo)
        logger_state, history = extra.get("logger"), list(extra.get("history", []))
        run_dir = resume if resume.is_dir() else resume.parent
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(saved, indent=2))
    logger = make_logger(run_cfg.logger, run_dir, name, config=saved, state_dict=logger_state)

    def record(a, metrics: dict) -> None:
        history.append(dict(metrics))
        log_metrics(logger, {k: v for k, v in metrics.items() if k != "frames"}, a.frames)

    algo.on_iteration(record)
    if hasattr(algo, "on_generation"):
        algo.on_generation(record)
    if hasattr(algo, "checkpoint_buffers"):
        algo.checkpoint_buffers = run_cfg.checkpoint_buffers

    def checkpoint() -> None:
        extra = {"history": history}
        if logger is not None and hasattr(logger, "state_dict"):
            extra["logger"] = logger.state_dict()
        save_checkpoint(run_dir / CHECKPOINT_NAME, algo, extra)

    try:
        run(
            algo,
            max_frames=run_cfg.max_frames,
            max_iterations=run_cfg.max_iterations,
            progress=run_cfg.progress,
            on_checkpoint=checkpoint,
            checkpoint_every=run_cfg.checkpoint_every,
        )
    except KeyboardInterrupt:
        print(f"interrupted: the last checkpoint in {run_dir} is complete; resume with resume={run_dir}")
        raise
    if run_cfg.plots:
        write_plots(algo, name, history, run_dir, logger)
    if logger is not None and run_cfg.logger == "wandb":
        import wandb

        wandb.finish()
    return run_dir


def write_plots(algo, name: str, history: list[dict], run_dir: Path, logger) -> list[Path]:
    """The end-of-run figures (and, for W&B, the same as images plus a video of the best team)."""
    env_cfg = algo.config.env
    title = f"{name}: {env_cfg.name}, c={env_cfg.coupling}"
    names = algo.env.config.class_names
    fitness = [h for h in history if "mainland/mean_phi" in h]
    paths = [
        plot_series(fitness, ["mainland/best_phi", "mainland/mean_phi"], run_dir / "fitness.png", title=title, ylabel="team fitness phi"),
        plot_series(history, [f"alignment/mu/{n}" for n in names], run_dir / "mu.png", title=title, ylabel="mu (team composition)"),
        plot_series(history, [f"eval/eav/{n}" for n in names], run_dir / "eav.png", title=title, ylabel="EAV"),
    ]
    if hasattr(algo, "islands"):
        paths.append(plot_behavior_spaces(algo.islands, names, run_dir / "behavior_space.png", title=title))
    paths = [p for p in paths if p is not None]
    video = None
    if algo.mainland.elites is not None:
        env = MiningEnv(algo.env.config, num_envs=1, device=algo.env.device, seed=0)
        video = render_team(env, algo.mainland.pools, algo.mainland.elites[0])
        paths.append(save_gif(video, run_dir / "best_team.gif"))
    if logger is not None and type(logger).__name__ == "WandbLogger":
        import wandb

        logger.experiment.log({f"plots/{p.stem}": wandb.Image(str(p)) for p in paths if p.suffix == ".png"})
    if logger is not None and video is not None and type(logger).__name__ in ("WandbLogger", "TensorboardLogger"):
        logger.log_video("eval/best_team", torch.from_numpy(video).permute(0, 3, 1, 2).unsqueeze(0), step=algo.frames)
    return paths


def _diff(a: dict, b: dict, prefix: str) -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _diff(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}: saved {va!r}, now {vb!r}")
    return out


__all__ = ["RECIPES", "RunConfig", "parse", "recipe_schema", "register_hydra_configs", "run_recipe", "write_plots"]
