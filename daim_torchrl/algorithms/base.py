"""What every algorithm shares: ``step()``, a frame counter, hooks, atomic checkpoints and the run loop."""

from __future__ import annotations

import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_VERSION = 1


def split_seeds(seed: int, names: tuple[str, ...]) -> dict[str, int]:
    """Independent 63-bit seeds per component from one run seed (``numpy.random.SeedSequence.spawn``)."""
    children = np.random.SeedSequence(seed).spawn(len(names))
    return {name: int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)) for name, child in zip(names, children, strict=True)}


class Algorithm(ABC):
    """Base of every algorithm: ``step()`` runs one iteration and returns its metrics.

    Attributes:
        frames: team-environment steps used so far (the x axis of every learning curve).
        iteration: iterations completed.
        hooks: callables ``hook(algorithm, metrics)`` run after every step (logging, evaluation, checkpoints).
    """

    kind: str = "algorithm"

    def __init__(self) -> None:
        self.frames = 0
        self.iteration = 0
        self.hooks: list[Callable[[Algorithm, dict], None]] = []

    def on_iteration(self, hook: Callable[[Algorithm, dict], None]) -> Callable[[Algorithm, dict], None]:
        """Register ``hook(algorithm, metrics)``, called after every :meth:`step` (usable as a decorator)."""
        self.hooks.append(hook)
        return hook

    @abstractmethod
    def _step(self) -> dict[str, float]:
        """One iteration; must add the frames it used to ``self.frames``."""

    def step(self) -> dict[str, float]:
        metrics = self._step()
        self.iteration += 1
        metrics = {**metrics, "frames": float(self.frames), "iteration": float(self.iteration)}
        for hook in self.hooks:
            hook(self, metrics)
        return metrics

    @abstractmethod
    def state_dict(self) -> dict: ...

    @abstractmethod
    def load_state_dict(self, state: dict) -> None: ...


def save_checkpoint(path: str | Path, algorithm: Algorithm, extra: dict | None = None) -> Path:
    """Write ``algorithm.state_dict()`` atomically: to a temporary file, fsync, then rename over ``path``.

    A crash or kill during the write leaves the previous checkpoint intact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "version": CHECKPOINT_VERSION,
        "kind": algorithm.kind,
        "frames": algorithm.frames,
        "iteration": algorithm.iteration,
        "state": algorithm.state_dict(),
        "extra": extra or {},
    }
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with tmp.open("wb") as fh:
        torch.save(payload, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, algorithm: Algorithm) -> dict:
    """Restore ``algorithm`` from ``path`` (a file, or a run directory holding ``checkpoint.pt``).

    Returns:
        the checkpoint's ``extra`` dict (e.g. the logger state).

    Raises:
        FileNotFoundError: no checkpoint there.
        ValueError: the file is corrupt, of another version, or of another algorithm.
    """
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises several types for truncated or foreign files
        raise ValueError(f"checkpoint {path} is corrupt or not a daim-torchrl checkpoint: {err}") from err
    if not isinstance(payload, dict) or payload.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {path} has an incompatible format (expected version {CHECKPOINT_VERSION})")
    if payload.get("kind") != algorithm.kind:
        raise ValueError(f"checkpoint {path} is of algorithm {payload.get('kind')!r}, not {algorithm.kind!r}")
    algorithm.load_state_dict(payload["state"])
    algorithm.frames = payload["frames"]
    algorithm.iteration = payload["iteration"]
    return payload["extra"]


def run(
    algorithm: Algorithm,
    *,
    max_frames: int | None = None,
    max_iterations: int | None = None,
    progress: bool = True,
    on_checkpoint: Callable[[], None] | None = None,
    checkpoint_every: int = 0,
) -> list[dict[str, float]]:
    """Step ``algorithm`` until ``max_frames`` or ``max_iterations`` (whichever comes first).

    Args:
        algorithm: the algorithm.
        max_frames: frame budget (checked after each iteration).
        max_iterations: iteration budget (total, counting iterations done before a resume).
        progress: show a tqdm bar of frames with best phi and the estimated time left.
        on_checkpoint: called every ``checkpoint_every`` iterations and at the end.
        checkpoint_every: 0 disables periodic checkpoints.

    Returns:
        the metrics of every iteration run by this call.
    """
    if max_frames is None and max_iterations is None:
        raise ValueError("run needs max_frames or max_iterations")
    history = []
    total = max_frames if max_frames is not None else None
    bar = tqdm(total=total, initial=algorithm.frames, unit="frame", disable=not progress, dynamic_ncols=True)
    start = time.perf_counter()
    try:
        while True:
            if max_iterations is not None and algorithm.iteration >= max_iterations:
                break
            if max_frames is not None and algorithm.frames >= max_frames:
                break
            before = algorithm.frames
            metrics = algorithm.step()
            history.append(metrics)
            bar.update(algorithm.frames - before)
            best = metrics.get("mainland/best_phi_so_far", metrics.get("mainland/best_phi"))
            postfix = {"it": algorithm.iteration}
            if best is not None:
                postfix["best_phi"] = f"{best:.3f}"
            postfix["s/it"] = f"{(time.perf_counter() - start) / len(history):.2f}"
            bar.set_postfix(postfix)
            if on_checkpoint is not None and checkpoint_every and algorithm.iteration % checkpoint_every == 0:
                on_checkpoint()
    finally:
        bar.close()
    if on_checkpoint is not None:
        on_checkpoint()
    return history
