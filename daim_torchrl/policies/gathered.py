"""Policies gathered per slot and evaluated in one vectorized call (the batched forward of the pools).

Evaluating an assignment of policies to agent slots gathers every slot's weights once (``PolicyPool.gather``,
``gather_slots``) into per-layer stacks ``(M, out, in)``, M the number of slots, and runs each layer as one
``torch.baddbmm`` over all slots: no Python loop over policies, slots or teams. A rollout gathers once per episode
and reuses the result for every step. It computes exactly what :func:`~daim_torchrl.policies.actor.make_actor`
computes (tests hold the two against each other).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence

import torch


def _mlp_mulsum(x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:
    """The actor on gathered weights as broadcast products summed over the input axis (for ``torch.compile``).

    Args:
        x: (M, K, in) observations of the M slots.
        params: per Linear layer the weights (M, out, in), then per layer the biases (M, out).

    Returns:
        (M, K, action_dim). The same function as the ``baddbmm`` path of :class:`GatheredPolicies`; compiled, the
        product and the sum fuse into one pass over each layer's weights.
    """
    n = len(params) // 2
    for i in range(n):
        x = (params[i].unsqueeze(1) * x.unsqueeze(2)).sum(-1) + params[n + i].unsqueeze(1)
        x = x.tanh() if i == n - 1 else x.relu()
    return x


def _slots_forward(obs: torch.Tensor, order: torch.Tensor | None, *params: torch.Tensor) -> torch.Tensor:
    """:class:`GatheredPolicies` as a pure tensor function (:meth:`GatheredPolicies.functional`).

    Args:
        obs: ``(*slot_shape, obs_dim)`` one observation per slot.
        order: ``(M,)`` row order of the gathered weights (:class:`GatheredPolicies` ``order``) or ``None``.
        params: per layer the weights ``(M, out, in)``, then per layer the biases ``(M, out)``.

    Returns:
        ``(*slot_shape, action_dim)``, through :func:`_mlp_mulsum` (meant to run under ``torch.compile``).
    """
    x = obs.reshape(-1, obs.shape[-1])  # (M, obs_dim)
    if order is not None:
        x = x.index_select(0, order)
    y = _mlp_mulsum(x.unsqueeze(1), *params).squeeze(1)  # (M, action_dim)
    if order is not None:
        y = torch.empty_like(y).index_copy_(0, order, y)
    return y.reshape(*obs.shape[:-1], y.shape[-1])


@functools.cache
def _compiled_mlp():
    """``torch.compile(_mlp_mulsum)``, built on first use (one compilation per distinct shape)."""
    return torch.compile(_mlp_mulsum, dynamic=False)


def slot_prefix(obs: torch.Tensor, slot_shape: torch.Size, obs_dim: int | None = None) -> torch.Size:
    """The leading ``prefix`` of ``obs`` ``(*prefix, *slot_shape, obs_dim)`` (``obs_dim`` checked when given);
    ValueError naming ``obs`` otherwise."""
    if not isinstance(obs, torch.Tensor):
        raise ValueError(f"obs must be a tensor, got {type(obs).__name__}")
    n = len(slot_shape)
    if (
        obs.dim() < n + 1
        or (obs_dim is not None and obs.shape[-1] != obs_dim)
        or obs.shape[obs.dim() - 1 - n : -1] != slot_shape
    ):
        last = "obs_dim" if obs_dim is None else str(obs_dim)
        raise ValueError(
            f"obs must have shape (..., {', '.join(map(str, slot_shape))}{', ' if n else ''}{last}), "
            f"got {tuple(obs.shape)}"
        )
    return obs.shape[: obs.dim() - 1 - n]


class GatheredPolicies:
    """The weights of one policy per slot, gathered once and evaluated on many observations.

    Built by :meth:`PolicyPool.gather` or :func:`gather_slots`; a rollout builds one per episode and calls it at
    every step. Computes the actor of :func:`~daim_torchrl.policies.actor.make_actor`: ReLU after every hidden
    layer, tanh after the last, each layer one ``torch.baddbmm`` over all M slots.

    Args:
        weights: per Linear layer, ``(M, out_features, in_features)`` contiguous (``nn.Linear`` layout).
        biases: per Linear layer, ``(M, out_features)``.
        slot_shape: shape of the slot assignment, ``prod(slot_shape) == M`` (e.g. ``(num_envs, team_size)``).
        order: ``(M,)`` int64 or ``None``: row r of ``weights`` belongs to flattened slot ``order[r]``
            (:func:`gather_slots` groups rows by class); ``None`` for slot order.
        compile: evaluate through ``torch.compile`` (:func:`_mlp_mulsum`, one fused pass over each layer's weights
            instead of ``baddbmm``): equal to float tolerance, about a third faster for many distinct policies on
            CPU, after a one-off compilation per shape. Can be switched later through the attribute.

    Attributes:
        slot_shape: as given.
        obs_dim: input size.
        action_dim: output size.
    """

    def __init__(
        self,
        weights: list[torch.Tensor],
        biases: list[torch.Tensor],
        slot_shape: Sequence[int],
        order: torch.Tensor | None = None,
        *,
        compile: bool = False,
    ) -> None:
        self.compile = compile
        self.weights = weights
        self.biases = biases
        self.slot_shape = torch.Size(slot_shape)
        self.order = order
        self.obs_dim = weights[0].shape[2]
        self.action_dim = weights[-1].shape[1]
        # The (M, out, in) storage read through a transposed view ran faster than an (M, in, out) copy here.
        self._mats = [w.transpose(1, 2) for w in weights]
        self._adds = [b.unsqueeze(1) for b in biases]

    @property
    def num_slots(self) -> int:
        """M, the number of slots."""
        return self.weights[0].shape[0]

    def functional(self) -> tuple[Callable[..., torch.Tensor], tuple[torch.Tensor | None, ...]]:
        """``(fn, args)`` such that ``fn(obs, *args)`` equals ``self(obs)`` for ``obs`` ``(*slot_shape, obs_dim)``.

        ``fn`` is one module-level pure tensor function and ``args`` are this object's tensors (the slot order,
        then the weights and biases), so that a caller's ``torch.compile`` can trace the policies into its own
        graph without guarding on this object: :meth:`MiningEnv.act_and_step
        <daim_torchrl.envs.mining.MiningEnv.act_and_step>` fuses them with the env's rules. Computed through
        :func:`_mlp_mulsum`, which is slow eager: meant to run compiled.
        """
        return _slots_forward, (self.order, *self.weights, *self.biases)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """Actions of every slot.

        Args:
            obs: ``(*prefix, *slot_shape, obs_dim)``; any leading ``prefix`` (e.g. time steps) shares the slots'
                weights and is evaluated in the same batched matmul.

        Returns:
            ``(*prefix, *slot_shape, action_dim)`` actions in [-1, 1].
        """
        prefix = slot_prefix(obs, self.slot_shape, self.obs_dim)
        x = obs.reshape(math.prod(prefix), self.num_slots, self.obs_dim)  # (K, M, obs_dim)
        if self.order is not None:
            x = x.index_select(1, self.order)
        x = x.transpose(0, 1)  # (M, K, obs_dim)
        if self.compile:
            x = _compiled_mlp()(x.contiguous(), *self.weights, *self.biases)
        else:
            last = len(self._mats) - 1
            for i, (w, b) in enumerate(zip(self._mats, self._adds, strict=True)):
                x = torch.baddbmm(b, x, w)
                x = x.tanh_() if i == last else x.relu_()
        y = x.transpose(0, 1)  # (K, M, action_dim)
        if self.order is not None:
            y = torch.empty_like(y).index_copy_(1, self.order, y)
        return y.reshape(*prefix, *self.slot_shape, self.action_dim)


class GroupedSlots:
    """Slots grouped by class, each group run by its own pool's gathered forward (:func:`gather_slots` for pools
    other than the MLP :class:`PolicyPool`, e.g. :class:`~daim_torchrl.policies.module_pool.ModulePool`).

    Args:
        groups: one callable per class present, mapping ``(K, count_c, obs_dim)`` to ``(K, count_c, action_dim)``.
        counts: slots per group; ``sum(counts) == M``.
        order: ``(M,)`` int64: row r of the concatenated groups belongs to flattened slot ``order[r]``.
        slot_shape: shape of the slot assignment.
    """

    def __init__(self, groups: list, counts: list[int], order: torch.Tensor, slot_shape: Sequence[int]) -> None:
        self.groups, self.counts, self.order = groups, counts, order
        self.slot_shape = torch.Size(slot_shape)

    @property
    def compile(self) -> bool:
        return any(getattr(g, "compile", False) for g in self.groups)

    @compile.setter
    def compile(self, value: bool) -> None:
        for g in self.groups:
            g.compile = value

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs`` ``(*prefix, *slot_shape, obs_dim)`` -> ``(*prefix, *slot_shape, action_dim)``."""
        prefix = slot_prefix(obs, self.slot_shape)
        x = obs.reshape(math.prod(prefix), -1, obs.shape[-1]).index_select(1, self.order)  # (K, M, obs_dim)
        y = torch.cat([g(part) for g, part in zip(self.groups, x.split(self.counts, 1), strict=True)], 1)
        y = torch.empty_like(y).index_copy_(1, self.order, y)
        return y.reshape(*prefix, *self.slot_shape, y.shape[-1])


def _buffers(
    m: int, dims: list[tuple[int, int]], device: torch.device, out: GatheredPolicies | None
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Weight ``(m, out, in)`` and bias ``(m, out)`` buffers: ``out``'s when given (checked), else new ones."""
    if out is None:
        return (
            [torch.empty(m, fan_out, fan_in, device=device) for fan_in, fan_out in dims],
            [torch.empty(m, fan_out, device=device) for _, fan_out in dims],
        )
    if not isinstance(out, GatheredPolicies):
        raise TypeError(f"out must be a GatheredPolicies or None, got {type(out).__name__}")
    expected = [(m, fan_out, fan_in) for fan_in, fan_out in dims]
    if [tuple(w.shape) for w in out.weights] != expected or out.weights[0].device != device:
        raise ValueError(
            f"out must hold {m} slots of layers {dims} on {device}, got {out.num_slots} slots of layers "
            f"{[(w.shape[2], w.shape[1]) for w in out.weights]} on {out.weights[0].device}"
        )
    return out.weights, out.biases


def _finish(
    out: GatheredPolicies | None,
    weights: list[torch.Tensor],
    biases: list[torch.Tensor],
    slot_shape: Sequence[int],
    order: torch.Tensor | None,
) -> GatheredPolicies:
    if out is None:
        return GatheredPolicies(weights, biases, slot_shape, order)
    out.slot_shape = torch.Size(slot_shape)
    out.order = order
    return out


__all__ = ["GatheredPolicies", "GroupedSlots"]
