"""Thin glue over ``torchrl.record.loggers`` plus the plots recipes write at the end of a run.

Scalars are grouped by prefix (``mainland/...``, ``island/<class>/...``, ``alignment/...``, ``eval/...``) and
logged against the global frame counter (one frame = one team-environment step).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from torchrl.record.loggers import Logger, get_logger

LoggerKind = Literal["csv", "wandb", "tensorboard", "none"]
LOGGERS: tuple[str, ...] = ("csv", "wandb", "tensorboard", "none")


def make_logger(
    kind: LoggerKind,
    run_dir: str | Path,
    exp_name: str,
    *,
    config: Mapping | None = None,
    state_dict: Mapping | None = None,
) -> Logger | None:
    """A TorchRL logger writing under ``run_dir`` (CSV: ``run_dir/<exp_name>/scalars/<name>.csv``).

    Args:
        kind: "csv" (default, no account), "wandb" (works with ``WANDB_MODE=offline``), "tensorboard", "none".
        run_dir: the run's directory.
        exp_name: experiment name (W&B run name).
        config: hyperparameters to log once.
        state_dict: a logger ``state_dict()`` from a checkpoint, to continue the same files / W&B run.
    """
    if kind not in LOGGERS:
        raise ValueError(f"logger must be one of {LOGGERS}, got {kind!r}")
    if kind == "none":
        return None
    kwargs = {}
    if kind == "wandb":
        kwargs = {"project": "daim-torchrl", "save_dir": str(run_dir), "log_env_packages": False}
    logger = get_logger(kind, logger_name=str(run_dir), experiment_name=exp_name, state_dict=state_dict, **kwargs)
    if config is not None and state_dict is None:
        logger.log_hparams(dict(_flatten(config)))
    return logger


def log_metrics(logger: Logger | None, metrics: Mapping[str, float], step: int) -> None:
    """Log every scalar of ``metrics`` at ``step`` (the frame counter)."""
    if logger is None:
        return
    for name, value in metrics.items():
        logger.log_scalar(name, float(value), step=int(step))


def read_scalars(scalar_dir: str | Path) -> dict[str, tuple[list[int], list[float]]]:
    """Read TorchRL CSVLogger scalars (``<name>.csv`` files of ``step,value`` rows, nested by ``/``)."""
    root = Path(scalar_dir)
    out = {}
    for path in sorted(root.rglob("*.csv")):
        name = path.relative_to(root).with_suffix("").as_posix()
        steps, values = [], []
        with path.open() as fh:
            for row in csv.reader(fh):
                if len(row) == 2:
                    steps.append(int(float(row[0])))
                    values.append(float(row[1]))
        out[name] = (steps, values)
    return out


def plot_fitness(
    scalars: Mapping[str, tuple[list[int], list[float]]],
    path: str | Path,
    *,
    title: str,
    names: tuple[str, ...] = ("mainland/best_phi", "mainland/mean_phi"),
) -> Path:
    """Plot the given scalars against frames to a PNG (best and mean phi by default)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name in names:
        if name in scalars:
            steps, values = scalars[name]
            ax.plot(steps, values, label=name)
    ax.set_xlabel("frames (team-environment steps)")
    ax.set_ylabel("team fitness phi")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _flatten(data: Mapping, prefix: str = ""):
    for key, value in data.items():
        if isinstance(value, Mapping):
            yield from _flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value
