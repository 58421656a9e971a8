"""Checkpoints of :mod:`daim_torchrl.buffers`: compact and exact.

A buffer restored from its ``state_dict`` (through ``torch.save``) into a fresh object holds the same rows, writes
its next rows at the same positions and samples the same batches, bit for bit, as the original; partially
filled or wrapped around. The saved state holds the filled rows only, with the next observation kept only
where it is not the following row's observation.
"""

from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict
from torch.utils._pytree import tree_map

from daim_torchrl import keys
from daim_torchrl.buffers import ClassReplayBuffers, EpisodeStore, ReplayConfig, pack_rows, unpack_rows
from daim_torchrl.envs import make_env
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch


# ---------------------------------------------------------------------------------------------------- helpers
def trajectories(seed: int, num_envs: int = 2) -> TensorDict:
    """One rollout of ``num_envs`` default teams (4 rovers each, 50 steps) of random policies."""
    env = make_env("common_interest_mining", num_envs=num_envs, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    pools = [PolicyPool(ActorConfig(obs_dim=env.config.obs_dim, hidden_dim=8), 4, generator=gen) for _ in range(3)]
    for pool in pools:
        pool.init_random(4)
    classes = torch.tensor(env.config.default_classes).expand(num_envs, -1).clone()
    teams = TeamBatch(classes, torch.randint(4, classes.shape, generator=gen))
    return evaluate_teams(env, pools, teams)[keys.TRAJECTORIES]


def bits(t: torch.Tensor) -> torch.Tensor:
    return t.view(torch.int32) if t.dtype == torch.float32 else t


def assert_identical(a: TensorDict, b: TensorDict) -> None:
    """Same keys, batch size, dtypes and bits."""
    assert a.batch_size == b.batch_size
    leaves_a = dict(a.items(include_nested=True, leaves_only=True))
    leaves_b = dict(b.items(include_nested=True, leaves_only=True))
    assert set(leaves_a) == set(leaves_b)
    for k, v in leaves_a.items():
        assert v.dtype == leaves_b[k].dtype, k
        assert torch.equal(bits(v), bits(leaves_b[k])), k


def round_trip(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=False)


def saved_bytes(state: dict) -> int:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return buffer.tell()


def skeleton_bytes(states: list[dict]) -> int:
    """Saved size of buffer ``states`` with every tensor of the packed rows cut to one element: what
    ``torch.save`` spends besides the rows' data (keys, zip records, alignment, the sampler's generator)."""

    def cut(state: dict) -> dict:
        rows = tree_map(lambda t: t.flatten()[:1].clone() if isinstance(t, torch.Tensor) else t, state["_storage"]["rows"])
        return {**state, "_storage": {**state["_storage"], "rows": rows}}

    return saved_bytes([cut(s) for s in states])


def filled_bytes(buffer) -> int:
    """Bytes of the filled rows of a TorchRL storage, every stored key (what a compact copy must not exceed)."""
    data = buffer.storage._storage[: len(buffer)]
    return sum(v.numel() * v.element_size() for v in data.values(include_nested=True, leaves_only=True))


def capacity_bytes(buffer) -> int:
    data = buffer.storage._storage
    return sum(v.numel() * v.element_size() for v in data.values(include_nested=True, leaves_only=True))


def assert_same_future(a, b, more: TensorDict, extend) -> None:
    """``a`` and ``b`` (lists of buffers) hold the same rows, write ``more`` at the same positions and sample alike."""
    for x, y in zip(a, b, strict=True):
        assert len(x) == len(y)
        if len(x):
            assert_identical(x[: len(x)], y[: len(y)])
        assert x._writer._cursor == y._writer._cursor
    extend(more)
    for x, y in zip(a, b, strict=True):
        assert x._writer._cursor == y._writer._cursor
        assert_identical(x.storage._storage[: len(x)], y.storage._storage[: len(y)])
        for _ in range(3):
            assert_identical(x.sample(), y.sample())


# ---------------------------------------------------------------------------------------------------- pack_rows
def test_pack_rows_is_bit_exact_on_unchained_rows_negative_zeros_and_nans():
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(6, 4, 3, generator=gen)
    nxt = torch.randn(6, 4, 3, generator=gen)
    nxt[:, :-1] = obs[:, 1:]  # chained inside each episode ...
    nxt[2, 1, 0] = -obs[2, 2, 0]  # ... except one step
    obs[1, 2, 1], nxt[1, 1, 1] = 0.0, -0.0  # equal as floats, not as bits
    obs[3, 1, 2], nxt[3, 0, 2] = float("nan"), float("nan")  # equal bits, unequal floats
    data = TensorDict(
        {
            keys.OBSERVATION: obs,
            keys.NEXT_OBSERVATION: nxt,
            keys.POLICY_UID: torch.arange(6).unsqueeze(1).expand(6, 4).clone(),
            keys.VALID: torch.rand(6, 4, generator=gen) < 0.7,
            "index": torch.arange(6).unsqueeze(1).expand(6, 4).clone(),
        },
        batch_size=[6, 4],
    )
    packed = round_trip(pack_rows(data, index_key="index"))
    assert_identical(unpack_rows(packed), data)
    kept, _ = packed["derived"]["next"]
    # the last step of each of the 6 episodes, the broken step and the -0.0 step; the NaN step is chained
    assert sorted(kept.tolist()) == sorted([4 * i + 3 for i in range(6)] + [2 * 4 + 1, 1 * 4 + 1])
    assert "index" not in packed["tensors"] and keys.POLICY_UID not in packed["tensors"]


def test_pack_rows_keeps_what_it_cannot_derive():
    data = TensorDict(
        {
            keys.OBSERVATION: torch.randn(5, 2),
            keys.NEXT_OBSERVATION: torch.randn(5, 2),
            "index": torch.tensor([3, 4, 0, 1, 2]),
        },
        batch_size=[5],
    )
    packed = pack_rows(data, index_key="index")
    assert "index" in packed["tensors"]
    assert len(packed["derived"]["next"][0]) == 5
    assert_identical(unpack_rows(packed), data)


# ---------------------------------------------------------------------------------------------------- buffers
@pytest.mark.parametrize("capacity", [50, 150, 10_000], ids=["wrapped", "wrapped-mid", "partial"])
def test_replay_buffers_round_trip_exactly(capacity):
    config = ReplayConfig(capacity=capacity, batch_size=16)
    a = ClassReplayBuffers(3, config, seed=4)
    a.extend(trajectories(0))
    for buffer in a:
        buffer.sample()  # advance the sampler's generator before saving
    state = a.state_dict()
    b = ClassReplayBuffers(3, config, seed=99)  # another seed: the generator state must come from the checkpoint
    b.load_state_dict(round_trip(state))
    assert_same_future(a, b, trajectories(1), lambda t: (a.extend(t), b.extend(t)))


def test_replay_buffers_save_only_the_filled_rows_without_the_repeated_next_observation():
    traj = trajectories(0)
    a = ClassReplayBuffers(3, ReplayConfig(capacity=10_000, batch_size=16))
    a.extend(traj)
    state = a.state_dict()
    # One next observation kept per agent episode (2 teams x rovers of the class), none inside an episode.
    kept = [len(s["_storage"]["rows"]["derived"]["next"][0]) for s in state["buffers"]]
    for cls in range(3):
        assert kept[cls] <= int((traj[keys.AGENT_CLASS][..., 0] == cls).sum()) + 1
    # The filled rows, less the index column (int64) and the derived next observations (24 float32 each),
    # plus an int64 position per kept next observation.
    rows = sum(len(buffer) for buffer in a)
    obs_bytes = traj[keys.OBSERVATION].shape[-1] * 4
    data = sum(filled_bytes(buffer) for buffer in a) - rows * 8 - (rows - sum(kept)) * obs_bytes + sum(kept) * 8
    assert saved_bytes(state) <= skeleton_bytes(state["buffers"]) + data
    assert saved_bytes(state) < sum(capacity_bytes(buffer) for buffer in a) / 10


def test_empty_replay_buffers_round_trip():
    config = ReplayConfig(capacity=20, batch_size=4)
    a = ClassReplayBuffers(3, config, seed=2)
    b = ClassReplayBuffers(3, config, seed=5)
    b.load_state_dict(round_trip(a.state_dict()))
    assert_same_future(a, b, trajectories(0), lambda t: (a.extend(t), b.extend(t)))


def test_load_rejects_another_capacity():
    a = ClassReplayBuffers(3, ReplayConfig(capacity=20))
    a.extend(trajectories(0))
    with pytest.raises(ValueError, match="capacity"):
        ClassReplayBuffers(3, ReplayConfig(capacity=30)).load_state_dict(a.state_dict())


def test_load_rejects_rows_of_an_older_layout(monkeypatch):
    """Rows saved without a key of today's replay rows (a checkpoint of an older version) are refused by name,
    not left to fail at the next extend."""
    import daim_torchrl.buffers as buffers

    old = ClassReplayBuffers(3, ReplayConfig(capacity=20))
    with monkeypatch.context() as m:  # the layout before ("next", "agents", "in_range")
        m.setattr(buffers, "TRANSITION_KEYS", tuple(k for k in buffers.TRANSITION_KEYS if k != keys.NEXT_IN_RANGE))
        old.extend(trajectories(0))
    with pytest.raises(ValueError, match=r"lack \('next', 'agents', 'in_range'\).*start the run anew"):
        ClassReplayBuffers(3, ReplayConfig(capacity=20)).load_state_dict(round_trip(old.state_dict()))


# ---------------------------------------------------------------------------------------------------- episodes
@pytest.mark.parametrize("capacity", [5, 100], ids=["wrapped", "partial"])
def test_episode_store_round_trips_exactly(capacity):
    config = ReplayConfig(episode_capacity=capacity, batch_size=3)
    a = EpisodeStore(3, config, seed=1)
    a.extend(trajectories(0, num_envs=3))
    a[0].sample()
    b = EpisodeStore(3, config, seed=7)
    b.load_state_dict(round_trip(a.state_dict()))
    for cls in range(3):
        assert_identical(a.episodes(cls), b.episodes(cls))
    assert_same_future(a.stores, b.stores, trajectories(1, num_envs=3), lambda t: (a.extend(t), b.extend(t)))


def test_episode_store_saves_only_the_filled_episodes_compactly():
    a = EpisodeStore(3, ReplayConfig(episode_capacity=100))
    a.extend(trajectories(0, num_envs=3))
    state = a.state_dict()
    raw = sum(filled_bytes(store) for store in a.stores)
    dropped = sum(  # next observations inside episodes, the index column and all but one uid per episode
        e[keys.NEXT_OBSERVATION][:, :-1].numel() * 4 + e["index"].numel() * 8 + e[keys.POLICY_UID][:, 1:].numel() * 8
        for e in (store[: len(store)] for store in a.stores)
    )
    episodes = sum(len(store) for store in a.stores)
    # plus one kept next-observation position (int64) per episode
    assert saved_bytes(state) <= skeleton_bytes(state["stores"]) + raw - dropped + episodes * 8
    assert saved_bytes(state) < sum(capacity_bytes(store) for store in a.stores) / 2


# ---------------------------------------------------------------------------------------------------- archives
def archive_rows(n: int, first_uid: int, parent: torch.Tensor, seed: int) -> dict:
    """``add`` arguments of ``n`` mutated copies of ``parent`` (P,): 15% of parameters perturbed, as m_f."""
    gen = torch.Generator().manual_seed(seed)
    flat = parent.expand(n, -1).clone()
    perturbed = torch.rand(flat.shape, generator=gen) < 0.15
    flat[perturbed] += 0.02 * torch.randn(int(perturbed.sum()), generator=gen)
    flat[0, 0] = -0.0  # a bit pattern that float equality would confuse with 0.0
    T = 5
    obs = torch.randn(n, T + 1, 3, generator=gen)
    episodes = TensorDict(
        {
            keys.OBSERVATION: obs[:, :-1],
            keys.ACTION: torch.rand(n, T, 3, generator=gen),
            keys.NEXT_OBSERVATION: obs[:, 1:],
            keys.VALID: torch.ones(n, T, dtype=torch.bool),
        },
        batch_size=[n, T],
    )
    return {
        "solution": flat,
        "episodes": episodes,
        "measures": torch.randn(n, 2, generator=gen),
        "objective": torch.rand(n, generator=gen, dtype=torch.float64),
        "uids": torch.arange(first_uid, first_uid + n),
        "parent_uids": torch.full((n,), -1),
    }


def test_archive_compact_state_round_trips_exactly_and_stores_shared_vectors_once():
    from daim_torchrl.archives import EliteArchive, NoveltyArchive

    P = 301  # not a multiple of 8: the bitmask's padding
    parent = torch.randn(P, generator=torch.Generator().manual_seed(0))
    novelty, elite = NoveltyArchive(P, 2, capacity=40), EliteArchive(P, 2, capacity=10)
    for step in range(3):  # overflows A^N: eviction reorders its slots
        rows = archive_rows(20, 20 * step, parent, seed=step)
        novelty.add(**rows)
        elite.add(**{k: v[:6] for k, v in rows.items()})
    in_novelty = torch.isin(elite.uids, novelty.uids)
    assert 0 < int(in_novelty.sum()) < len(elite)  # some elite vectors shared, some not
    state_n = round_trip(novelty.compact_state_dict())
    state_e = round_trip(elite.compact_state_dict(shared=novelty))
    assert torch.equal(state_e["shared_rows"] >= 0, in_novelty)
    restored_n, restored_e = NoveltyArchive(P, 2, capacity=40), EliteArchive(P, 2, capacity=10)
    restored_n.load_state_dict(state_n)
    restored_e.load_state_dict(state_e, shared=restored_n)
    for a, b in ((novelty, restored_n), (elite, restored_e)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for key, value in sa.items():
            if isinstance(value, torch.Tensor):
                assert value.dtype == sb[key].dtype and torch.equal(bits(value), bits(sb[key])), key
            elif isinstance(value, TensorDict):
                assert_identical(value, sb[key])
            else:
                assert value == sb[key], key
    # Vectors: a bit per parameter plus the perturbed values, below the plain float32 rows.
    plain = len(novelty) * P * 4
    assert saved_bytes(state_n["flat_packed"]) < plain / 2
    with pytest.raises(ValueError, match="shared"):
        EliteArchive(P, 2, capacity=10).load_state_dict(state_e)


def test_mixed_replay_draws_equal_parts_and_keeps_each_member_s_generator():
    """Two seeded buffers (rows tagged 0 and 1): every batch holds 5 rows of each, or 10 of the only non-empty
    one; the draws equal each member's own sample(5) from a copy with the same seed (its generator is used)."""
    from daim_torchrl.buffers import MixedReplay, make_buffer

    def filled(tag: int, seed: int, n: int = 40):
        b = make_buffer(100, 32, "cpu", seed)
        if n:
            b.extend(TensorDict({"tag": torch.full((n,), tag), "x": torch.arange(n)}, [n]))
        return b

    mixed = MixedReplay(filled(0, 1), filled(1, 2), batch_size=10)
    ref_a, ref_b = filled(0, 1), filled(1, 2)
    for _ in range(3):
        batch = mixed.sample()
        assert batch.batch_size == torch.Size([10])
        assert torch.equal(batch["tag"], torch.tensor([0] * 5 + [1] * 5))
        assert torch.equal(batch["x"][:5], ref_a.sample(5)["x"]) and torch.equal(batch["x"][5:], ref_b.sample(5)["x"])
    one = MixedReplay(filled(0, 1), filled(1, 2, n=0), batch_size=10).sample()
    assert torch.equal(one["tag"], torch.zeros(10, dtype=torch.long))
    with pytest.raises(ValueError, match="batch_size"):
        MixedReplay(filled(0, 1), filled(1, 2), batch_size=1)
