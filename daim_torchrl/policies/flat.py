"""The one conversion point between policy modules, parameter TensorDicts and flat parameter vectors.

Mutation (the mainland), the archives and the ES operate on flat vectors; DDPG trains modules; the
:class:`~daim_torchrl.policies.pool.PolicyPool` stores stacked parameter TensorDicts. Nothing else in the package
converts between them.

Layout of a flat vector of length ``P = num_params(cfg)``: the parameters in ``module.parameters()`` order,
which is also the key order of ``TensorDict.from_module(module)`` (and of ``torch.nn.utils.parameters_to_vector``):
for the actor, ``W0 (hidden, obs_dim), b0 (hidden), W1, b1, ..., W_out (action_dim, hidden), b_out``, each
weight row-major (``weight.reshape(-1)``).

Every function here returns fresh memory (unless asked otherwise with ``flat_to_params(..., copy=False)``): a
flat vector or TensorDict never aliases the parameters it came from, and a module never ends up aliasing the vector
it was loaded from (``torch.nn.utils.vector_to_parameters`` would).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase

from daim_torchrl.policies.actor import ActorConfig, layer_dims, make_actor


def num_params(cfg: ActorConfig) -> int:
    """Number of scalar parameters P of one actor of architecture ``cfg``."""
    return sum(fan_out * fan_in + fan_out for fan_in, fan_out in layer_dims(cfg))


def params_template(cfg: ActorConfig, *, device: torch.device | str | None = None) -> TensorDict:
    """A zero-filled parameter TensorDict of one actor (``batch_size=[]``), keyed like ``from_module``."""
    params = TensorDict.from_module(make_actor(cfg, device=device))
    return params.apply(lambda p: torch.zeros(p.shape, dtype=p.dtype, device=p.device))


def params_to_flat(params: TensorDictBase) -> torch.Tensor:
    """Flatten a (stacked) parameter TensorDict.

    Args:
        params: parameter TensorDict with ``batch_size`` ``(*B)`` (usually ``(n,)``), leaves in the layout of the
            module docstring (``TensorDict.from_modules`` order).

    Returns:
        ``(*B, P)`` detached copy.
    """
    batch = params.batch_size
    leaves = [
        leaf.detach().flatten(start_dim=len(batch)) for leaf in params.values(include_nested=True, leaves_only=True)
    ]
    if not leaves:
        raise ValueError("params holds no parameters")
    return torch.cat(leaves, dim=-1)


def flat_to_params(flat: torch.Tensor, template: TensorDictBase, *, copy: bool = True) -> TensorDict:
    """Unflatten ``(*B, P)`` vectors into a parameter TensorDict keyed and ordered like ``template``.

    Args:
        flat: ``(*B, P)`` flat vectors (e.g. ``(n, P)``).
        template: any parameter TensorDict of the same architecture; its leading ``batch_size`` is ignored
            (a pool's stacked params, ``params_template(cfg)`` or ``TensorDict.from_module(actor)``).
        copy: ``True`` (default) returns contiguous leaves that never alias ``flat``. ``False`` returns reshaped
            views where possible, for a caller that copies them right away (the pool writing into its storage).

    Returns:
        TensorDict with ``batch_size=B``, on ``flat.device``.
    """
    if not isinstance(flat, torch.Tensor) or flat.dim() < 1:
        raise ValueError(f"flat must be a tensor of shape (..., P), got {type(flat).__name__}")
    shapes = {
        key: leaf.shape[template.batch_dims :]
        for key, leaf in template.items(include_nested=True, leaves_only=True)
    }
    sizes = [math.prod(s) for s in shapes.values()]
    if flat.shape[-1] != sum(sizes):
        raise ValueError(f"flat must have last dimension P={sum(sizes)}, got shape {tuple(flat.shape)}")
    batch = flat.shape[:-1]
    pieces = torch.split(flat, sizes, dim=-1)
    leaves = {
        key: piece.reshape(*batch, *shape) for (key, shape), piece in zip(shapes.items(), pieces, strict=True)
    }
    if copy:
        leaves = {key: leaf.clone(memory_format=torch.contiguous_format) for key, leaf in leaves.items()}
    return TensorDict(leaves, batch_size=batch, device=flat.device)


def module_to_flat(module: torch.nn.Module) -> torch.Tensor:
    """``(P,)`` detached copy of ``module``'s parameters in ``parameters()`` order."""
    return torch.nn.utils.parameters_to_vector(module.parameters()).detach()


def flat_to_module(flat: torch.Tensor, module: torch.nn.Module) -> torch.nn.Module:
    """Copy a ``(P,)`` vector into ``module``'s parameters in place and return ``module``.

    The parameter objects stay the same (whoever shares them, such as a TorchRL loss, sees the new values) and
    they do not alias ``flat``.
    """
    params = list(module.parameters())
    total = sum(p.numel() for p in params)
    if not isinstance(flat, torch.Tensor) or flat.shape != (total,):
        shape = tuple(flat.shape) if isinstance(flat, torch.Tensor) else type(flat).__name__
        raise ValueError(f"flat must have shape ({total},) for this module, got {shape}")
    offset = 0
    with torch.no_grad():
        for p in params:
            p.copy_(flat[offset : offset + p.numel()].view_as(p))
            offset += p.numel()
    return module
