"""The one conversion point: modules <-> parameter TensorDicts <-> flat vectors, exact and never aliasing."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from daim_torchrl.policies import (
    ActorConfig,
    flat_to_module,
    flat_to_params,
    make_actor,
    module_to_flat,
    num_params,
    params_template,
    params_to_flat,
)

CFGS = [ActorConfig(16), ActorConfig(24), ActorConfig(5, action_dim=2, hidden_dim=7, num_hidden_layers=1)]


@pytest.mark.parametrize("cfg", CFGS)
def test_num_params_counts_module_parameters(cfg):
    assert num_params(cfg) == sum(p.numel() for p in make_actor(cfg).parameters())


def test_paper_actor_sizes():
    # 16*64+64 + 2*(64*64+64) + 64*3+3
    assert num_params(ActorConfig(16)) == 9603
    assert num_params(ActorConfig(24)) == 9603 + 8 * 64


@pytest.mark.parametrize("cfg", CFGS)
def test_module_round_trip_is_exact(cfg):
    src, dst = make_actor(cfg), make_actor(cfg)
    flat = module_to_flat(src)
    assert flat.shape == (num_params(cfg),)
    assert torch.equal(flat, torch.nn.utils.parameters_to_vector(src.parameters()))
    flat_to_module(flat, dst)
    for a, b in zip(src.parameters(), dst.parameters(), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(module_to_flat(dst), flat)


def test_flat_layout_follows_from_modules_key_order():
    cfg = ActorConfig(16, hidden_dim=8)
    modules = [make_actor(cfg) for _ in range(3)]
    stacked = TensorDict.from_modules(*modules, as_module=False)
    flat = params_to_flat(stacked)
    assert flat.shape == (3, num_params(cfg))
    for row, module in zip(flat, modules, strict=True):
        assert torch.equal(row, module_to_flat(module))


@settings(max_examples=20, deadline=None)
@given(batch=st.lists(st.integers(1, 4), min_size=0, max_size=2), seed=st.integers(0, 2**16))
def test_params_round_trip_is_exact(batch, seed):
    cfg = ActorConfig(6, hidden_dim=5)
    gen = torch.Generator().manual_seed(seed)
    flat = torch.randn(*batch, num_params(cfg), generator=gen)
    params = flat_to_params(flat, params_template(cfg))
    assert params.batch_size == torch.Size(batch)
    assert torch.equal(params_to_flat(params), flat)


def test_flat_to_params_matches_module_parameters():
    cfg = ActorConfig(16, hidden_dim=8)
    actor = make_actor(cfg)
    params = flat_to_params(module_to_flat(actor), TensorDict.from_module(actor))
    assert (params == TensorDict.from_module(actor)).all()


@pytest.mark.parametrize("n", [None, 1, 3])
def test_flat_to_params_does_not_alias(n):
    cfg = ActorConfig(16, hidden_dim=8)
    flat = torch.randn(num_params(cfg)) if n is None else torch.randn(n, num_params(cfg))
    params = flat_to_params(flat, params_template(cfg))
    before = params.clone()
    flat.add_(1.0)
    assert (params == before).all()
    for leaf in params.values(True, True):
        assert leaf.is_contiguous()


def test_flat_to_module_does_not_alias_and_keeps_parameter_objects():
    cfg = ActorConfig(16, hidden_dim=8)
    actor = make_actor(cfg)
    ids_before = [id(p) for p in actor.parameters()]
    flat = torch.randn(num_params(cfg))
    expected = flat.clone()
    flat_to_module(flat, actor)
    flat.add_(1.0)
    assert torch.equal(module_to_flat(actor), expected)
    assert [id(p) for p in actor.parameters()] == ids_before


def test_module_to_flat_is_a_detached_copy():
    actor = make_actor(ActorConfig(16, hidden_dim=8))
    flat = module_to_flat(actor)
    assert not flat.requires_grad
    flat.zero_()
    assert module_to_flat(actor).abs().sum() > 0


def test_params_to_flat_is_a_copy():
    cfg = ActorConfig(16, hidden_dim=8)
    params = flat_to_params(torch.randn(2, num_params(cfg)), params_template(cfg))
    before = params.clone()
    params_to_flat(params).zero_()
    assert (params == before).all()


def test_bad_lengths_raise():
    cfg = ActorConfig(16, hidden_dim=8)
    with pytest.raises(ValueError, match="flat"):
        flat_to_params(torch.zeros(2, num_params(cfg) + 1), params_template(cfg))
    with pytest.raises(ValueError, match="flat"):
        flat_to_module(torch.zeros(num_params(cfg) - 1), make_actor(cfg))
    with pytest.raises(ValueError, match="flat"):
        flat_to_module(torch.zeros(2, num_params(cfg)), make_actor(cfg))


def test_flat_to_params_without_copy_may_share_memory():
    cfg = ActorConfig(16, hidden_dim=8)
    flat = torch.randn(num_params(cfg))
    params = flat_to_params(flat, params_template(cfg), copy=False)
    flat.zero_()
    assert all(leaf.abs().sum() == 0 for leaf in params.values(True, True))
