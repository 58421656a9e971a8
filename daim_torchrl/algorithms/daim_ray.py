"""DA-IM's islands in Ray actors, stepping at once (Algorithm 2 line 9, "do in parallel").

:meth:`RayIslands.attach` hands line 11 of a :class:`~daim_torchrl.algorithms.daim.DAIM` to Ray: every island lives
in an :class:`IslandWorker` actor and all of them step concurrently; the driver keeps the mainland, R_i, the
alignment and the lineage, and reads the islands through :class:`RemoteIsland` stand-ins. The same seed gives the
same metrics as the islands stepping in this process (``tests/algorithms/test_daim_ray.py``).

What moves, per island and iteration (the tensors' bytes, ``distributed/bytes_sent`` and ``distributed/bytes_received``):

* to the actor: the mainland's new rows of R_i and episodes of class i (experience), the elite teams' policies
  (parameters), the line-12 archive additions, theta^pg's learner state and R_i's sampler generator (the driver
  trains theta^pg under ``learners_team``), the product uids reserved by the driver;
* back: the step's metrics and frames, theta^pg's learner state and R_i's generator, the products (2 policies,
  Phi, uids) and their lineage rows; the elite archive when the driver reads it (line 14's draw, the EAV).

Fault tolerance (``ray_actors.ActorGroup``): the driver holds each island's state at the last checkpoint and every
message sent since. An actor that dies is replaced, restored from that state, sent the messages again, and the
lost call is repeated, with a warning: the run goes on with the results it would have had.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import torch

from daim_torchrl.archives import Weighting, draw_by_phi
from daim_torchrl.buffers import (
    EpisodeStore,
    ReplayConfig,
    buffer_state_dict,
    load_buffer_state_dict,
    make_buffer,
)
from daim_torchrl.config import ConfigError
from daim_torchrl.envs import MiningConfig
from daim_torchrl.island import PRODUCT_FIELDS, EliteContext, Island, IslandConfig, compact_teams
from daim_torchrl.lineage import Lineage
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.ray_actors import ActorGroup, last_rows, skip_rows
from daim_torchrl.teams import TeamBatch


@dataclass(frozen=True)
class IslandSpec:
    """What an actor needs to build an island of the run (everything else comes in its state)."""

    island: IslandConfig
    actor: ActorConfig
    env: MiningConfig
    replay: ReplayConfig
    num_classes: int
    device: str
    threads: int = 1


class IslandWorker:
    """A Ray actor's body: islands of one run (one, or several when the cluster has fewer CPUs than islands),
    each with its copies of R_i and of class i's episodes. Every method takes the island's class first."""

    def __init__(self, spec: IslandSpec, states: dict[int, dict]) -> None:
        torch.set_num_threads(spec.threads)
        self.spec = spec
        self.islands: dict[int, Island] = {}
        for class_index, state in states.items():
            self.load(class_index, state)

    def ready(self) -> bool:
        """True once built (the driver waits for it at start-up)."""
        return True

    def load(self, class_index: int, state: dict) -> None:
        """(Re)build island ``class_index`` from :meth:`snapshot`'s state."""
        spec = self.spec
        replay = make_buffer(spec.replay.capacity, spec.replay.batch_size, spec.device, 0)
        episodes = EpisodeStore(spec.num_classes, spec.replay, device=spec.device)
        island = Island(class_index, spec.island, actor=spec.actor, env_config=spec.env, replay=replay, episodes=episodes,
                        lineage=Lineage(spec.device), device=spec.device)
        island.load_state_dict(state["island"])
        load_buffer_state_dict(replay, state["replay"])
        load_buffer_state_dict(episodes[class_index], state["episodes"])
        island.es_env.set_layout(state["layout"])
        self.islands[class_index] = island

    def snapshot(self, class_index: int) -> dict:
        """The island's whole state: its ``state_dict``, R_i, its class's episodes and its env's map."""
        island = self.islands[class_index]
        return {"island": island.state_dict(), "replay": buffer_state_dict(island.replay),
                "episodes": buffer_state_dict(island.episode_store[class_index]), "layout": island.es_env.layout}

    def step(self, class_index: int, request: dict) -> dict:
        """New experience and the driver's learner state in, one :meth:`Island.step`, its results out."""
        island = self.islands[class_index]
        self._receive(island, request)
        clock, before = time.perf_counter(), island.frames
        lineage = island.lineage
        start = len(lineage)
        metrics = island.step(expand_context(request["context"], self.spec.actor, self.spec.device), request["product_uids"])
        return {
            "metrics": metrics, "seconds": time.perf_counter() - clock, "frames": island.frames - before,
            "total_frames": island.frames, "iterations": island.iterations,
            "learner": island.learner.state_dict(), "replay_rng": island.replay._rng.get_state(),
            "lineage": lineage.rows(start), **{name: getattr(island, name, None) for name in PRODUCT_FIELDS},
        }

    def receive(self, class_index: int, request: dict) -> None:
        """Experience and archive additions only (an island that does not step this iteration)."""
        self._receive(self.islands[class_index], request)

    def _receive(self, island: Island, request: dict) -> None:
        store = island.episode_store[island.class_index]
        for buffer, name in ((island.replay, "replay"), (store, "episode")):
            skip_rows(buffer, request.get(f"{name}_skip", 0))
            for rows in request[f"{name}_rows"]:
                buffer.extend(rows)
        for args, kwargs in request["additions"]:
            island.add_policies(*args, **kwargs)
        if request.get("learner") is not None:
            island.learner.load_state_dict(request["learner"])
        if request.get("replay_rng") is not None:
            island.replay._rng.set_state(request["replay_rng"])

    def elite(self, class_index: int, full: bool) -> dict:
        """The elite archive's Phi and uids (and, if ``full``, its parameter vectors and descriptors)."""
        archive = self.islands[class_index].elite
        out = {"phi": archive.phi.clone(), "uids": archive.uids.clone()}
        if full:
            out["flat"], out["descriptors"] = archive.flat.clone(), archive.descriptors.clone()
        return out

    def rows(self, class_index: int, indices: torch.Tensor) -> torch.Tensor:
        """(n, P) parameter vectors of elite entries ``indices``."""
        return self.islands[class_index].elite.flat[indices].clone()


class EliteView:
    """The elite archive A^E of a :class:`RemoteIsland`, as :class:`~daim_torchrl.alignment.EliteSource`: Phi
    and uids fetched once per change, parameter vectors only as drawn (or all, for ``flat``)."""

    def __init__(self, island: RemoteIsland) -> None:
        self._island = island
        self._data: dict | None = None

    def invalidate(self) -> None:
        self._data = None

    def _get(self, full: bool = False) -> dict:
        if self._data is None or (full and "flat" not in self._data):
            self._data = self._island.runner.call(self._island, "elite", full=full)
        return self._data

    @property
    def device(self) -> torch.device:
        return self._island.device

    def __len__(self) -> int:
        return int(self._get()["phi"].numel())

    @property
    def phi(self) -> torch.Tensor:
        return self._get()["phi"]

    @property
    def uids(self) -> torch.Tensor:
        return self._get()["uids"]

    @property
    def flat(self) -> torch.Tensor:
        return self._get(full=True)["flat"]

    @property
    def descriptors(self) -> torch.Tensor:
        return self._get(full=True)["descriptors"]

    def sample(
        self, n: int, generator: torch.Generator | None = None, *, weighting: str | Weighting = "proportional"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`EliteArchive.sample` (the same draw, here), the drawn vectors fetched."""
        if len(self) == 0:
            raise ValueError("EliteArchive.sample: the archive is empty; add policies first (Algorithm 2 line 12)")
        indices = draw_by_phi(self.phi, n, generator, weighting)
        data = self._get()
        if "flat" in data:
            return indices, data["flat"][indices]
        unique, inverse = torch.unique(indices, return_inverse=True)  # draws repeat: fetch each entry once
        return indices, self._island.runner.call(self._island, "rows", unique)[inverse]


class RemoteIsland:
    """Stands in for an :class:`Island` that lives in an actor: what DA-IM reads of it, from the step's reply or
    the actor; line-12 additions are sent with the next message. Anything else (``behavior``, ``novelty``, ...)
    is read from :attr:`local` after the actor's state is copied into it (:meth:`RayIslands.sync`)."""

    def __init__(self, runner: RayIslands, local: Island) -> None:
        self.runner, self.local = runner, local
        self.class_index, self.config, self.actor, self.device = local.class_index, local.config, local.actor, local.device
        self.learner = local.learner  # the driver's copy: trained here by the learners' team, synced per step
        self.frames, self.iterations, self.ddpg_uid = local.frames, local.iterations, local.ddpg_uid
        for name in PRODUCT_FIELDS:
            setattr(self, name, None)
        self.elite = EliteView(self)
        self.pending_replay: list = []
        self.pending_episodes: list = []
        self.pending_additions: list = []

    @property
    def reward_fn(self):
        return self.local.reward_fn

    def shaped_reward(self, batch):
        return self.local.shaped_reward(batch)

    def add_policies(self, *args, **kwargs) -> None:
        """Algorithm 2 line 12 (:meth:`Island.add_policies`), sent with the next message."""
        self.pending_additions.append((args, kwargs))
        self.elite.invalidate()

    def take_pending(self) -> dict:
        """The next message's experience and additions. Rows a cyclic buffer would overwrite before anyone reads
        them stay here: of ``n`` rows for a buffer of capacity ``C``, the last ``C`` go, with the count skipped
        (the actor moves its write cursor by it: the same rows at the same positions)."""
        replay = self.runner.spec.replay
        replay_rows, replay_skip = last_rows(self.pending_replay, replay.capacity)
        episode_rows, episode_skip = last_rows(self.pending_episodes, replay.episode_capacity)
        request = {"replay_rows": replay_rows, "replay_skip": replay_skip, "episode_rows": episode_rows,
                   "episode_skip": episode_skip, "additions": self.pending_additions}
        self.pending_replay, self.pending_episodes, self.pending_additions = [], [], []
        return request

    def state_dict(self) -> dict:
        self.runner.sync(self)
        return self.local.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.local.load_state_dict(state)
        self.frames, self.iterations, self.ddpg_uid = self.local.frames, self.local.iterations, self.local.ddpg_uid
        self.runner.restart_all = True  # rebuilt from the driver's state before the next message

    def __getattr__(self, name: str):
        if name.startswith("__") or name in ("runner", "local"):
            raise AttributeError(name)
        self.runner.sync(self)
        return getattr(self.local, name)


class RayIslands(ActorGroup):
    """Line 11 of a DA-IM run in Ray actors (:meth:`attach`); ``DAIM.islands_runner``. The actors, restarts and
    bytes are :class:`~daim_torchrl.ray_actors.ActorGroup`'s, one member per island (its class).

    Args:
        daim: the run, built (and resumed from its checkpoint, if any).
        address: a Ray cluster to join ("host:port"); "" starts a local one of this machine's CPUs on loopback
            (or uses the one this process already runs).
        threads: torch threads per actor.
        notify: also called with each warning's text (the recipe's run log).

    Raises:
        ConfigError: Ray missing (naming the extra), an address that does not answer, or ``island_batching``
            (which evaluates every island in one env: one process).
    """

    def __init__(self, daim, *, address: str = "", threads: int = 1, notify=None) -> None:
        self.check(daim.config)
        self.daim = daim
        islands = list(daim.islands)
        self.spec = IslandSpec(daim.config.island, islands[0].actor, daim.env.config, daim.config.replay,
                               len(islands), str(daim.config.device), threads)
        self.proxies = [RemoteIsland(self, island) for island in islands]
        self._by_cls = {p.class_index: p for p in self.proxies}
        super().__init__(IslandWorker, self.spec, [p.class_index for p in self.proxies], self._local_state, what="island",
                         address=address, device=str(daim.config.device), notify=notify)
        daim.buffers.listeners.append(lambda rows: self._queue("pending_replay", rows))
        daim.episodes.listeners.append(lambda rows: self._queue("pending_episodes", rows))

    @staticmethod
    def check(config) -> None:
        """Raise :class:`ConfigError` if DA-IM ``config`` cannot run under Ray (``island_batching``)."""
        if config.island_batching:
            raise ConfigError("backend", "backend=ray runs every island in its own actor; island_batching=true "
                              "evaluates them in one env of this process: set island_batching=false")

    @classmethod
    def attach(cls, daim, **kwargs) -> RayIslands:
        """Run ``daim``'s islands in Ray actors from now on (call after loading a checkpoint)."""
        runner = cls(daim, **kwargs)
        daim.islands = runner.proxies
        daim.islands_runner = runner
        return runner

    def _queue(self, field: str, rows_per_class: list) -> None:
        for proxy in self.proxies:
            rows = rows_per_class[proxy.class_index]
            if rows.batch_size[0]:
                getattr(proxy, field).append(rows)

    def _local_state(self, class_index: int) -> dict:
        """The driver's state of island ``class_index`` (a (re)start); its pending rows are in the driver's buffers, so
        they are dropped from the next message."""
        proxy = self._by_cls[class_index]
        proxy.pending_replay, proxy.pending_episodes = [], []
        local = proxy.local
        return {"island": local.state_dict(), "replay": buffer_state_dict(self.daim.buffers[class_index]),
                "episodes": buffer_state_dict(self.daim.episodes[class_index]), "layout": local.es_env.layout}

    def call(self, proxy: RemoteIsland, method: str, *args, full: bool = False):
        """A message that reads the island: ``elite`` (after the pending additions, sent as a logged
        ``receive``) or ``rows``."""
        if method == "elite":
            self._flush(proxy)
            args = (full,)
        return self.reply(proxy.class_index, self.request(proxy.class_index, method, *args, log=False))

    def _flush(self, proxy: RemoteIsland) -> None:
        if self.restart_all:  # before taking the pending rows: a start copies the driver's buffers, rows included
            self.start()
        request = proxy.take_pending()
        if request["replay_rows"] or request["episode_rows"] or request["additions"]:
            self.send(proxy.class_index, "receive", request)

    def sync(self, proxy: RemoteIsland) -> None:
        """Copy the actor's island into :attr:`RemoteIsland.local` (a checkpoint, or an attribute only the
        actor has); the copy is the state a restart starts from."""
        self._flush(proxy)
        state = self.snapshot(proxy.class_index)
        proxy.local.load_state_dict(state["island"])
        proxy.elite.invalidate()

    # ------------------------------------------------------------------ line 11
    def submit(self, islands: list[RemoteIsland], context: EliteContext, uids: torch.Tensor) -> list:
        """Send every island of ``islands`` its step (``uids``: (n, 2) reserved product uids) and return at once;
        :meth:`gather` waits for them."""
        if self.restart_all:
            self.start()
        context = compact_context(context)
        submitted = []
        for proxy, product_uids in zip(islands, uids, strict=True):
            request = proxy.take_pending()
            # Copies: a logged message is sent again after a restart, with the values it had when first sent.
            request.update(context=context, product_uids=product_uids,
                           learner=copy.deepcopy(proxy.learner.state_dict()),
                           replay_rng=self.daim.buffers[proxy.class_index]._rng.get_state())
            submitted.append((proxy, self.request(proxy.class_index, "step", request, log=True)))
        return submitted

    def gather(self, submitted: list) -> list[tuple]:
        """The replies of :meth:`submit`'s steps applied to the driver; per island (metrics, seconds, frames)."""
        out = []
        for proxy, message in submitted:
            reply = self.reply(proxy.class_index, message)
            proxy.learner.load_state_dict(reply["learner"])
            self.daim.buffers[proxy.class_index]._rng.set_state(reply["replay_rng"])
            self.daim.lineage.append(reply["lineage"])
            proxy.frames, proxy.iterations = reply["total_frames"], reply["iterations"]
            for name in PRODUCT_FIELDS:
                setattr(proxy, name, reply[name])
            proxy.elite.invalidate()
            out.append((reply["metrics"], reply["seconds"], reply["frames"]))
        return out


def compact_context(context: EliteContext) -> dict:
    """``context`` as a message: per class the parameter vectors its teams use (in pool order, so the islands' own
    compaction, :meth:`Island._candidate_teams`, gives the same pools) and the teams' ids into them."""
    teams, pools = compact_teams(context.teams, context.pools)
    return {"classes": teams.classes.clone(), "policy_ids": teams.policy_ids, "flats": [pool.flat for pool in pools],
            "generation": context.generation}


def expand_context(message: dict, actor: ActorConfig, device) -> EliteContext:
    """The :class:`EliteContext` of :func:`compact_context`'s message."""
    pools = []
    for flat in message["flats"]:
        pool = PolicyPool(actor, max(1, flat.shape[0]), device=device)
        if flat.shape[0]:
            pool.add(flat.to(device))
        pools.append(pool)
    return EliteContext(TeamBatch(message["classes"], message["policy_ids"]), pools, message["generation"])


__all__ = ["EliteView", "IslandSpec", "IslandWorker", "RayIslands", "RemoteIsland", "compact_context", "expand_context"]
