"""Experience stores fed by mainland rollouts (Algorithm 2 line 4; Algorithm 3 line 3).

* :class:`ClassReplayBuffers`: one cyclic replay buffer R_i per agent class, holding single-agent transition
  rows for DDPG (TorchRL ``TensorDictReplayBuffer`` over ``LazyTensorStorage``; the newest ``capacity`` rows
  are kept).
* :class:`EpisodeStore`: one cyclic store of whole single-agent episodes per class, tagged with the policy
  that produced them, for the autoencoder (Algorithm 4 line 2) and the archives.

Both take the ``trajectories`` TensorDict of :func:`daim_torchrl.rollout.evaluate_teams`, batch dims
``(num_teams, episodes, team_size, T)``, and both keep only the valid steps (before each team's episode ended).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from daim_torchrl import keys

#: The keys of one replay row, as DDPG consumes them.
TRANSITION_KEYS = (
    keys.OBSERVATION,
    keys.ACTION,
    keys.NEXT_OBSERVATION,
    keys.NEXT_AGENT_REWARD,
    keys.NEXT_DONE,
    keys.NEXT_TERMINATED,
)


@dataclass
class ReplayConfig:
    """Replay buffer sizes. The paper only says "cyclic replay buffers"; both values are our choices."""

    capacity: int = 200_000
    """Rows (single-agent transitions) kept per class. 200k = 100 teams x 4 agents x 50 steps x 10 generations."""
    batch_size: int = 256
    """DDPG minibatch size (TorchRL's DDPG recipe default)."""
    episode_capacity: int = 4096
    """Whole single-agent episodes kept per class for the autoencoder dataset."""

    def __post_init__(self) -> None:
        for name in ("capacity", "batch_size", "episode_capacity"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"ReplayConfig.{name} must be an integer >= 1, got {getattr(self, name)!r}")


def _make_buffer(capacity: int, batch_size: int, device, seed: int) -> TensorDictReplayBuffer:
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device), sampler=RandomSampler(), batch_size=batch_size
    )
    buffer.set_rng(torch.Generator(device=device).manual_seed(seed))
    return buffer


def _class_mask(trajectories: TensorDictBase, cls: int) -> torch.Tensor:
    return trajectories.get(keys.AGENT_CLASS) == cls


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
            _make_buffer(self.config.capacity, self.config.batch_size, self.device, seed + i)
            for i in range(num_classes)
        ]

    def __len__(self) -> int:
        return len(self.buffers)

    def __getitem__(self, cls: int) -> TensorDictReplayBuffer:
        return self.buffers[cls]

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
        valid = trajectories.get(keys.VALID)
        added = []
        for cls, buffer in enumerate(self.buffers):
            mask = valid & _class_mask(trajectories, cls)
            rows = trajectories.select(*TRANSITION_KEYS)[mask]
            if rows.numel():
                buffer.extend(rows.to(self.device))
            added.append(rows.numel())
        return added

    def state_dict(self) -> dict:
        return {"buffers": [b.state_dict() for b in self.buffers]}

    def load_state_dict(self, state: dict) -> None:
        for buffer, s in zip(self.buffers, state["buffers"], strict=True):
            buffer.load_state_dict(s)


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
            _make_buffer(self.config.episode_capacity, self.config.batch_size, self.device, seed + 1000 + i)
            for i in range(num_classes)
        ]

    def __len__(self) -> int:
        return len(self.stores)

    def __getitem__(self, cls: int) -> TensorDictReplayBuffer:
        return self.stores[cls]

    def extend(self, trajectories: TensorDictBase, policy_uid: torch.Tensor | None = None) -> list[int]:
        """Add every episode of ``trajectories`` (batch dims (..., T)) to the store of its slot's class.

        Args:
            trajectories: as for :meth:`ClassReplayBuffers.extend`.
            policy_uid: (...) tag of the policy of every episode (the leading dims of ``trajectories``); by
                default the trajectories' own ``("agents", "policy_uid")`` or ``("agents", "policy_id")``.
        """
        lead = trajectories.batch_size[:-1]
        T = trajectories.batch_size[-1]
        episodes = TensorDict({k: trajectories.get(k) for k in self.EPISODE_KEYS}, batch_size=trajectories.batch_size)
        if policy_uid is None:
            name = keys.POLICY_UID if keys.POLICY_UID in trajectories.keys(True) else keys.POLICY_ID
            policy_uid = trajectories.get(name)[..., 0]
        episodes.set(keys.POLICY_UID, policy_uid.reshape(lead).long().unsqueeze(-1).expand(*lead, T))
        cls_per_episode = trajectories.get(keys.AGENT_CLASS)[..., 0]
        has_data = trajectories.get(keys.VALID).any(-1)
        added = []
        for cls, store in enumerate(self.stores):
            rows = episodes[(cls_per_episode == cls) & has_data]  # (n, T)
            if rows.batch_size[0]:
                store.extend(rows.to(self.device))
            added.append(rows.batch_size[0])
        return added

    def episodes(self, cls: int, policy_uid: torch.Tensor | None = None) -> TensorDict:
        """All stored episodes of class ``cls`` (n, T), optionally only those of the given policy tags."""
        store = self.stores[cls]
        data = store[: len(store)] if len(store) else None
        if data is None:
            raise ValueError(f"EpisodeStore: no episodes stored for class {cls}")
        if policy_uid is not None:
            data = data[torch.isin(data.get(keys.POLICY_UID)[:, 0], policy_uid.to(data.device))]
        return data

    def state_dict(self) -> dict:
        return {"stores": [s.state_dict() for s in self.stores]}

    def load_state_dict(self, state: dict) -> None:
        for store, s in zip(self.stores, state["stores"], strict=True):
            store.load_state_dict(s)
