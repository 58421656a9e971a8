"""Who runs DA-IM's line 11 (every island's Algorithm 4 step): the islands runner that ``DAIM`` is given.

A runner has one interface, whichever way it runs the islands::

    handle = runner.submit(islands, context, uids)   # start every island's step on the elite teams of ``context``
    out = runner.gather(handle)                      # per island (metrics, seconds, frames), in ``islands``' order
    runner.metrics()                                 # what it measured about itself (``time/...``, ``distributed/...``)

:class:`LocalIslands` steps the islands one after the other in this process, :class:`BatchedIslands` evaluates every
island's ES candidates in one env call per ES step (``DAIMConfig.island_batching``), and
:class:`~daim_torchrl.algorithms.daim_ray.RayIslands` sends each island's step to its Ray actor (``backend=ray``);
the local runners do the work in :meth:`submit`, the Ray runner in the actors between the two calls.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from daim_torchrl.island import EliteContext, Island, run_searches


@dataclass
class IslandsBegun:
    """Line 11 as submitted to a runner, until its :meth:`gather`: the islands stepped, the runner's handle and the
    ``time.perf_counter()`` at the submission."""

    islands: list
    handle: object
    clock: float


@dataclass
class IslandOutcome:
    """One island's line 11, once gathered: its class, its step's metrics (``Island.step``), the wall-clock
    seconds and the frames it took."""

    class_index: int
    metrics: dict
    seconds: float
    frames: int

    def as_saved(self) -> tuple[int, tuple[dict, float, int]]:
        """The plain form a checkpoint keeps (no class of this package in it)."""
        return self.class_index, (self.metrics, self.seconds, self.frames)

    @classmethod
    def from_saved(cls, saved) -> IslandOutcome:
        class_index, (metrics, seconds, frames) = saved
        return cls(class_index, metrics, seconds, frames)


class LocalIslands:
    """Line 11 in this process, one island after the other (:meth:`Island.step`)."""

    def __init__(self) -> None:
        self._metrics: dict[str, float] = {}

    def submit(self, islands: list[Island], context: EliteContext, uids: torch.Tensor) -> list[tuple[dict, float, int]]:
        """Step ``islands`` (``uids``: (n, 2) their products' reserved uids); per island (metrics, seconds, frames)."""
        out = []
        for island, product_uids in zip(islands, uids, strict=True):
            clock, before = time.perf_counter(), island.frames
            metrics = island.step(context, product_uids)
            out.append((metrics, time.perf_counter() - clock, island.frames - before))
        return out

    def gather(self, handle: list[tuple[dict, float, int]]) -> list[tuple[dict, float, int]]:
        return handle

    def metrics(self) -> dict[str, float]:
        return dict(self._metrics)


class BatchedIslands(LocalIslands):
    """Line 11 with every island's ES candidates in one ``evaluate_teams`` call of ``env`` per ES step
    (:func:`~daim_torchrl.island.run_searches`); the islands' own phases stay one after the other, and
    ``time/islands/es`` is the shared search.

    Args:
        env: the candidates' env, one row per candidate of every island (Z x classes), on the mainland's map.
    """

    def __init__(self, env) -> None:
        super().__init__()
        self.env = env
        self._workspace: dict = {}

    def submit(self, islands: list[Island], context: EliteContext, uids: torch.Tensor) -> list[tuple[dict, float, int]]:
        begun = []
        for island, product_uids in zip(islands, uids, strict=True):
            clock, before = time.perf_counter(), island.frames
            begun.append((island.begin_step(context, product_uids), time.perf_counter() - clock, before))
        clock = time.perf_counter()
        run_searches([state.search for state, _, _ in begun if state.search is not None], self.env,
                     workspace=self._workspace)
        self._metrics["time/islands/es"] = time.perf_counter() - clock
        out = []
        for island, (state, seconds, before) in zip(islands, begun, strict=True):
            clock = time.perf_counter()
            metrics = island.finish_step(state)
            out.append((metrics, seconds + time.perf_counter() - clock, island.frames - before))
        return out


__all__ = ["BatchedIslands", "IslandOutcome", "IslandsBegun", "LocalIslands"]
