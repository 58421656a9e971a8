"""Run logging: ``metrics.csv`` plus one TorchRL logger (CSV, TensorBoard or W&B).

:class:`RunLogger` is what a recipe talks to. Every :meth:`RunLogger.log` call is one row: one line of
``<run_dir>/metrics.csv`` (always written, whatever the backend), one scalar per metric in the TorchRL
logger (step = frames, one frame = one team-environment step) and, for W&B, exactly one history row with
"frames" as the only x-axis. :meth:`RunLogger.state_dict` and ``state=`` make a resumed run continue the same
files and the same W&B run, each row present once. :func:`~daim_torchrl.wandb_offline.read_wandb_offline` reads the
offline ``.wandb`` files back without network (plots: :mod:`daim_torchrl.plots`). ``docs/logging.md`` describes the files and the resume behaviour per backend.

Scalars are grouped by prefix (``mainland/...``, ``island/<class>/...``, ``alignment/...``, ``eval/...``).
"""

from __future__ import annotations

import csv
import io
import logging
import math
import netrc
import os
import re
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger, WandbLogger

from daim_torchrl.wandb_offline import read_wandb_offline_run

LoggerKind = Literal["csv", "wandb", "tensorboard", "none"]
LOGGERS: tuple[str, ...] = ("csv", "wandb", "tensorboard", "none")
RowKind = Literal["generation", "iteration", "eval"]
ROW_KINDS: tuple[str, ...] = ("generation", "iteration", "eval")
#: The first columns of ``metrics.csv``; metric names follow, sorted.
FIXED_COLUMNS: tuple[str, ...] = ("kind", "frames", "seed", "iteration", "generation")
METRICS_CSV = "metrics.csv"
WANDB_PROJECT = "daim-torchrl"
#: Keys of the ``wandb=`` mapping, each passed to ``wandb.init`` when not None.
WANDB_KEYS: tuple[str, ...] = ("project", "entity", "group", "name", "tags", "job_type", "mode")

_log = logging.getLogger(__name__)
_said_offline = False


_EVENTS_TIME = re.compile(r"^events\.out\.tfevents\.(\d+)\.")


def wait_past_event_files(log_dir: Path, *, clock=time.time, sleep=time.sleep, limit: float = 2.0) -> None:
    """Return once ``int(clock())`` is past the timestamp of every ``events.out.tfevents.<time>.*`` in ``log_dir``.

    TensorBoard reads a directory's event files in name order, and the name starts with the writer's creation
    time in whole seconds, then host and pid. A resumed writer's file must come after the interrupted run's, or
    its ``purge_step`` START event is read first and the orphaned events after it survive. A file stamped more
    than ``limit`` seconds ahead of the clock (a copied run, a clock set back) is not waited for: a warning says
    that TensorBoard may show its steps twice.
    """
    stamps = [int(m.group(1)) for f in Path(log_dir).glob("events.out.tfevents.*") if (m := _EVENTS_TIME.match(f.name))]
    newest = max(stamps, default=-1)
    if newest - clock() > limit:
        warnings.warn(f"{log_dir}: an events file is stamped {newest - clock():.0f} s ahead of this clock; the resumed "
                      "run's file may sort before it, and TensorBoard may then show the steps after the checkpoint "
                      "twice", stacklevel=2)
        return
    while int(clock()) <= newest:
        sleep(0.05)


class _TensorboardLogger(TensorboardLogger):
    """TorchRL's TensorboardLogger whose SummaryWriter purges events at ``step >= purge_step`` (for resume).

    With ``purge_step`` set, the new events file is created only once its name sorts after every existing one
    (:func:`wait_past_event_files`), so TensorBoard reads the purge after the events it hides.
    """

    def __init__(self, exp_name: str, log_dir: str, *, purge_step: int | None = None) -> None:
        self._purge_step = purge_step
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self):
        from torch.utils.tensorboard import SummaryWriter

        log_dir = os.path.join(self.log_dir, self.exp_name)
        if self._purge_step is not None:
            wait_past_event_files(Path(log_dir))
        return SummaryWriter(log_dir=log_dir, purge_step=self._purge_step)


class RunLogger:
    """One run's logs: ``metrics.csv`` always, plus the TorchRL logger named by ``kind``.

    Args:
        kind: "csv" (TorchRL CSVLogger, ``<run_dir>/<exp_name>/scalars/<metric>.csv``), "tensorboard"
            (``<run_dir>/<exp_name>/events.out.tfevents.*``), "wandb" (``<run_dir>/wandb/``) or "none"
            (``metrics.csv`` only).
        run_dir: the run's own directory (created with its parents when missing; a file there is refused).
        exp_name: the experiment name (CSV / TensorBoard sub-directory; W&B run name when ``wandb`` gives none).
        config: the whole nested run config, logged once as hparams (CSV, TensorBoard) or as the W&B config.
        seed: the run's seed (the ``seed`` column of ``metrics.csv``).
        wandb: W&B settings, keys among :data:`WANDB_KEYS`; a None value is not set. ``project`` defaults to
            "daim-torchrl"; ``mode`` defaults to W&B's own choice, or "offline" when ``WANDB_MODE`` is unset
            and no API key is configured.
        state: a previous :meth:`state_dict` when resuming: files are cut back to what they held when the
            state was taken and the same W&B run continues at the saved step.
    """

    def __init__(
        self,
        kind: LoggerKind,
        run_dir: Path,
        *,
        exp_name: str,
        config: Mapping,
        seed: int,
        wandb: Mapping | None = None,
        state: Mapping | None = None,
    ) -> None:
        if kind not in LOGGERS:
            raise ValueError(f"logger must be one of {LOGGERS}, got {kind!r}")
        run_dir = Path(run_dir)
        if run_dir.exists() and not run_dir.is_dir():
            raise ValueError(f"run_dir {run_dir} is a file, not a directory")
        run_dir.mkdir(parents=True, exist_ok=True)
        unknown = set(wandb or {}) - set(WANDB_KEYS)
        if unknown:
            raise ValueError(f"wandb: unknown keys {sorted(unknown)}, allowed {WANDB_KEYS}")
        self.kind = kind
        self.run_dir = run_dir
        self.exp_name = exp_name
        self.seed = int(seed)
        state = dict(state or {})
        self._metrics = _MetricsCSV(run_dir / METRICS_CSV, state)
        self._csv_lines: dict[str, int] = dict(state.get("csv_lines", {})) if kind == "csv" else {}
        self._tb_step = int(state.get("tb_step", 0)) if kind == "tensorboard" else 0
        self._wandb_step = int(state.get("wandb_step", 0)) if kind == "wandb" else 0
        self._wandb_id: str | None = state.get("wandb_id") if kind == "wandb" else None
        #: The W&B step of each metrics.csv row (media rows take steps of their own); empty for other kinds.
        self._row_steps: list[int] = list(state.get("wandb_row_steps", []))[: self._metrics.rows_written]
        self._closed = False
        self.logger: Logger | None = None
        """The TorchRL logger (None for "none"); its ``experiment`` is the SummaryWriter / wandb run."""
        resuming = bool(state)
        if kind == "csv":
            if resuming:
                _truncate_csv_scalars(run_dir / exp_name / "scalars", self._csv_lines)
            self.logger = CSVLogger(exp_name=exp_name, log_dir=str(run_dir))
        elif kind == "tensorboard":
            self.logger = _TensorboardLogger(exp_name, str(run_dir), purge_step=self._tb_step if resuming else None)
        elif kind == "wandb":
            kept = self._offline_steps_kept() if resuming else -1
            self.logger = self._make_wandb(config, dict(wandb or {}))
            if resuming:
                self._replay_lost_rows(kept)
        if kind in ("csv", "tensorboard") and not resuming:
            self.logger.log_hparams(dict(_flatten(config)))

    def _make_wandb(self, config: Mapping, settings: dict) -> WandbLogger:
        kwargs = {k: v for k, v in settings.items() if v is not None}
        kwargs.setdefault("project", WANDB_PROJECT)
        name = kwargs.pop("name", self.exp_name)
        if kwargs.get("tags") is not None:
            kwargs["tags"] = [str(t) for t in kwargs["tags"]]
        if "mode" not in kwargs and not os.environ.get("WANDB_MODE") and not _wandb_api_key_configured():
            kwargs["mode"] = "offline"
            global _said_offline
            if not _said_offline:
                _said_offline = True
                print("wandb: no WANDB_MODE and no API key configured: logging offline (wandb sync to upload)")
        logger = WandbLogger(
            exp_name=name,
            save_dir=str(self.run_dir),
            id=self._wandb_id,
            log_env_packages=False,
            config=_plain(config),
            resume="allow",
            **kwargs,
        )
        experiment = logger.experiment
        self._wandb_id = experiment.id
        experiment.define_metric("frames")
        experiment.define_metric("*", step_metric="frames")
        return logger

    @property
    def online(self) -> bool:
        """True for a W&B run that syncs as it goes (not offline, not disabled)."""
        if self.kind != "wandb" or self.logger is None:
            return False
        settings = getattr(self.logger.experiment, "settings", None)
        return getattr(settings, "mode", "offline") == "online" and not getattr(self.logger.experiment, "disabled", False)

    @property
    def metrics_csv(self) -> Path:
        """``<run_dir>/metrics.csv``."""
        return self._metrics.path

    def log(
        self, kind: RowKind, metrics: Mapping[str, float], *, frames: int, iteration: int, generation: int
    ) -> None:
        """Log one row: a line of ``metrics.csv``, every metric to the TorchRL logger at step ``frames``.

        Args:
            kind: "generation" (a mainland generation), "iteration" (a learner iteration) or "eval" (the elite
                teams scored on fresh episodes, ``evaluation.ChampionEval``).
            metrics: scalar metrics by name (no name may be one of :data:`FIXED_COLUMNS`).
            frames: the global frame counter (the x-axis everywhere).
            iteration: the algorithm's iteration counter.
            generation: the mainland's generation counter.
        """
        if kind not in ROW_KINDS:
            raise ValueError(f"log: kind must be one of {ROW_KINDS}, got {kind!r}")
        clash = set(metrics) & set(FIXED_COLUMNS)
        if clash:
            raise ValueError(f"log: metric names {sorted(clash)} are fixed columns of {METRICS_CSV}; drop them")
        values = {str(k): float(v) for k, v in metrics.items()}
        frames, iteration, generation = int(frames), int(iteration), int(generation)
        self._metrics.append(
            {"kind": kind, "frames": frames, "seed": self.seed, "iteration": iteration, "generation": generation},
            values,
        )
        if self.kind == "csv":
            for name, value in values.items():
                self.logger.log_scalar(name, value, step=frames)
                self._csv_lines[name] = self._csv_lines.get(name, 0) + 1
        elif self.kind == "tensorboard":
            for name, value in values.items():
                self.logger.log_scalar(name, value, step=frames)
            self._tb_step = max(self._tb_step, frames + 1)
            self.logger.experiment.flush()
        elif self.kind == "wandb":
            self._row_steps.append(self._wandb_step)
            self._wandb_log({**values, "frames": frames, "iteration": iteration, "generation": generation})

    def _offline_steps_kept(self) -> int:
        """The last W&B step the earlier offline segments of this run hold (-1: none, or not offline files)."""
        try:
            history = read_wandb_offline_run(self.run_dir).history
        except FileNotFoundError:
            return -1
        return max((int(h["_step"]) for h in history if "_step" in h), default=-1)

    def _replay_lost_rows(self, kept_offline: int) -> None:
        """Re-log from metrics.csv the rows up to the checkpoint that W&B never received.

        A SIGKILL loses what wandb-core had not written yet (offline: often the whole segment). The server's
        step (online) or the offline files (offline) say what W&B kept; rows after that are logged again at
        their own steps, so the history is continuous and each row is there once.
        """
        experiment = self.logger.experiment
        kept = kept_offline
        if getattr(experiment.settings, "mode", "offline") == "online":
            kept = max(kept, int(getattr(experiment, "step", 0)) - 1)
        for row, step in zip(self._metrics.rows, self._row_steps, strict=False):
            if step <= kept:
                continue
            values = {k: float(v) for k, v in row.items() if k not in FIXED_COLUMNS}
            values.update({k: int(row[k]) for k in ("frames", "iteration", "generation")})
            experiment.log(values, step=step, commit=True)

    def _wandb_log(self, row: dict) -> None:
        """One W&B history row at our own continuous step (committed now, so a kill loses at most this row)."""
        self.logger.experiment.log(row, step=self._wandb_step, commit=True)
        self._wandb_step += 1

    def log_images(self, paths: Sequence[Path], *, frames: int) -> None:
        """Log PNG files as images "plots/<stem>" (W&B: one history row; TensorBoard: add_image; else nothing)."""
        paths = [Path(p) for p in paths if Path(p).suffix.lower() == ".png"]
        if not paths or self.kind in ("csv", "none"):
            return
        if self.kind == "wandb":
            import wandb

            self._wandb_log({**{f"plots/{p.stem}": wandb.Image(str(p)) for p in paths}, "frames": int(frames)})
            return
        import numpy as np
        from PIL import Image

        for p in paths:
            with Image.open(p) as img:
                array = np.asarray(img.convert("RGB"))
            self.logger.experiment.add_image(f"plots/{p.stem}", array, global_step=int(frames), dataformats="HWC")
        self._tb_step = max(self._tb_step, int(frames) + 1)
        self.logger.experiment.flush()

    def log_video(self, name: str, video, *, frames: int, fps: int = 8) -> None:
        """Log a (T, H, W, 3) uint8 video under ``name`` (W&B: wandb.Video GIF; TensorBoard: add_video; else nothing).

        TensorBoard's add_video needs ``moviepy.editor`` (moviepy < 2); without it a warning says so and the
        video is skipped.
        """
        if self.kind in ("csv", "none"):
            return
        import numpy as np

        video = np.asarray(video)
        if video.ndim != 4 or video.shape[-1] != 3 or video.dtype != np.uint8:
            raise ValueError(f"log_video: video must be (T, H, W, 3) uint8, got {video.shape} {video.dtype}")
        tchw = np.ascontiguousarray(video.transpose(0, 3, 1, 2))
        if self.kind == "wandb":
            import wandb

            self._wandb_log({name: wandb.Video(tchw, fps=fps, format="gif"), "frames": int(frames)})
            return
        try:
            from moviepy import editor  # noqa: F401  (what torch.utils.tensorboard.summary.make_video imports)
        except ImportError:
            warnings.warn("TensorBoard video needs moviepy<2 (moviepy.editor); video not logged", stacklevel=2)
            return
        import torch

        self.logger.log_video(name, torch.from_numpy(tchw).unsqueeze(0), step=int(frames), fps=fps)
        self._tb_step = max(self._tb_step, int(frames) + 1)
        self.logger.experiment.flush()

    def log_artifact(self, path: Path, *, name: str, kind: str = "checkpoint") -> None:
        """Log a file as a W&B artifact ``name`` of type ``kind`` (offline too); other backends: nothing."""
        if self.kind != "wandb":
            return
        import wandb

        artifact = wandb.Artifact(name, type=kind)
        artifact.add_file(str(path))
        self.logger.experiment.log_artifact(artifact)

    def state_dict(self) -> dict:
        """Everything :class:`RunLogger` needs (as ``state=``) to continue these logs exactly."""
        return {
            "kind": self.kind,
            "metrics_rows": self._metrics.rows_written,
            "metrics_columns": list(self._metrics.metric_names),
            "csv_lines": dict(self._csv_lines),
            "tb_step": self._tb_step,
            "wandb_id": self._wandb_id,
            "wandb_step": self._wandb_step,
            "wandb_row_steps": list(self._row_steps),
        }

    def close(self) -> None:
        """Flush and close every file; ``wandb.finish()`` for W&B. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._metrics.close()
        if self.kind == "csv":
            for fd in self.logger.experiment.files.values():
                fd.close()
            self.logger.experiment.files.clear()
        elif self.kind == "wandb":
            import wandb

            self.logger.close()  # wandb.finish()
            # finish() can return before wandb-core has written the offline .wandb file (seen with a fresh
            # WANDB_CONFIG_DIR); tearing the service down waits for it, so the files are complete on return
            wandb.teardown()
        elif self.logger is not None:
            self.logger.close()

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _MetricsCSV:
    """``metrics.csv``: fixed columns then every metric name seen (sorted); flushed after every row."""

    def __init__(self, path: Path, state: Mapping) -> None:
        self.path = path
        self.rows: list[dict[str, str]] = []
        self.metric_names: list[str] = []
        if state and path.is_file():
            keep = int(state.get("metrics_rows", 0))
            with path.open(newline="") as f:
                rows = list(csv.DictReader(f))[:keep]
            # only the values a row holds: a column seen only in dropped rows must not come back
            self.rows = [{k: v for k, v in r.items() if k is not None and v not in ("", None)} for r in rows]
            seen = {k for r in self.rows for k in r if k not in FIXED_COLUMNS}
            self.metric_names = sorted(seen | set(state.get("metrics_columns", ())))
        self._file: io.TextIOWrapper | None = None
        self._rewrite()

    @property
    def rows_written(self) -> int:
        return len(self.rows)

    def _columns(self) -> list[str]:
        return [*FIXED_COLUMNS, *self.metric_names]

    def _rewrite(self) -> None:
        """Write header and all rows to a temporary file, replace the file with it, reopen for appending."""
        if self._file is not None:
            self._file.close()
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self._columns(), restval="")
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, self.path)
        self._file = self.path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=self._columns(), restval="")

    def append(self, fixed: dict[str, Any], values: dict[str, float]) -> None:
        row = {k: str(v) for k, v in fixed.items()} | {k: _fmt(v) for k, v in values.items()}
        self.rows.append(row)
        new = set(values) - set(self.metric_names)
        if new:
            self.metric_names = sorted({*self.metric_names, *new})
            self._rewrite()
        else:
            self._writer.writerow(row)
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """The rows of a run's ``metrics.csv`` (as :class:`RunLogger` writes it): dicts of floats, empty cells left
    out, ``kind`` kept as a string. A missing file gives no rows."""
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        rows = []
        for raw in csv.DictReader(fh):
            row: dict[str, Any] = {"kind": raw.pop("kind", "")}
            row.update({k: float(v) for k, v in raw.items() if v not in ("", None)})
            rows.append(row)
        return rows


def _fmt(value: float) -> str:
    """A float as the shortest string that reads back exactly ("nan", "inf" for the non-finite)."""
    return repr(value) if math.isfinite(value) else str(value)


def _truncate_lines(path: Path, keep: int) -> None:
    """Keep the first ``keep`` complete lines of ``path``; delete it when ``keep`` is 0."""
    if keep <= 0:
        path.unlink(missing_ok=True)
        return
    data = path.read_bytes()
    lines = data.splitlines(keepends=True)
    path.write_bytes(b"".join(line for line in lines[:keep] if line.endswith(b"\n")))


def _truncate_csv_scalars(scalars_dir: Path, lines: Mapping[str, int]) -> None:
    """Cut each TorchRL CSV scalar file back to its saved line count; files unknown to the state go."""
    if not scalars_dir.is_dir():
        return
    for path in scalars_dir.rglob("*.csv"):
        name = path.relative_to(scalars_dir).with_suffix("").as_posix()
        _truncate_lines(path, int(lines.get(name, 0)))


def _wandb_api_key_configured() -> bool:
    """True when W&B could authenticate without a prompt: WANDB_API_KEY, an identity token or a netrc entry."""
    if os.environ.get("WANDB_API_KEY") or os.environ.get("WANDB_IDENTITY_TOKEN_FILE"):
        return True
    host = re.sub(r"^https?://", "", os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai")).split("/")[0]
    host = host.split(":")[0]
    path = os.environ.get("NETRC") or os.path.expanduser("~/.netrc")
    try:
        return netrc.netrc(path).authenticators(host) is not None
    except (OSError, netrc.NetrcParseError):
        return False


def _plain(data: Any) -> Any:
    """``data`` as JSON-like values (dicts, lists, numbers, strings, None) for the W&B config."""
    if isinstance(data, Mapping):
        return {str(k): _plain(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_plain(v) for v in data]
    if data is None or isinstance(data, bool | int | float | str):
        return data
    return str(data)


def _flatten(data: Mapping, prefix: str = ""):
    for key, value in data.items():
        if isinstance(value, Mapping):
            yield from _flatten(value, f"{prefix}{key}.")
        elif isinstance(value, bool | int | float | str):
            yield f"{prefix}{key}", value
        else:  # None, tuples, lists: TensorBoard's hparams only take scalars and strings
            yield f"{prefix}{key}", str(value)
