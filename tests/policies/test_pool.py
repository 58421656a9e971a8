"""PolicyPool: vectorized evaluation against a per-slot loop over actor modules (the oracle), storage, errors."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.envs import make_env
from daim_torchrl.policies import (
    ActorConfig,
    GatheredPolicies,
    PolicyPool,
    TeamActor,
    forward_slots,
    gather_slots,
    make_actor,
    module_to_flat,
)

ATOL = 1e-6


def make_pool(n, *, obs_dim=16, hidden_dim=16, seed=0, capacity=4, device="cpu"):
    cfg = ActorConfig(obs_dim, hidden_dim=hidden_dim)
    pool = PolicyPool(cfg, capacity, device=device, generator=torch.Generator().manual_seed(seed))
    pool.init_random(n)
    return pool


def reference_actions(pools, obs, class_ids, policy_ids):
    """The oracle: every slot evaluated by its own TensorDictModule, one at a time."""
    flat_obs = obs.reshape(-1, obs.shape[-1])
    modules = {}
    out = []
    for o, c, p in zip(
        flat_obs, class_ids.reshape(-1).tolist(), policy_ids.reshape(-1).tolist(), strict=True
    ):
        if (c, p) not in modules:
            modules[c, p] = pools[c].as_module(p)
        td = TensorDict({keys.OBSERVATION: o}, batch_size=[])
        out.append(modules[c, p](td)[keys.ACTION])
    return torch.stack(out).reshape(*obs.shape[:-1], -1)


# ---------------------------------------------------------------------------------------------- equality


@pytest.mark.parametrize(
    ("num_envs", "slots", "size"), [(1, 1, 1), (1, 12, 20), (3, 5, 7), (8, 12, 20), (8, 1, 3), (2, 12, 1)]
)
def test_pool_forward_equals_per_slot_modules(num_envs, slots, size):
    pool = make_pool(size, seed=num_envs * 100 + slots)
    gen = torch.Generator().manual_seed(size)
    obs = torch.randn(num_envs, slots, 16, generator=gen)
    policy_ids = torch.randint(size, (num_envs, slots), generator=gen)
    got = pool(obs, policy_ids)
    assert got.shape == (num_envs, slots, 3)
    expected = reference_actions([pool], obs, torch.zeros_like(policy_ids), policy_ids)
    torch.testing.assert_close(got, expected, atol=ATOL, rtol=0)


@settings(max_examples=15, deadline=None)
@given(
    num_envs=st.integers(1, 8),
    slots=st.integers(1, 12),
    sizes=st.lists(st.integers(1, 20), min_size=1, max_size=3),
    obs_dim=st.sampled_from([16, 24]),
    seed=st.integers(0, 2**16),
)
def test_multiclass_forward_equals_per_slot_modules(num_envs, slots, sizes, obs_dim, seed):
    pools = [make_pool(n, obs_dim=obs_dim, seed=seed + c) for c, n in enumerate(sizes)]
    gen = torch.Generator().manual_seed(seed)
    class_ids = torch.randint(len(pools), (num_envs, slots), generator=gen)
    limits = torch.tensor(sizes)[class_ids]
    policy_ids = (torch.rand(num_envs, slots, generator=gen) * limits).long()
    obs = torch.randn(num_envs, slots, obs_dim, generator=gen)
    got = forward_slots(pools, obs, class_ids, policy_ids)
    expected = reference_actions(pools, obs, class_ids, policy_ids)
    torch.testing.assert_close(got, expected, atol=ATOL, rtol=0)


def test_multiclass_with_fixed_team_layout_and_missing_class():
    # Common interest layout: classes in blocks of 4 per team; class 1 has no pool and is not used.
    pools = [make_pool(5, seed=1), None, make_pool(9, seed=2)]
    class_ids = torch.tensor([0, 0, 2, 2, 2, 0]).expand(4, 6)
    gen = torch.Generator().manual_seed(3)
    policy_ids = torch.where(
        class_ids == 0, torch.randint(5, (4, 6), generator=gen), torch.randint(9, (4, 6), generator=gen)
    )
    obs = torch.randn(4, 6, 16, generator=gen)
    expected = reference_actions(pools, obs, class_ids, policy_ids)
    torch.testing.assert_close(forward_slots(pools, obs, class_ids, policy_ids), expected, atol=ATOL, rtol=0)


def test_gathered_reused_for_many_steps_equals_fresh_evaluation():
    pools = [make_pool(6, seed=c) for c in range(3)]
    gen = torch.Generator().manual_seed(0)
    class_ids = torch.randint(3, (5, 12), generator=gen)
    policy_ids = torch.randint(6, (5, 12), generator=gen)
    policies = gather_slots(pools, class_ids, policy_ids)
    for _ in range(5):
        obs = torch.randn(5, 12, 16, generator=gen)
        assert torch.equal(policies(obs), forward_slots(pools, obs, class_ids, policy_ids))
    one = pools[0].gather(policy_ids % 6)
    for _ in range(3):
        obs = torch.randn(5, 12, 16, generator=gen)
        assert torch.equal(one(obs), pools[0](obs, policy_ids % 6))


@pytest.mark.slow
def test_compiled_forward_equals_eager():
    """GatheredPolicies(compile=True) evaluates the same actor through torch.compile: equal to float tolerance."""
    pools = [make_pool(6, seed=c) for c in range(3)]
    gen = torch.Generator().manual_seed(0)
    class_ids = torch.randint(3, (5, 12), generator=gen)
    policy_ids = torch.randint(6, (5, 12), generator=gen)
    policies = gather_slots(pools, class_ids, policy_ids)
    assert policies.compile is False
    for _ in range(3):
        obs = torch.randn(5, 12, 16, generator=gen)
        policies.compile = False
        eager = policies(obs)
        policies.compile = True
        torch.testing.assert_close(policies(obs), eager, rtol=1e-5, atol=1e-6)
    obs = torch.randn(4, 5, 12, 16, generator=gen)  # leading dims work compiled too
    torch.testing.assert_close(policies(obs), forward_slots(pools, obs, class_ids, policy_ids), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("in_order", [True, False])
def test_functional_form_equals_the_call(in_order):
    """GatheredPolicies.functional(): a pure (fn, tensors) form, the same function as the call (eager here)."""
    pools = [make_pool(6, seed=c) for c in range(3)]
    gen = torch.Generator().manual_seed(2)
    class_ids = torch.arange(12).remainder(3).expand(5, 12) if not in_order else torch.zeros(5, 12, dtype=torch.long)
    policy_ids = torch.randint(6, (5, 12), generator=gen)
    policies = gather_slots(pools, class_ids, policy_ids)
    assert (policies.order is None) == in_order
    fn, args = policies.functional()
    obs = torch.randn(5, 12, 16, generator=gen)
    torch.testing.assert_close(fn(obs, *args), policies(obs), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(fn(obs, *args), reference_actions(pools, obs, class_ids, policy_ids), rtol=1e-5, atol=1e-6)


def test_leading_dims_share_the_gathered_weights():
    pools = [make_pool(4, seed=c) for c in range(2)]
    gen = torch.Generator().manual_seed(1)
    class_ids = torch.randint(2, (3, 4), generator=gen)
    policy_ids = torch.randint(4, (3, 4), generator=gen)
    policies = gather_slots(pools, class_ids, policy_ids)
    obs = torch.randn(7, 2, 3, 4, 16, generator=gen)  # (T, extra, num_envs, slots, obs_dim)
    got = policies(obs)
    assert got.shape == (7, 2, 3, 4, 3)
    for t in range(7):
        for e in range(2):
            torch.testing.assert_close(got[t, e], policies(obs[t, e]), atol=ATOL, rtol=0)


def test_gathered_is_a_copy_of_the_pool():
    pool = make_pool(3)
    policy_ids = torch.tensor([[0, 1, 2]])
    obs = torch.randn(1, 3, 16)
    policies = pool.gather(policy_ids)
    before = policies(obs)
    pool.set_flat([0, 1, 2], torch.zeros(3, pool.num_params))
    assert torch.equal(policies(obs), before)
    assert torch.equal(pool(obs, policy_ids), torch.zeros(1, 3, 3))


def test_out_buffers_are_reused_and_give_fresh_results():
    pools = [make_pool(8, seed=c) for c in range(3)]
    gen = torch.Generator().manual_seed(2)
    obs = torch.randn(4, 6, 16, generator=gen)
    first = gather_slots(
        pools, torch.randint(3, (4, 6), generator=gen), torch.randint(8, (4, 6), generator=gen)
    )
    buffer = first.weights[1].data_ptr()
    class_ids, policy_ids = torch.randint(3, (4, 6), generator=gen), torch.randint(8, (4, 6), generator=gen)
    again = gather_slots(pools, class_ids, policy_ids, out=first)
    assert again is first and again.weights[1].data_ptr() == buffer
    assert torch.equal(again(obs), gather_slots(pools, class_ids, policy_ids)(obs))
    single = pools[1].gather(policy_ids, out=first)
    assert torch.equal(single(obs), pools[1](obs, policy_ids))
    with pytest.raises(ValueError, match="out"):
        pools[1].gather(policy_ids[:2], out=first)


@pytest.mark.gpu
def test_cuda_pool_forward_equals_cpu_modules():
    pools_cpu = [make_pool(10, seed=c, hidden_dim=64) for c in range(3)]
    pools_gpu = []
    for pool in pools_cpu:
        gpu = PolicyPool(pool.cfg, 4, device="cuda")
        gpu.add(pool.params)
        pools_gpu.append(gpu)
    gen = torch.Generator().manual_seed(0)
    class_ids = torch.randint(3, (8, 12), generator=gen)
    policy_ids = torch.randint(10, (8, 12), generator=gen)
    obs = torch.randn(8, 12, 16, generator=gen)
    got = forward_slots(pools_gpu, obs.cuda(), class_ids.cuda(), policy_ids.cuda())
    assert got.device.type == "cuda"
    expected = reference_actions(pools_cpu, obs, class_ids, policy_ids)
    # TF32 may be enabled for CUDA matmuls; allow its precision.
    torch.testing.assert_close(
        got.cpu(), expected, atol=1e-3 if torch.backends.cuda.matmul.allow_tf32 else 1e-5, rtol=0
    )


# ---------------------------------------------------------------------------------------------- storage


def test_seeded_init_is_deterministic_and_seed_dependent():
    a, b, c = make_pool(5, seed=7), make_pool(5, seed=7), make_pool(5, seed=8)
    assert torch.equal(a.get_flat(range(5)), b.get_flat(range(5)))
    assert not torch.equal(a.get_flat(range(5)), c.get_flat(range(5)))


def test_init_follows_torch_linear_default_distribution():
    pool = make_pool(40, obs_dim=24, hidden_dim=64)
    params = pool.params
    for fan_in, key in [
        (24, ("module", "0", "weight")),
        (64, ("module", "2", "weight")),
        (64, ("module", "6", "bias")),
    ]:
        values = params[key]
        bound = fan_in**-0.5
        assert values.abs().max() <= bound
        assert values.abs().max() > 0.99 * bound
        # Uniform(-b, b) has std b / sqrt(3); the sample has >= 120 values.
        assert abs(values.std().item() - bound / 3**0.5) < 0.1 * bound
    all_distinct = pool.get_flat(range(40))
    assert torch.unique(all_distinct, dim=0).shape[0] == 40


def test_flat_round_trip_through_pool_is_exact():
    pool = make_pool(2)
    flat = torch.randn(3, pool.num_params)
    expected = flat.clone()
    ids = pool.add(flat)
    assert ids.tolist() == [2, 3, 4]
    assert torch.equal(pool.get_flat(ids), flat)
    flat.add_(1.0)  # the pool holds a copy
    assert torch.equal(pool.get_flat(ids), expected)
    pool.set_flat(3, flat[0])
    assert torch.equal(pool.get_flat([3]), flat[:1])


def test_params_round_trip_and_to_module():
    pool = make_pool(4)
    params = pool.get_params([1, 3])
    assert params.batch_size == (2,)
    ids = pool.add(params)
    assert torch.equal(pool.get_flat(ids), pool.get_flat([1, 3]))
    actor = make_actor(pool.cfg)
    pool.get(2).to_module(actor)
    assert torch.equal(module_to_flat(actor), pool.get_flat(2)[0])
    obs = torch.randn(3, 16)
    out = actor(TensorDict({keys.OBSERVATION: obs}, batch_size=[3]))[keys.ACTION]
    torch.testing.assert_close(out, pool(obs, torch.full((3,), 2)), atol=ATOL, rtol=0)


def test_module_round_trip_through_pool():
    pool = make_pool(1)
    actor = make_actor(pool.cfg)
    new = pool.from_module(actor)
    assert new == 1 and len(pool) == 2
    copy = pool.as_module(new)
    assert torch.equal(module_to_flat(copy), module_to_flat(actor))
    target = make_actor(pool.cfg)
    assert pool.load_module(0, target) is target
    assert torch.equal(module_to_flat(target), pool.get_flat(0)[0])
    with pytest.raises(ValueError, match="module"):
        pool.from_module(make_actor(ActorConfig(24, hidden_dim=16)))


def test_capacity_doubles_and_keeps_entries():
    pool = make_pool(2, capacity=2)
    before = pool.get_flat([0, 1])
    pool.add(torch.randn(pool.num_params))
    assert pool.capacity == 4 and len(pool) == 3
    pool.add(torch.randn(6, pool.num_params))
    assert pool.capacity == 9 and len(pool) == 9
    assert torch.equal(pool.get_flat([0, 1]), before)


def test_state_dict_round_trip(tmp_path):
    pool = make_pool(5)
    pool.add(torch.randn(pool.num_params))
    torch.save(pool.state_dict(), tmp_path / "pool.pt")
    state = torch.load(tmp_path / "pool.pt", weights_only=True)
    other = PolicyPool(pool.cfg, 1, generator=torch.Generator())
    other.load_state_dict(state)
    assert len(other) == 6
    assert torch.equal(other.get_flat(range(6)), pool.get_flat(range(6)))
    assert torch.equal(other.init_random(1), pool.init_random(1))
    assert torch.equal(other.get_flat(6), pool.get_flat(6))
    with pytest.raises(ValueError, match="state"):
        PolicyPool(ActorConfig(24, hidden_dim=16), 1).load_state_dict(state)


def test_ids_accept_ints_sequences_and_tensors_only():
    pool = make_pool(4)
    expected = pool.get_flat(torch.tensor([3, 1]))
    assert torch.equal(pool.get_flat([3, 1]), expected)
    assert torch.equal(pool.get_flat((3, 1)), expected)
    assert torch.equal(pool.get_flat(3), expected[:1])
    for bad in (1.0, [1, 2.0], True, torch.tensor([[0, 1]])):
        with pytest.raises(ValueError, match="ids"):
            pool.get_flat(bad)


# ---------------------------------------------------------------------------------------------- bad input


def test_policy_ids_out_of_range_raise():
    pool = make_pool(3)
    obs = torch.randn(2, 4, 16)
    for bad in (torch.full((2, 4), 3), torch.full((2, 4), -1)):
        with pytest.raises(ValueError, match="policy_ids"):
            pool(obs, bad)
    with pytest.raises(ValueError, match="policy_ids"):
        pool(obs, torch.zeros(2, 4))  # float ids
    with pytest.raises(ValueError, match="ids"):
        pool.get_flat([0, 5])


def test_multiclass_bad_ids_raise():
    pools = [make_pool(3, seed=0), make_pool(2, seed=1), None]
    obs = torch.randn(1, 3, 16)
    with pytest.raises(ValueError, match=r"policy_ids \(class 1\)"):
        forward_slots(pools, obs, torch.tensor([[0, 1, 1]]), torch.tensor([[2, 1, 2]]))
    with pytest.raises(ValueError, match="class_ids"):
        forward_slots(pools, obs, torch.tensor([[0, 2, 1]]), torch.tensor([[0, 0, 0]]))
    with pytest.raises(ValueError, match="class_ids"):
        forward_slots(pools, obs, torch.tensor([[0, 3, 1]]), torch.tensor([[0, 0, 0]]))
    with pytest.raises(ValueError, match="policy_ids"):
        forward_slots(pools, obs, torch.tensor([[0, 1, 1]]), torch.tensor([[0, 0]]))


def test_wrong_observation_size_raises_naming_obs():
    pools = [make_pool(3), make_pool(3)]
    ids = torch.zeros(2, 3, dtype=torch.long)
    with pytest.raises(ValueError, match="obs"):
        pools[0](torch.randn(2, 3, 24), ids)
    with pytest.raises(ValueError, match="obs"):
        forward_slots(pools, torch.randn(2, 3, 24), ids, ids)
    with pytest.raises(ValueError, match="obs"):
        pools[0].gather(ids)(torch.randn(3, 2, 16))  # slot shape mismatch


def test_pools_of_different_obs_size_raise():
    pools = [make_pool(3, obs_dim=16), make_pool(3, obs_dim=24)]
    class_ids = torch.tensor([[0, 1]])
    with pytest.raises(ValueError, match="pools"):
        gather_slots(pools, class_ids, torch.zeros_like(class_ids))


def test_bad_additions_raise_and_leave_the_pool_unchanged():
    pool = make_pool(2)
    bad = torch.randn(2, pool.num_params)
    bad[1, 5] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        pool.add(bad)
    with pytest.raises(ValueError, match="params_or_flat"):
        pool.add(torch.randn(2, pool.num_params + 1))
    wrong = PolicyPool(ActorConfig(24, hidden_dim=16), 1)
    wrong.init_random(1)
    with pytest.raises(ValueError, match="params_or_flat"):
        pool.add(wrong.params)
    with pytest.raises(ValueError, match="distinct"):
        pool.set_flat([0, 0], torch.randn(2, pool.num_params))
    with pytest.raises(ValueError, match="flat"):
        pool.set_flat([0, 1], torch.randn(3, pool.num_params))
    assert len(pool) == 2


def test_bad_constructor_arguments_raise():
    with pytest.raises(ValueError, match="capacity"):
        PolicyPool(ActorConfig(16), 0)
    with pytest.raises(TypeError, match="cfg"):
        PolicyPool({"obs_dim": 16}, 4)
    with pytest.raises(ValueError, match="n"):
        PolicyPool(ActorConfig(16), 4).init_random(0)


# ---------------------------------------------------------------------------------------------- TorchRL


def test_team_actor_drives_env_rollout_and_records_policy_ids():
    env = make_env("common_interest_mining", num_envs=2, seed=0)
    obs_dim = env.config.obs_dim
    pools = [make_pool(4, obs_dim=obs_dim, seed=c) for c in range(3)]
    class_ids = env.reset()[keys.AGENT_CLASS]
    policy_ids = torch.randint(4, class_ids.shape, generator=torch.Generator().manual_seed(0))
    actor = TeamActor(pools, class_ids, policy_ids)
    td = env.rollout(4, actor, break_when_any_done=False)  # (num_envs, T, ...)
    assert torch.equal(td[keys.POLICY_ID], policy_ids.unsqueeze(1).expand(-1, 4, -1))
    obs = td[keys.OBSERVATION].transpose(0, 1)  # (T, num_envs, team_size, obs_dim)
    expected = forward_slots(pools, obs, class_ids, policy_ids).transpose(0, 1)
    assert isinstance(actor.policies, GatheredPolicies)
    torch.testing.assert_close(td[keys.ACTION], expected, atol=ATOL, rtol=0)


def test_subset_preallocates_capacity_and_copies():
    pool = PolicyPool(ActorConfig(obs_dim=24), 4, generator=torch.Generator().manual_seed(0))
    ids = pool.init_random(6)
    sub = pool.subset(ids[[4, 1]], capacity=5)
    assert len(sub) == 2 and sub.capacity == 5
    assert torch.equal(sub.get_flat([0, 1]), pool.get_flat(ids[[4, 1]]))
    before = sub._params
    sub.add(pool.get_flat(ids[:3]))
    assert sub._params is before  # filled the reserved rows, no regrowth
    assert torch.equal(sub.get_flat([2, 3, 4]), pool.get_flat(ids[:3]))
    with pytest.raises(ValueError, match="capacity"):
        pool.subset(ids[:3], capacity=2)


def test_derive_keeps_entries_then_copies():
    pool = PolicyPool(ActorConfig(obs_dim=24), 4, generator=torch.Generator().manual_seed(0))
    ids = pool.init_random(6)
    keep, copies = ids[[1, 3, 4]], ids[[3, 0, 3, 5]]  # repeats allowed; 0 and 5 are not kept
    new = pool.derive(keep, copies)
    assert len(new) == 7 and new.capacity == 7 and new.generator is pool.generator
    assert torch.equal(new.flat, pool.get_flat(torch.cat([keep, copies])))
    new.flat[3:] += 1.0  # the mutation writes through the live view
    assert torch.equal(new.get_flat([3, 4, 5, 6]), pool.get_flat(copies) + 1.0)
    assert torch.equal(pool.get_flat(copies), pool.get_flat(ids[[3, 0, 3, 5]]))  # the source is untouched
    only_copies = pool.derive(torch.zeros(0, dtype=torch.long), ids[[2]])
    assert len(only_copies) == 1 and torch.equal(only_copies.flat, pool.get_flat(ids[[2]]))
    assert len(pool.derive(keep, [])) == 3
    with pytest.raises(ValueError, match="copies"):
        pool.derive(keep, [6])


def test_finite_check_is_exact_when_sums_overflow():
    pool = PolicyPool(ActorConfig(obs_dim=24), 2)
    huge = torch.full((1, pool.num_params), 3e38)  # finite, but every layer's sum overflows to inf
    pool.add(huge)
    assert len(pool) == 1
    bad = huge.clone()
    bad[0, 7] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        pool.add(bad)
