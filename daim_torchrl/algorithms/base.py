"""What every algorithm shares: ``step()``, a frame counter, hooks, atomic checkpoints and the run loop."""

from __future__ import annotations

import os
import time
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from tqdm.auto import tqdm

from daim_torchrl.rundir import CHECKPOINT_NAME

CHECKPOINT_VERSION = 1

#: ``run(stop_phi=...)`` counts a best phi within this of ``stop_phi`` as reaching it (phi is a float32 sum of
#: ore values over their total, so a team that refines every ore may read 1 - 6e-8).
PHI_TOLERANCE = 1e-6


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=2)


class StopRequested(Exception):
    """Raised inside :meth:`Algorithm.step` at a generation boundary when ``should_stop()`` is true.

    The algorithm's state is consistent there: a checkpoint taken now resumes the unfinished iteration exactly.
    """


class Algorithm(ABC):
    """Base of every algorithm: ``step()`` runs one iteration and returns its metrics.

    Attributes:
        frames: team-environment steps used so far (the x axis of every learning curve).
        iteration: iterations completed.
        hooks: callables ``hook(algorithm, metrics)`` run after every step (logging, evaluation, checkpoints).
        generation_hooks: ``hook(algorithm, metrics)`` after every mainland generation inside a step (algorithms
            whose iteration is one generation never call them).
        best_phi: the best team fitness seen so far (progress bars, summaries).
        should_stop: polled at every generation boundary; when it returns True the step raises
            :class:`StopRequested` and the state stays checkpointable (budget, Ctrl-C).
        notify: ``notify(message)`` says one line about the run (a recipe sets its log; default a UserWarning).
    """

    kind: str = "algorithm"

    def __init__(self) -> None:
        self.frames = 0
        self.iteration = 0
        self.hooks: list[Callable[[Algorithm, dict], None]] = []
        self.generation_hooks: list[Callable[[Algorithm, dict], None]] = []
        self.should_stop: Callable[[], bool] = _never
        self.best_phi = 0.0
        self.notify: Callable[[str], None] = _warn

    def on_iteration(self, hook: Callable[[Algorithm, dict], None]) -> Callable[[Algorithm, dict], None]:
        """Register ``hook(algorithm, metrics)``, called after every :meth:`step` (usable as a decorator)."""
        self.hooks.append(hook)
        return hook

    def on_generation(self, hook: Callable[[Algorithm, dict], None]) -> Callable[[Algorithm, dict], None]:
        """Register ``hook(algorithm, metrics)``, called after every mainland generation inside a step."""
        self.generation_hooks.append(hook)
        return hook

    @property
    def generation(self) -> int:
        """Mainland generations completed (the iteration count for algorithms without a mainland)."""
        return self.iteration

    # ------------------------------------------------------------------ what a recipe may ask
    # A recipe (``daim_torchrl.recipe``) reads an algorithm only through these, ``config``, ``frames``,
    # ``iteration``, ``best_phi``, the hooks, ``state_dict`` and ``checkpoint_buffers``; new algorithms
    # implement them and nothing else for the recipes' plots, video and checkpoints.

    #: Include replay buffers and episode stores in ``state_dict`` (an exact resume needs them; they are most
    #: of a checkpoint). Algorithms without such stores ignore it.
    checkpoint_buffers: bool = True

    @property
    @abstractmethod
    def env_config(self):
        """The :class:`~daim_torchrl.envs.MiningConfig` of the problem the algorithm runs on."""

    def behavior_spaces(self) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        """Per class id with a non-empty elite archive: its descriptors (n, d) and Phi (n,), for Figure 6.
        Algorithms without behavior spaces return {}."""
        return {}

    @abstractmethod
    def best_team(self):
        """``(pools, team)``: the per-class pools and the best team of the last generation (a one-team
        ``TeamBatch`` whose ids index ``pools``), or None before the first generation (the recipes' video)."""

    def elite_teams(self):
        """``(pools, teams)``: the per-class pools and the final elite teams (``TeamBatch``), or None before the
        first iteration: Table 1's EAV and Figure 6 read them (``daim_torchrl.compare.diversity``). Default: the
        best team alone."""
        return self.best_team()

    @property
    def mid_iteration(self) -> bool:
        """True when a :class:`StopRequested` left the current iteration unfinished (the next step resumes it)."""
        return False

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


def _never() -> bool:
    return False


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
    try:
        with tmp.open("wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk, a kill signal turned exception: the previous checkpoint stays
        tmp.unlink(missing_ok=True)
        raise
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


@dataclass
class RunResult:
    """What :func:`run` did: the metrics of every iteration it ran and why it stopped."""

    history: list[dict[str, float]]
    reason: Literal["max_frames", "max_iterations", "stop_phi", "stopped"]
    """"stopped": ``stop()`` became true (a signal); "stop_phi": the best team reached ``stop_phi``; the others:
    that budget ran out."""


def budget_warning(algorithm: Algorithm, max_frames: int | None) -> str | None:
    """One line when ``max_frames`` ends inside the iteration ``algorithm`` would start now (its lower bound
    ``iteration_frames()``, for algorithms that have one: DA-IM's islands step only at an iteration's end), else
    None."""
    needed = getattr(algorithm, "iteration_frames", None)
    if needed is None or max_frames is None or getattr(algorithm, "mid_iteration", False):
        return None
    first = needed()
    if max_frames - algorithm.frames >= first:
        return None
    return (f"max_frames={max_frames:,} ends inside this iteration, which needs at least {first:,} frames "
            f"({algorithm.config.generations} generations before its islands step): no island will run; give "
            f"max_frames >= {algorithm.frames + first:,} or fewer generations")


def run(
    algorithm: Algorithm,
    *,
    max_frames: int | None = None,
    max_iterations: int | None = None,
    progress: bool = True,
    on_checkpoint: Callable[[], None] | None = None,
    checkpoint_every: int = 0,
    checkpoint_seconds: float | None = None,
    stop: Callable[[], bool] | None = None,
    stop_phi: float | None = None,
    score: Callable[[], float | None] | None = None,
) -> RunResult:
    """Step ``algorithm`` until ``max_frames`` or ``max_iterations`` runs out, ``algorithm.best_phi`` reaches
    ``stop_phi``, or ``stop()`` becomes true.

    Budgets and ``stop`` are checked at every generation boundary: a DA-IM iteration is cut after the
    generation that reaches ``max_frames`` (the next :meth:`Algorithm.step` finishes it).

    Args:
        algorithm: the algorithm.
        max_frames: frame budget.
        max_iterations: iteration budget (total, counting iterations done before a resume).
        progress: a tqdm bar of frames, updated every generation, with best phi and the time left.
        on_checkpoint: writes a checkpoint; called every ``checkpoint_every`` iterations, at the first
            generation boundary ``checkpoint_seconds`` after the last checkpoint, and at the end.
        checkpoint_every: 0 disables periodic checkpoints by iteration.
        checkpoint_seconds: None disables checkpoints by wall time.
        stop: polled at generation boundaries (e.g. a flag set by a signal handler).
        stop_phi: stop at the first generation boundary where the best phi so far is >= this (None: never);
            1.0 stops a run whose best team refines every ore, after which its running max cannot change.
        score: what ``stop_phi`` is compared with instead of the best phi so far (e.g. the latest evaluation of
            the champion on fresh episodes); None from it never stops.
    """
    if max_frames is None and max_iterations is None:
        raise ValueError("run needs max_frames or max_iterations")
    short = budget_warning(algorithm, max_frames)
    if short is not None:
        algorithm.notify(f"warning: {short}")
    history: list[dict[str, float]] = []
    bar = tqdm(total=max_frames, unit="frame", disable=not progress, dynamic_ncols=True)
    last_checkpoint = time.monotonic()

    def frames_spent() -> bool:
        return max_frames is not None and algorithm.frames >= max_frames

    def solved() -> bool:
        if stop_phi is None:
            return False
        value = algorithm.best_phi if score is None else score()
        return value is not None and value >= stop_phi - PHI_TOLERANCE

    def refresh() -> None:
        shown = algorithm.frames if max_frames is None else min(algorithm.frames, max_frames)
        bar.n = shown  # absolute, so a resumed run starts where it was and the percentage never exceeds 100
        bar.set_postfix({"frames": f"{algorithm.frames:,}", "it": algorithm.iteration, "best_phi": f"{algorithm.best_phi:.3f}"},
                        refresh=False)
        bar.refresh()

    def maybe_checkpoint_by_time() -> None:
        nonlocal last_checkpoint
        if on_checkpoint is not None and checkpoint_seconds is not None and time.monotonic() - last_checkpoint >= checkpoint_seconds:
            on_checkpoint()
            last_checkpoint = time.monotonic()

    def at_generation(_algorithm: Algorithm, _metrics: dict) -> None:
        refresh()
        maybe_checkpoint_by_time()

    previous_stop = algorithm.should_stop
    algorithm.should_stop = lambda: frames_spent() or solved() or (stop is not None and stop())
    algorithm.generation_hooks.append(at_generation)
    reason: str
    refresh()
    try:
        while True:
            if stop is not None and stop():
                reason = "stopped"
                break
            if max_iterations is not None and algorithm.iteration >= max_iterations:
                reason = "max_iterations"
                break
            if frames_spent():
                reason = "max_frames"
                break
            if solved():
                reason = "stop_phi"
                break
            try:
                history.append(algorithm.step())
            except StopRequested:
                reason = "stopped" if stop is not None and stop() else "max_frames" if frames_spent() else "stop_phi"
                break
            refresh()
            if on_checkpoint is not None and checkpoint_every and algorithm.iteration % checkpoint_every == 0:
                on_checkpoint()
                last_checkpoint = time.monotonic()
            else:
                maybe_checkpoint_by_time()
    finally:
        algorithm.generation_hooks.remove(at_generation)
        algorithm.should_stop = previous_stop
        bar.close()
    if on_checkpoint is not None:
        on_checkpoint()
    return RunResult(history, reason)  # type: ignore[arg-type]
