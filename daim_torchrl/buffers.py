"""Experience stores fed by mainland rollouts (Algorithm 2 line 4; Algorithm 3 line 3).

* :class:`ClassReplayBuffers`: one cyclic replay buffer R_i per agent class, holding single-agent transition
  rows for DDPG (TorchRL ``TensorDictReplayBuffer`` over ``LazyTensorStorage``; the newest ``capacity`` rows
  are kept).
* :class:`EpisodeStore`: one cyclic store of whole single-agent episodes per class, tagged with the policy
  that produced them, for the autoencoder (Algorithm 4 line 2) and the archives.

Both take the ``trajectories`` TensorDict of :func:`daim_torchrl.rollout.evaluate_teams`, batch dims
``(num_teams, episodes, team_size, T)``, and both keep only the valid steps (before each team's episode ended).

Checkpoints (``state_dict``) are compact and lossless: TorchRL's own ``state_dict`` of a ``LazyTensorStorage``
holds the whole preallocated capacity, its ``"index"`` column and ``("next", "agents", "observation")``, which
repeats the next row's observation. :func:`pack_rows` keeps only the filled rows, drops ``"index"`` when it
is the row position and keeps a next observation only where it differs (bit for bit) from the following
row's observation (episode ends, the write cursor); :func:`unpack_rows` rebuilds the rows exactly.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from daim_torchrl import keys
from daim_torchrl.validation import Validated, param

#: The keys of one replay row that DDPG needs.
LEARNER_KEYS = (
    keys.OBSERVATION,
    keys.ACTION,
    keys.NEXT_OBSERVATION,
    keys.NEXT_AGENT_REWARD,
    keys.NEXT_DONE,
    keys.NEXT_TERMINATED,
)
#: The keys of one replay row: the learner's, the ore transitions of the row's class at the step and whether the
#: agent stood where its firing counts (the learner reward's terms, ``learner_reward.RewardConfig``).
TRANSITION_KEYS = (*LEARNER_KEYS, keys.NEXT_TRANSITIONS, keys.NEXT_IN_RANGE)


@dataclass
class ReplayConfig(Validated):
    """Replay buffer sizes. The paper only says "cyclic replay buffers"; both values are our choices."""

    capacity: int = param(200_000, ge=1)
    """Rows (single-agent transitions) kept per class. 200k = 100 teams x 4 agents x 50 steps x 10 generations."""
    batch_size: int = param(256, ge=1)
    """DDPG minibatch size (TorchRL's DDPG recipe default)."""
    episode_capacity: int = param(4096, ge=1)
    """Whole single-agent episodes kept per class for the autoencoder dataset."""


def bit_view(t: torch.Tensor) -> torch.Tensor:
    """``t`` viewed as integers of its element size, so that equality is bitwise (-0.0 != 0.0, NaN == NaN)."""
    if not t.dtype.is_floating_point:
        return t
    return t.view({2: torch.int16, 4: torch.int32, 8: torch.int64}[t.element_size()])


def pack_rows(data: TensorDictBase, *, index_key: str | None = None) -> dict:
    """Lossless compact form of ``data`` (batch (n,) or (n, T)) for a checkpoint; :func:`unpack_rows` inverts it.

    The rows are read in row-major order (a replay buffer's transitions, or the steps of the stored episodes
    one after another). ``keys.NEXT_OBSERVATION`` is kept only at the rows where it differs bitwise from the
    next row's ``keys.OBSERVATION`` (and at the last row): about one row per episode. ``index_key`` (TorchRL's
    ``"index"`` column of a storage, shape of the batch) is dropped when it equals the row position along the
    first batch dim. ``keys.POLICY_UID`` of (n, T) rows is kept once per episode when it is constant along T.
    Every tensor in the result is a copy (none is a view of a larger storage, which ``torch.save`` would write
    in full).

    Args:
        data: rows, batch (n,) or (n, T).
        index_key: the storage's index column, if any.

    Returns:
        a dict of tensors and flags.
    """
    n = data.batch_size[0]
    rows = data.reshape(-1)
    tensors = {k: v for k, v in rows.items(include_nested=True, leaves_only=True)}
    packed: dict = {"batch_size": tuple(data.batch_size), "derived": {}}
    if index_key is not None and index_key in tensors:
        position = torch.arange(n, device=data.device).view(n, *[1] * (data.batch_dims - 1)).expand(data.batch_size)
        if torch.equal(tensors[index_key], position.reshape(-1).to(tensors[index_key].dtype)):
            packed["derived"]["index"] = (index_key, tensors.pop(index_key).dtype)
    if keys.POLICY_UID in tensors and data.batch_dims == 2:
        uid = data.get(keys.POLICY_UID)
        if uid.dim() == 2 and torch.equal(uid, uid[:, :1].expand_as(uid)):
            tensors.pop(keys.POLICY_UID)
            packed["derived"]["uid"] = uid[:, 0].clone()
    if keys.OBSERVATION in tensors and keys.NEXT_OBSERVATION in tensors:
        obs, nxt = tensors[keys.OBSERVATION], tensors.pop(keys.NEXT_OBSERVATION)
        if obs.shape == nxt.shape and obs.dtype == nxt.dtype:
            same = (bit_view(nxt[:-1]) == bit_view(obs[1:])).flatten(1).all(1)
            kept = torch.cat([(~same).nonzero().squeeze(1), torch.tensor([nxt.shape[0] - 1], device=obs.device)])
            packed["derived"]["next"] = (kept, nxt[kept])
        else:
            tensors[keys.NEXT_OBSERVATION] = nxt
    packed["tensors"] = {k: v.clone() for k, v in tensors.items()}
    return packed


def unpack_rows(packed: dict, device=None) -> TensorDict:
    """The rows :func:`pack_rows` packed, batch ``packed["batch_size"]``, bit for bit."""
    batch_size = torch.Size(packed["batch_size"])
    tensors = {k: v.to(device) for k, v in packed["tensors"].items()}
    derived = packed["derived"]
    if "next" in derived:
        kept, values = derived["next"]
        obs = tensors[keys.OBSERVATION]
        nxt = torch.empty_like(obs)
        nxt[:-1] = obs[1:]
        nxt[kept.to(obs.device)] = values.to(obs.device)
        tensors[keys.NEXT_OBSERVATION] = nxt
    if "uid" in derived:
        uid = derived["uid"].to(device)
        tensors[keys.POLICY_UID] = uid.unsqueeze(1).expand(batch_size).reshape(-1).clone()
    if "index" in derived:
        key, dtype = derived["index"]
        n = batch_size[0]
        position = torch.arange(n, device=device).view(n, *[1] * (len(batch_size) - 1)).expand(batch_size)
        tensors[key] = position.reshape(-1).to(dtype)
    rows = TensorDict({}, batch_size=[batch_size.numel()], device=device)
    for k, v in tensors.items():
        rows.set(k, v)
    return rows.reshape(batch_size)


def buffer_state_dict(buffer: TensorDictReplayBuffer) -> dict:
    """TorchRL's ``state_dict`` of ``buffer`` (writer cursor, sampler, generator, counters) with the storage
    replaced by :func:`pack_rows` of its filled rows."""
    storage = buffer.storage
    n = len(storage)
    data = storage._storage
    rows = None if data is None or n == 0 else pack_rows(data[:n], index_key="index")
    state = buffer.state_dict()
    state["_storage"] = {"rows": rows, "max_size": storage.max_size, "initialized": storage.initialized, "_len": n}
    return state


def load_buffer_state_dict(buffer: TensorDictReplayBuffer, state: dict, required: Sequence = ()) -> None:
    """Restore :func:`buffer_state_dict` into ``buffer`` (same capacity): the restored buffer samples the same
    batches and overwrites the same rows as the saved one.

    Raises:
        ValueError: another capacity, or saved rows that lack a key of ``required`` (rows of an older layout,
            which the rows written from now on would not match).
    """
    storage = buffer.storage
    packed = state["_storage"]
    if packed["max_size"] != storage.max_size:
        raise ValueError(f"buffer state has capacity {packed['max_size']}, this buffer has {storage.max_size}")
    state = dict(state)
    if packed["rows"] is None:
        state["_storage"] = {"_storage": {}, "initialized": packed["initialized"], "_len": packed["_len"]}
        storage._storage = None
    else:
        rows = unpack_rows(packed["rows"], device=storage.device)
        present = set(rows.keys(include_nested=True, leaves_only=True))
        missing = [key for key in required if key not in present]
        if missing:
            raise ValueError(f"the saved replay rows lack {', '.join(map(str, missing))}: a checkpoint written by an "
                             "older daim-torchrl, whose rows this version cannot extend; start the run anew")
        # Rows past the filled ones are never read before they are written.
        full = torch.zeros_like(rows[:1].expand(storage.max_size, *rows.batch_size[1:]))
        full[: rows.batch_size[0]] = rows
        storage._storage = None
        state["_storage"] = {"_storage": full.state_dict(), "initialized": True, "_len": packed["_len"]}
    buffer.load_state_dict(state)


def make_buffer(capacity: int, batch_size: int, device, seed: int) -> TensorDictReplayBuffer:
    """A cyclic TorchRL ``TensorDictReplayBuffer`` of ``capacity`` rows, uniform sampling seeded by ``seed``."""
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device), sampler=RandomSampler(), batch_size=batch_size
    )
    buffer.set_rng(torch.Generator(device=device).manual_seed(seed))
    return buffer


class MixedReplay:
    """Minibatches drawn in equal parts from several replay buffers (symmetric sampling, RLPD, Ball et al. 2023).

    Each member samples ``batch_size // len(members)`` rows with its own sampler and seeded generator, and the
    parts are concatenated (members that are still empty are skipped). TorchRL's ``ReplayBufferEnsemble`` does the
    drawing too, but it sets its members' samplers' generators to its own (measured on torchrl 0.15: ``None``, the
    global RNG, by default), so a seeded buffer no longer resumes exactly; this keeps them.

    Args:
        buffers: TorchRL replay buffers holding rows with the same keys.
        batch_size: rows per :meth:`sample`.
        shares: the share of each minibatch drawn from each buffer (positive, summing to 1); ``None``: equal
            parts. A member that is still empty passes its share to the others in proportion.
    """

    def __init__(self, *buffers, batch_size: int, shares: tuple[float, ...] | None = None) -> None:
        if not buffers:
            raise ValueError("MixedReplay needs at least one buffer")
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < len(buffers):
            raise ValueError(f"batch_size must be an integer >= {len(buffers)} (one row per buffer), got {batch_size!r}")
        if shares is not None and (len(shares) != len(buffers) or any(not 0 < x <= 1 for x in shares)
                                   or abs(sum(shares) - 1) > 1e-9):
            raise ValueError(f"shares must be {len(buffers)} numbers in (0, 1] summing to 1, got {shares!r}")
        self.buffers = buffers
        self.batch_size = batch_size
        self.shares = shares

    def __len__(self) -> int:
        return sum(len(b) for b in self.buffers)

    def sample(self) -> TensorDictBase:
        ready = [k for k, b in enumerate(self.buffers) if len(b)]
        if not ready:
            raise ValueError("MixedReplay.sample: every buffer is empty")
        if self.shares is None:
            n = self.batch_size // len(ready)
            sizes = [n + (1 if k < self.batch_size - n * len(ready) else 0) for k in range(len(ready))]
        else:  # floor of each share, the remainder to the first members
            total = sum(self.shares[k] for k in ready)
            sizes = [int(self.batch_size * self.shares[k] / total) for k in ready]
            for k in range(self.batch_size - sum(sizes)):
                sizes[k % len(sizes)] += 1
        ready = [self.buffers[k] for k in ready]
        with warnings.catch_warnings():  # sample(m) overrides the members' own batch_size on purpose
            warnings.filterwarnings("ignore", message="Got conflicting batch_sizes")
            return torch.cat([b.sample(m) for b, m in zip(ready, sizes, strict=True)])


def _class_mask(trajectories: TensorDictBase, class_index: int) -> torch.Tensor:
    return trajectories.get(keys.AGENT_CLASS) == class_index


class ClassReplayBuffers:
    """Per-class cyclic replay buffers R_i (Algorithm 2 line 4).

    Args:
        num_classes: number of agent classes I.
        config: sizes.
        device: storage device.
        seed: seeds the sampling generator of each buffer (``seed + i`` for class ``i``).

    Examples:
        >>> bufs = ClassReplayBuffers(3, ReplayConfig(capacity=1000, batch_size=8))
        >>> [len(b) for b in bufs]
        [0, 0, 0]
    """

    def __init__(self, num_classes: int, config: ReplayConfig | None = None, *, device="cpu", seed: int = 0):
        self.config = config or ReplayConfig()
        self.device = torch.device(device)
        self.buffers = [
            make_buffer(self.config.capacity, self.config.batch_size, self.device, seed + i)
            for i in range(num_classes)
        ]
        #: Called by :meth:`extend` with the per-class rows (:meth:`split`) before they are added: another holder
        #: of R_c (an island in a Ray actor, ``algorithms.daim_ray``) follows the same writes.
        self.listeners: list = []

    def __len__(self) -> int:
        return len(self.buffers)

    def __getitem__(self, class_index: int) -> TensorDictReplayBuffer:
        return self.buffers[class_index]

    def __iter__(self):
        return iter(self.buffers)

    def extend(self, trajectories: TensorDictBase) -> list[int]:
        """Add every valid transition of ``trajectories`` to the buffer of its slot's class.

        Args:
            trajectories: batch dims (..., T) with the keys of :data:`TRANSITION_KEYS`, ``("agents", "class")``
                and ``"valid"``.

        Returns:
            rows added per class.
        """
        added, split = [], self.split(trajectories)
        for listener in self.listeners:
            listener(split)
        for buffer, rows in zip(self.buffers, split, strict=True):
            if rows.numel():
                buffer.extend(rows.to(self.device))
            added.append(rows.numel())
        return added

    def split(self, trajectories: TensorDictBase) -> list[TensorDictBase]:
        """Per class, the (n_c,) rows :meth:`extend` adds to its buffer (another holder of R_c extends with them)."""
        valid = trajectories.get(keys.VALID)
        rows = trajectories.select(*TRANSITION_KEYS)
        return [rows[valid & _class_mask(trajectories, class_index)] for class_index in range(len(self.buffers))]

    def state_dict(self) -> dict:
        """Per class, :func:`buffer_state_dict` (the filled rows only, compactly; cursor, sampler RNG)."""
        return {"buffers": [buffer_state_dict(b) for b in self.buffers]}

    def load_state_dict(self, state: dict) -> None:
        for buffer, s in zip(self.buffers, state["buffers"], strict=True):
            load_buffer_state_dict(buffer, s, required=TRANSITION_KEYS)


class EpisodeStore:
    """Whole single-agent episodes per class, tagged with the producing policy (autoencoder dataset).

    Each stored episode holds ``("agents", "observation")`` (T, obs_dim), ``("agents", "action")`` (T, 3),
    ``("next", "agents", "observation")`` (T, obs_dim), ``"valid"`` (T,) and the policy tag
    ``("agents", "policy_uid")`` (T,) (constant along the episode). :meth:`episodes` returns batch (n, T). The
    newest ``episode_capacity`` episodes are kept.

    Args:
        num_classes: number of agent classes.
        config: sizes (``episode_capacity``).
        device: storage device.
        seed: seeds the sampling generator of each class's store.
    """

    EPISODE_KEYS = (keys.OBSERVATION, keys.ACTION, keys.NEXT_OBSERVATION, keys.VALID)

    def __init__(self, num_classes: int, config: ReplayConfig | None = None, *, device="cpu", seed: int = 0):
        self.config = config or ReplayConfig()
        self.device = torch.device(device)
        self.stores = [
            make_buffer(self.config.episode_capacity, self.config.batch_size, self.device, seed + 1000 + i)
            for i in range(num_classes)
        ]
        #: As :attr:`ClassReplayBuffers.listeners`, with the per-class episodes.
        self.listeners: list = []

    def __len__(self) -> int:
        return len(self.stores)

    def __getitem__(self, class_index: int) -> TensorDictReplayBuffer:
        return self.stores[class_index]

    def extend(self, trajectories: TensorDictBase, policy_uid: torch.Tensor | None = None) -> list[int]:
        """Add every episode of ``trajectories`` (batch dims (..., T)) to the store of its slot's class.

        Args:
            trajectories: as for :meth:`ClassReplayBuffers.extend`.
            policy_uid: (...) tag of the policy of every episode (the leading dims of ``trajectories``); by
                default the trajectories' own ``("agents", "policy_uid")`` or ``("agents", "policy_id")``.
        """
        added, split = [], self.split(trajectories, policy_uid)
        for listener in self.listeners:
            listener(split)
        for store, rows in zip(self.stores, split, strict=True):
            if rows.batch_size[0]:
                store.extend(rows.to(self.device))
            added.append(rows.batch_size[0])
        return added

    def split(self, trajectories: TensorDictBase, policy_uid: torch.Tensor | None = None) -> list[TensorDict]:
        """Per class, the (n_c, T) episodes :meth:`extend` adds to its store (arguments as there)."""
        lead = trajectories.batch_size[:-1]
        T = trajectories.batch_size[-1]
        episodes = TensorDict({k: trajectories.get(k) for k in self.EPISODE_KEYS}, batch_size=trajectories.batch_size)
        if policy_uid is None:
            name = keys.POLICY_UID if keys.POLICY_UID in trajectories.keys(True) else keys.POLICY_ID
            policy_uid = trajectories.get(name)[..., 0]
        episodes.set(keys.POLICY_UID, policy_uid.reshape(lead).long().unsqueeze(-1).expand(*lead, T))
        cls_per_episode = trajectories.get(keys.AGENT_CLASS)[..., 0]
        has_data = trajectories.get(keys.VALID).any(-1)
        return [episodes[(cls_per_episode == class_index) & has_data] for class_index in range(len(self.stores))]

    def episodes(self, class_index: int, policy_uid: torch.Tensor | None = None) -> TensorDict:
        """All stored episodes of class ``class_index`` (n, T), optionally only those of the given policy tags."""
        store = self.stores[class_index]
        data = store[: len(store)] if len(store) else None
        if data is None:
            raise ValueError(f"EpisodeStore: no episodes stored for class {class_index}")
        if policy_uid is not None:
            data = data[torch.isin(data.get(keys.POLICY_UID)[:, 0], policy_uid.to(data.device))]
        return data

    def state_dict(self) -> dict:
        """Per class, :func:`buffer_state_dict` (the filled episodes only, compactly; cursor, sampler RNG)."""
        return {"stores": [buffer_state_dict(s) for s in self.stores]}

    def load_state_dict(self, state: dict) -> None:
        for store, s in zip(self.stores, state["stores"], strict=True):
            load_buffer_state_dict(store, s)
