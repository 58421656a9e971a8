"""Parts of a run held by Ray actors, with the driver's copy of their state for restarts.

:class:`ActorGroup` places a run's members (DA-IM's islands, ``algorithms.daim_ray``; the baselines' learners,
``algorithms.learners_ray``) on Ray actors, member ``m`` on actor ``m % actors``, one CPU each, fewer actors than
members when the cluster has fewer CPUs (a warning). It keeps each member's state as of the last
:meth:`ActorGroup.start` or :meth:`ActorGroup.snapshot` and every changing message sent since; an actor that dies
is rebuilt from those states, sent the messages again, and the lost call is repeated, with a warning: the run goes
on with the results it would have had. Bytes are counted per direction and method (``distributed/bytes_*``).
"""

from __future__ import annotations

import os
import warnings
from collections import Counter
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase

from daim_torchrl.ray_cluster import connect, require_ray


def nbytes(obj: Any) -> int:
    """Bytes of the tensors in ``obj`` (nested dicts, lists, tuples, TensorDicts): the payload Ray moves, without
    the few bytes of the containers' own pickles."""
    if isinstance(obj, torch.Tensor):
        return obj.element_size() * obj.numel()
    if isinstance(obj, TensorDictBase):
        return sum(nbytes(v) for v in obj.values(True, True))
    if isinstance(obj, dict):
        return sum(nbytes(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return sum(nbytes(v) for v in obj)
    return 0


def last_rows(chunks: list, capacity: int) -> tuple[list, int]:
    """The last ``capacity`` rows of ``chunks`` (TensorDicts, rows along dim 0) and how many came before them."""
    total = sum(chunk.batch_size[0] for chunk in chunks)
    skip = max(0, total - capacity)
    kept, drop = [], skip
    for chunk in chunks:
        n = chunk.batch_size[0]
        if drop >= n:
            drop -= n
            continue
        kept.append(chunk[drop:] if drop else chunk)
        drop = 0
    return kept, skip


def skip_rows(buffer, n: int) -> None:
    """Move ``buffer``'s round-robin write cursor by ``n`` rows, as writing ``n`` rows that later writes overwrite."""
    if n:
        writer = buffer._writer
        state = writer.state_dict()
        writer.load_state_dict({**state, "_cursor": (state["_cursor"] + n) % buffer.storage.max_size,
                                "_write_count": state["_write_count"] + n})


@dataclass
class Message:
    """A call sent to an actor: its method, arguments and the reference to its reply."""

    method: str
    args: tuple
    ref: Any


class ActorGroup:
    """Members ``keys`` of a run on Ray actors built as ``body(spec, {member: state})``; every actor method takes
    the member's key first.

    Args:
        body: the actors' class (plain Python; wrapped with ``ray.remote`` here).
        spec: what ``body`` needs besides the members' states.
        keys: the members' keys.
        state_of: ``key -> state``: the driver's own state of a member (a new run, a resume, a restart of all).
        what: the members' name in warnings ("island", "learner").
        address: a Ray cluster to join ("host:port"); "" starts a local one of this machine's CPUs on loopback.
        device: where the members compute ("cuda" shares the GPU between the actors).
        notify: also called with each warning's text (the recipe's run log).
    """

    def __init__(self, body: type, spec: Any, keys: list, state_of, *, what: str, address: str = "",
                 device: str = "cpu", notify=None) -> None:
        self.ray = require_ray()
        self.spec, self.keys, self.state_of, self.what, self.notify = spec, list(keys), state_of, what, notify
        n = len(self.keys)
        cpus = connect(address, min(n, os.cpu_count() or 1))
        if cpus < n:
            self.warn(f"{n} {what}s on a Ray cluster of {cpus} CPUs: {cpus} actors, {what}s {{k, k + {cpus}, ...}} "
                      "share actor k and run one after the other")
        self.num_workers = min(n, cpus)
        self.worker_of = {key: k % self.num_workers for k, key in enumerate(self.keys)}
        options = {"num_cpus": 1, "max_concurrency": 1}
        if torch.device(device).type == "cuda":
            options["num_gpus"] = 1.0 / self.num_workers
        self._actor_class = self.ray.remote(**options)(body)
        self.workers: list = [None] * self.num_workers
        #: Per member: its state when the driver last copied it, and the changing messages sent since.
        self.snapshots: dict = {}
        self.logs: dict = {}
        #: Per member: sent messages whose replies nobody has read yet; read before the member's next reply.
        self.unchecked: dict = {}
        self.restart_all = True
        self.bytes_sent = self.bytes_received = 0
        #: Bytes per direction and method over the run ("sent/step", "received/elite", ...).
        self.bytes_by: Counter = Counter()
        self.restarts = 0

    def warn(self, message: str) -> None:
        warnings.warn(message, stacklevel=3)
        if self.notify is not None:
            self.notify(f"warning: {message}")

    def start(self) -> None:
        """(Re)start every actor from the driver's own state of every member (new run, resume, load_state_dict)."""
        self.close()
        for key in self.keys:
            self.snapshots[key], self.logs[key], self.unchecked[key] = self.state_of(key), [], []
        for k in range(self.num_workers):
            self._spawn(k)
        self.ray.get([worker.ready.remote() for worker in self.workers])  # processes started, members built
        self.restart_all = False

    def _spawn(self, k: int) -> None:
        states = {key: self.snapshots[key] for key, w in self.worker_of.items() if w == k}
        self.bytes_sent += nbytes(states)
        self.workers[k] = self._actor_class.remote(self.spec, states)

    def _recover(self, k: int, err: Exception) -> None:
        """Replace dead actor ``k``: its members from their snapshots, then every message logged since, sent again
        in order (their new replies replace the lost ones)."""
        self.restarts += 1
        members = [key for key, w in self.worker_of.items() if w == k]
        self.warn(f"{self.what} actor {k} died ({type(err).__name__}); restarted from the driver's last state of "
                  f"{self.what}s {members}, with the {sum(len(self.logs[m]) for m in members)} messages since sent again")
        self._spawn(k)
        worker = self.workers[k]
        for key in members:
            for message in self.logs[key]:
                self.bytes_sent += nbytes(message.args)
                message.ref = getattr(worker, message.method).remote(key, *message.args)

    def request(self, key, method: str, *args, log: bool) -> Message:
        """Send ``method(key, *args)`` to the member's actor and return at once; ``log``: it changes the member
        (a restart sends it again)."""
        if self.restart_all:
            self.start()
        size = nbytes(args)
        self.bytes_sent += size
        self.bytes_by[f"sent/{method}"] += size
        message = Message(method, args, getattr(self.workers[self.worker_of[key]], method).remote(key, *args))
        if log:
            self.logs[key].append(message)
        return message

    def send(self, key, method: str, *args) -> None:
        """A changing message whose reply nobody waits for (checked before the member's next reply)."""
        self.unchecked.setdefault(key, []).append(self.request(key, method, *args, log=True))

    def reply(self, key, message: Message):
        """The reply to ``message``, after those of the member's earlier unread messages (an error in any is raised
        here); if the actor died, recover it (which sends the logged messages again) and wait for the new reply."""
        unchecked, self.unchecked[key] = self.unchecked.get(key, []), []
        for earlier in unchecked:
            self.reply(key, earlier)
        k = self.worker_of[key]
        while True:
            try:
                out = self.ray.get(message.ref)
                break
            except self.ray.exceptions.RayActorError as err:
                logged = any(m is message for m in self.logs[key])
                self._recover(k, err)
                if not logged:
                    message.ref = getattr(self.workers[k], message.method).remote(key, *message.args)
        size = nbytes(out)
        self.bytes_received += size
        self.bytes_by[f"received/{message.method}"] += size
        return out

    def snapshot(self, key) -> dict:
        """The member's whole state, read from its actor; it becomes the state a restart starts from."""
        state = self.reply(key, self.request(key, "snapshot", log=False))
        self.snapshots[key], self.logs[key] = state, []
        return state

    def metrics(self) -> dict[str, float]:
        """Bytes each way since the last call, and actor restarts so far."""
        out = {"distributed/bytes_sent": float(self.bytes_sent), "distributed/bytes_received": float(self.bytes_received),
               "distributed/restarts": float(self.restarts)}
        self.bytes_sent = self.bytes_received = 0
        return out

    def close(self) -> None:
        """Stop the actors (the cluster keeps running)."""
        for k, worker in enumerate(self.workers):
            if worker is not None:
                self.ray.kill(worker)
                self.workers[k] = None


__all__ = ["ActorGroup", "Message", "last_rows", "nbytes", "skip_rows"]
