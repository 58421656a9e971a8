"""The baselines' learners in Ray actors, updating at once: IM's islands, MERL's learners, MRL's species.

:meth:`RayLearners.attach` replaces every PPO or TD3 learner of a run (``algo.learners``, a list or a list of
lists) by a :class:`RemoteLearner` whose learner lives in a :class:`LearnerWorker` actor. The algorithms send every
learner's update before reading any result, so the updates run concurrently; rollouts, the mainland and evolution
stay in the driver. The same seed gives the same metrics as the learners in this process
(``tests/algorithms/test_learners_ray.py``).

What moves, per update: to the actor, the episodes (PPO: on-policy, the iteration's own) or the class buffer's new
rows since the last update and its sampler's generator (TD3: the actor keeps a copy of the replay buffer, as DA-IM's
island actors keep R_i); the reward (``learner_reward.LearnerReward``) and the update's arguments. Back: the statistics,
the actor's parameters, the update count and the generator. Restarts and bytes: ``ray_actors.ActorGroup``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from daim_torchrl.buffers import ReplayConfig, buffer_state_dict, load_buffer_state_dict, make_buffer
from daim_torchrl.learners import PPOLearner, TD3Learner
from daim_torchrl.policies import ActorConfig
from daim_torchrl.ray_actors import ActorGroup, last_rows, skip_rows

_KINDS = {"ppo": PPOLearner, "td3": TD3Learner}


@dataclass(frozen=True)
class LearnerSpec:
    """What the actors need to build a run's learners: per learner key, its kind ("ppo" or "td3"), config and
    seed; the shared actor architecture; the replay sizes of the TD3 learners' buffers."""

    learners: dict[int, tuple[str, Any, int]]
    actor: ActorConfig
    device: str
    replay: ReplayConfig | None = None
    threads: int = 1


class LearnerWorker:
    """A Ray actor's body: learners of one run (several when the cluster has fewer CPUs than learners), each TD3
    learner with its copy of its class's replay buffer. Every method takes the learner's key first."""

    def __init__(self, spec: LearnerSpec, states: dict[int, dict]) -> None:
        torch.set_num_threads(spec.threads)
        self.spec = spec
        self.learners: dict[int, Any] = {}
        self.buffers: dict[int, Any] = {}
        for key, state in states.items():
            self.load(key, state)

    def ready(self) -> bool:
        return True

    def load(self, key: int, state: dict) -> None:
        kind, config, seed = self.spec.learners[key]
        learner = _KINDS[kind](self.spec.actor, config, device=self.spec.device, seed=seed)
        learner.load_state_dict(state["learner"])
        self.learners[key] = learner
        if state["buffer"] is not None:
            replay = self.spec.replay
            self.buffers[key] = make_buffer(replay.capacity, replay.batch_size, self.spec.device, 0)
            load_buffer_state_dict(self.buffers[key], state["buffer"])

    def snapshot(self, key: int) -> dict:
        buffer = self.buffers.get(key)
        return {"learner": self.learners[key].state_dict(),
                "buffer": None if buffer is None else buffer_state_dict(buffer)}

    def update(self, key: int, request: dict) -> dict:
        learner, buffer = self.learners[key], self.buffers.get(key)
        if buffer is not None:
            skip_rows(buffer, request["skip"])
            for rows in request["rows"]:
                buffer.extend(rows)
            buffer._rng.set_state(request["rng"])
            data = buffer
        else:
            data = request["episodes"]
        stats = learner.update(data, *request["args"], reward_fn=request["reward"])
        return {"stats": stats, "flat": learner.actor_flat(), "num_updates": learner.num_updates,
                "rng": None if buffer is None else buffer._rng.get_state()}


class Stats(Mapping):
    """An update's statistics, read from the actor's reply on first access (the algorithm reads them after it has
    sent every learner's update)."""

    def __init__(self, learner: RemoteLearner) -> None:
        self._learner, self.data = learner, None

    def _get(self) -> dict:
        if self.data is None:
            self._learner.wait()
        return self.data

    def __getitem__(self, key):
        return self._get()[key]

    def __iter__(self):
        return iter(self._get())

    def __len__(self) -> int:
        return len(self._get())


class RemoteLearner:
    """Stands in for a learner in an actor: ``update`` returns at once (:class:`Stats`); ``actor_flat``,
    ``num_updates`` and ``state_dict`` wait for it. Anything else is read from :attr:`local`, a copy synced from
    the actor."""

    def __init__(self, group: RayLearners, key: int, local, buffer=None) -> None:
        self.group, self.key, self.local, self.buffer = group, key, local, buffer
        self.pending: list = []  # the buffer's rows not yet sent (TD3)
        self._message = self._stats = None
        self._flat, self._num_updates = None, local.num_updates

    def update(self, data, *args, reward_fn=None) -> Stats:
        self.wait()
        if self.group.restart_all:  # before taking the pending rows: a start copies the driver's buffer, rows included
            self.group.start()
        if self.buffer is not None:
            if data is not self.buffer:
                raise ValueError(f"learner {self.key} in a Ray actor updates on its class's replay buffer only")
            rows, skip = last_rows(self.pending, self.buffer.storage.max_size)
            self.pending = []
            request = {"rows": rows, "skip": skip, "rng": self.buffer._rng.get_state()}
        else:
            request = {"episodes": data}
        request.update(args=args, reward=reward_fn)
        self._message = self.group.request(self.key, "update", request, log=True)
        self._stats = Stats(self)
        return self._stats

    def wait(self) -> None:
        """Apply the reply of the update in flight, if any."""
        if self._message is None:
            return
        reply = self.group.reply(self.key, self._message)
        self._message = None
        self._stats.data, self._flat, self._num_updates = reply["stats"], reply["flat"], reply["num_updates"]
        if self.buffer is not None:
            self.buffer._rng.set_state(reply["rng"])

    def actor_flat(self) -> torch.Tensor:
        self.wait()
        return self.local.actor_flat() if self._flat is None else self._flat.clone()

    @property
    def num_updates(self) -> int:
        self.wait()
        return self._num_updates

    def state_dict(self) -> dict:
        """The learner's state, copied from its actor (the state a restart starts from)."""
        self.wait()
        if self.group.restart_all:
            return self.local.state_dict()
        self.local.load_state_dict(self.group.snapshot(self.key)["learner"])
        return self.local.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.wait()
        self.local.load_state_dict(state)
        self._flat, self._num_updates = None, self.local.num_updates
        self.group.restart_all = True  # rebuilt from the driver's state before the next message

    def __getattr__(self, name: str):
        if name.startswith("__") or name in ("group", "local"):
            raise AttributeError(name)
        self.state_dict()
        return getattr(self.local, name)


class RayLearners(ActorGroup):
    """A run's learners in Ray actors (:meth:`attach`), one member per learner.

    Args:
        algo: the run (IM, MERL, MRL: ``algo.learners``), built and resumed from its checkpoint, if any. TD3
            learner ``c`` trains on ``algo.buffers[c]``.
        address: a Ray cluster to join ("host:port"); "" starts a local one of this machine's CPUs on loopback.
        threads: torch threads per actor.
        notify: also called with each warning's text (the recipe's run log).
    """

    def __init__(self, algo, *, address: str = "", threads: int = 1, notify=None) -> None:
        nested = isinstance(algo.learners[0], list)
        flat = [learner for group in algo.learners for learner in group] if nested else list(algo.learners)
        kinds = {key: next(k for k, class_index in _KINDS.items() if isinstance(learner, class_index)) for key, learner in enumerate(flat)}
        buffers = getattr(algo, "buffers", None) if "td3" in kinds.values() else None
        replay = None if buffers is None else ReplayConfig(capacity=buffers[0].storage.max_size,
                                                           batch_size=buffers[0].batch_size)
        device = str(flat[0].device)
        spec = LearnerSpec({k: (kinds[k], learner.cfg, learner.seed) for k, learner in enumerate(flat)},
                           flat[0].actor_cfg, device, replay, threads)
        self.proxies = [RemoteLearner(self, k, learner, None if buffers is None else buffers[k])
                        for k, learner in enumerate(flat)]
        super().__init__(LearnerWorker, spec, list(range(len(flat))), self._local_state, what="learner",
                         address=address, device=device, notify=notify)
        if buffers is not None:
            buffers.listeners.append(self._queue)
        self._nested, self._shape = nested, [len(group) for group in algo.learners] if nested else None

    @classmethod
    def attach(cls, algo, **kwargs) -> RayLearners:
        """Run ``algo``'s learners in Ray actors from now on (call after loading a checkpoint)."""
        runner = cls(algo, **kwargs)
        proxies = iter(runner.proxies)
        algo.learners = [[next(proxies) for _ in range(n)] for n in runner._shape] if runner._nested else runner.proxies
        algo.learners_runner = runner
        return runner

    def _queue(self, rows_per_class: list) -> None:
        for proxy, rows in zip(self.proxies, rows_per_class, strict=True):
            if rows.batch_size[0]:
                proxy.pending.append(rows)

    def _local_state(self, key: int) -> dict:
        """The driver's state of learner ``key`` (a (re)start); the buffer's pending rows are in it."""
        proxy = self.proxies[key]
        proxy.pending = []
        return {"learner": proxy.local.state_dict(),
                "buffer": None if proxy.buffer is None else buffer_state_dict(proxy.buffer)}


__all__ = ["LearnerSpec", "LearnerWorker", "RayLearners", "RemoteLearner", "Stats"]
