"""Populations of actors, one :class:`PolicyPool` per agent class, evaluated in one vectorized call.

A pool stores all its policies in one ``(capacity, P)`` flat buffer, seen as a stacked parameter TensorDict of
leading size ``capacity`` with the keys of ``TensorDict.from_module(make_actor(cfg))`` whose leaves are views of
that buffer (layout: :mod:`daim_torchrl.policies.flat`), so flat reads and writes are one copy each; all
conversions to and from flat vectors go through :mod:`daim_torchrl.policies.flat`. Evaluation gathers the
slots' weights once (:meth:`PolicyPool.gather`; the batched forward is :mod:`daim_torchrl.policies.gathered`).
"""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule

from daim_torchrl.policies.actor import ActorConfig, layer_dims, layer_keys, make_actor
from daim_torchrl.policies.flat import (
    flat_to_module,
    flat_to_params,
    module_to_flat,
    params_template,
)
from daim_torchrl.policies.gathered import GatheredPolicies, GroupedSlots, _buffers, _finish

IdsLike = int | Sequence[int] | torch.Tensor


def _is_integer(t: torch.Tensor) -> bool:
    return not (t.dtype.is_floating_point or t.dtype.is_complex or t.dtype == torch.bool)


def _check_index_tensor(ids: Any, name: str) -> torch.Tensor:
    if not isinstance(ids, torch.Tensor) or not _is_integer(ids):
        got = ids.dtype if isinstance(ids, torch.Tensor) else type(ids).__name__
        raise ValueError(f"{name} must be an integer tensor, got {got}")
    return ids


def _check_obs_dim(obs: Any, obs_dim: int) -> None:
    if not isinstance(obs, torch.Tensor) or obs.dim() < 1 or obs.shape[-1] != obs_dim:
        shape = tuple(obs.shape) if isinstance(obs, torch.Tensor) else type(obs).__name__
        raise ValueError(f"obs must have last dimension obs_dim={obs_dim} (the pools' actors), got {shape}")


def _all_finite(tensors) -> bool:
    """True when every element of every tensor is finite.

    A sum is finite exactly when no element is NaN or inf, unless finite elements overflow it; only then is the
    (slower, boolean) ``isfinite`` check run.
    """
    tensors = list(tensors)
    if bool(torch.isfinite(torch.stack([t.sum() for t in tensors])).all()):
        return True
    return all(bool(torch.isfinite(t).all()) for t in tensors)


class PolicyPool:
    """All policies of one agent class, as one stacked parameter TensorDict with a vectorized forward.

    Entries are addressed by int64 ids ``0 .. len(pool) - 1`` in order of addition; they are never removed, so an
    id stays valid (archives and teams refer to policies by id; where a policy came from is the run's
    :class:`~daim_torchrl.lineage.Lineage`, by uid). When an addition does not fit, the storage grows to
    ``max(2 * capacity, needed)``: ``capacity`` is only the initial allocation.

    Args:
        cfg: architecture of every policy in the pool.
        capacity: initial number of entries allocated (grows by doubling).
        device: device of the parameters, and of ids returned and observations evaluated.
        generator: source of randomness for :meth:`init_random`; the same seed gives the same pool. ``None``
            uses torch's global RNG.

    Attributes:
        cfg: as given.
        device: as given.
        generator: as given.
        num_params: P, the length of one policy's flat vector.

    Examples:
        >>> import torch
        >>> from daim_torchrl.policies import ActorConfig, PolicyPool, module_to_flat
        >>> pool = PolicyPool(ActorConfig(obs_dim=24), 8, generator=torch.Generator().manual_seed(0))
        >>> ids = pool.init_random(5)
        >>> child = pool.add(pool.get_flat(ids[:1]) + 0.01)
        >>> len(pool), child.tolist()
        (6, [5])
        >>> policy_ids = torch.randint(len(pool), (100, 12))  # 100 teams, 12 slots
        >>> policies = pool.gather(policy_ids)  # once per episode
        >>> policies(torch.randn(100, 12, 24)).shape  # every step
        torch.Size([100, 12, 3])
        >>> actor = pool.as_module(2)  # a TensorDictModule holding a copy of policy 2
        >>> torch.equal(module_to_flat(actor), pool.get_flat(2)[0])
        True
    """

    def __init__(
        self,
        cfg: ActorConfig,
        capacity: int,
        *,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
    ) -> None:
        if not isinstance(cfg, ActorConfig):
            raise TypeError(f"cfg must be an ActorConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self._layer_keys = layer_keys(cfg)
        self._setup(params_template(cfg, device=device), capacity, device, generator)

    def _setup(
        self, template: TensorDict, capacity: int, device: torch.device | str, generator: torch.Generator | None
    ) -> None:
        """The storage of any architecture: ``template`` is one policy's zero parameter TensorDict (``batch_size=[]``)."""
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be an integer >= 1, got {capacity!r}")
        self.device = torch.device(device)
        self.generator = generator
        self._template = template.to(self.device)
        self.num_params = sum(leaf.numel() for leaf in self._template.values(True, True))
        self._flat, self._params = self._alloc(capacity)
        self._size = 0

    def empty(self, capacity: int = 1) -> PolicyPool:
        """A new empty pool of this architecture, sharing this pool's generator (``capacity`` entries allocated)."""
        return PolicyPool(self.cfg, capacity, device=self.device, generator=self.generator)

    def architecture(self) -> dict[str, Any]:
        """What a checkpoint records of the architecture (:meth:`state_dict` ``"cfg"``): the ActorConfig's fields."""
        return dataclasses.asdict(self.cfg)

    # ------------------------------------------------------------------ storage
    def _alloc(self, n: int) -> tuple[torch.Tensor, TensorDict]:
        """Uninitialised storage for ``n`` entries (rows past ``len(self)`` are never read): one ``(n, P)`` flat
        buffer, and the stacked parameter TensorDict whose leaves are views of it (so flat reads and writes, the
        mutation's and the archives' currency, are one copy each)."""
        flat = torch.empty(n, self.num_params, device=self.device)
        return flat, flat_to_params(flat, self._template, copy=False)

    def __len__(self) -> int:
        return self._size

    @property
    def capacity(self) -> int:
        """Entries currently allocated (``>= len(self)``)."""
        return self._params.batch_size[0]

    @property
    def params(self) -> TensorDict:
        """Stacked parameters of all entries, ``batch_size=(len(self),)``: a live view, valid until the next growth."""
        return self._params[: self._size]


    def _reserve(self, n: int) -> None:
        needed = self._size + n
        if needed <= self.capacity:
            return
        new_capacity = max(2 * self.capacity, needed)
        flat, params = self._alloc(new_capacity)
        flat[: self._size] = self._flat[: self._size]
        self._flat, self._params = flat, params

    def _check_ids(self, ids: torch.Tensor, name: str) -> torch.Tensor:
        ids = _check_index_tensor(ids, name).to(device=self.device, dtype=torch.int64)
        if ids.numel() and bool(((ids < 0) | (ids >= self._size)).any()):
            raise ValueError(
                f"{name} must be in [0, {self._size}) (the pool's entries), got values in "
                f"[{int(ids.min())}, {int(ids.max())}]"
            )
        return ids

    def _as_index(self, ids: IdsLike, name: str = "ids") -> torch.Tensor:
        """``ids`` as a validated ``(n,)`` int64 tensor on the pool's device."""
        if not isinstance(ids, torch.Tensor):
            items = list(ids) if isinstance(ids, Sequence) else [ids]
            if any(isinstance(i, bool) or not hasattr(i, "__index__") for i in items):
                raise ValueError(f"{name} must be an int, a sequence of ints or a 1-D tensor, got {ids!r}")
            ids = torch.tensor([operator.index(i) for i in items], dtype=torch.int64)
        ids = self._check_ids(ids, name)
        if ids.dim() > 1:
            raise ValueError(
                f"{name} must be an int, a sequence of ints or a 1-D tensor, got shape {tuple(ids.shape)}"
            )
        return ids.reshape(-1)

    def _validated(self, value: TensorDictBase | torch.Tensor, name: str) -> TensorDictBase | torch.Tensor:
        """``value`` (TensorDict (n, ...) / () or flat (n, P) / (P,)), checked, as a detached (n, ...) TensorDict or
        (n, P) flat tensor on the pool's device: what :meth:`_store` writes."""
        if isinstance(value, TensorDictBase):
            params = value.detach()
            if params.batch_dims == 0:
                params = params.unsqueeze(0)
            if params.batch_dims != 1:
                raise ValueError(f"{name} must have batch_size (n,) or (), got {tuple(value.batch_size)}")
            expected = {k: tuple(v.shape) for k, v in self._template.items(True, True)}
            got = {k: tuple(v.shape[1:]) for k, v in params.items(True, True)}
            if got != expected:
                raise ValueError(
                    f"{name} does not match the actor's parameters: expected {expected}, got {got}"
                )
            params = params.to(self.device)
        elif isinstance(value, torch.Tensor):
            flat = value.detach()
            if flat.dim() == 1:
                flat = flat.unsqueeze(0)
            if flat.dim() != 2 or flat.shape[1] != self.num_params or not flat.dtype.is_floating_point:
                raise ValueError(
                    f"{name} must be a float tensor of shape (n, {self.num_params}) or ({self.num_params},), "
                    f"got {flat.dtype} {tuple(value.shape)}"
                )
            flat = flat.to(self.device)
            if not _all_finite([flat]):
                raise ValueError(f"{name} holds non-finite parameters")
            return flat
        else:
            raise TypeError(f"{name} must be a TensorDict or a tensor, got {type(value).__name__}")
        if not _all_finite(params.values(True, True)):
            raise ValueError(f"{name} holds non-finite parameters")
        return params

    def add(self, params_or_flat: TensorDictBase | torch.Tensor) -> torch.Tensor:
        """Append one or many policies.

        Args:
            params_or_flat: stacked parameters, a TensorDict with ``batch_size`` ``(n,)`` (or ``()`` for one)
                keyed like :attr:`params`, or flat vectors ``(n, P)`` (or ``(P,)``). Copied.

        Returns:
            ``(n,)`` int64 ids of the new entries.

        Raises:
            ValueError: wrong shape or keys, or non-finite values.
        """
        value = self._validated(params_or_flat, "params_or_flat")
        n = value.shape[0]
        self._reserve(n)
        start = self._size
        self._store(slice(start, start + n), value)
        self._size += n
        return torch.arange(start, start + n, device=self.device)

    def init_random(self, n: int) -> torch.Tensor:
        """Append ``n`` freshly initialised policies, drawn from :attr:`generator`.

        Same distribution as ``torch.nn.Linear``'s default initialisation: every weight and bias of a layer with
        ``fan_in`` inputs uniform in ``[-1/sqrt(fan_in), 1/sqrt(fan_in)]``.

        Returns:
            ``(n,)`` int64 ids of the new entries.
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        g = self.generator
        gen_device = g.device if g is not None else self.device
        params = self._template.expand(n).clone()
        for (wk, bk), (fan_in, fan_out) in zip(self._layer_keys, layer_dims(self.cfg), strict=True):
            bound = 1.0 / math.sqrt(fan_in)
            for key, shape in ((wk, (n, fan_out, fan_in)), (bk, (n, fan_out))):
                value = torch.empty(shape, device=gen_device).uniform_(-bound, bound, generator=g)
                params.set_(key, value.to(self.device))
        return self.add(params)

    def get_flat(self, ids: IdsLike) -> torch.Tensor:
        """``(n, P)`` copy of the flat vectors of ``ids`` (an int, a sequence of ints or ``(n,)``)."""
        return self._flat.index_select(0, self._as_index(ids))

    def set_flat(self, ids: IdsLike, flat: torch.Tensor) -> None:
        """Overwrite entries ``ids`` (n distinct) with flat vectors ``(n, P)`` (or ``(P,)`` for one id)."""
        self._set(ids, flat, "flat")

    def get_params(self, ids: IdsLike) -> TensorDict:
        """Copy of the stacked parameters of ``ids``, ``batch_size=(n,)``."""
        return self._params[self._as_index(ids)]

    def set_params(self, ids: IdsLike, params: TensorDictBase) -> None:
        """Overwrite entries ``ids`` (n distinct) with stacked parameters ``(n, ...)``."""
        self._set(ids, params, "params")

    def _set(self, ids: IdsLike, value: TensorDictBase | torch.Tensor, name: str) -> None:
        idx = self._as_index(ids)
        if idx.unique().numel() != idx.numel():
            raise ValueError(f"ids must be distinct, got {idx.tolist()}")
        value = self._validated(value, name)
        if value.shape[0] != idx.numel():
            raise ValueError(f"{name} holds {value.shape[0]} policies for {idx.numel()} ids")
        self._store(idx, value)

    def _store(self, rows: slice | torch.Tensor, value: TensorDictBase | torch.Tensor) -> None:
        """Write :meth:`_validated` entries into ``rows`` of the storage: flat vectors in one contiguous copy."""
        if isinstance(value, torch.Tensor):
            self._flat[rows] = value
        else:
            self._params[rows] = value

    def get(self, id: int) -> TensorDict:
        """Copy of one policy's parameters, ``batch_size=()``: ``pool.get(i).to_module(actor)`` loads it."""
        return self._params[int(self._as_index(id)[0])].clone()

    # ------------------------------------------------------------------ modules
    def load_module(self, id: int, module: torch.nn.Module) -> torch.nn.Module:
        """Copy policy ``id``'s weights into ``module`` (an actor of this architecture) in place; returns it."""
        return flat_to_module(self.get_flat(id)[0], module)

    def from_module(self, module: torch.nn.Module) -> int:
        """Append a copy of ``module``'s weights (an actor of this architecture); returns the new id."""
        flat = module_to_flat(module)
        if flat.numel() != self.num_params:
            raise ValueError(f"module has {flat.numel()} parameters, this pool's actor has {self.num_params}")
        return int(self.add(flat)[0])

    def as_module(self, id: int) -> TensorDictModule:
        """A new actor (:func:`~daim_torchrl.policies.actor.make_actor`) holding a copy of policy ``id``."""
        return self.load_module(id, make_actor(self.cfg, device=self.device))  # type: ignore[return-value]

    # ------------------------------------------------------------------ evaluation
    def _gather_into(
        self, ids: torch.Tensor, weights: list[torch.Tensor], biases: list[torch.Tensor], start: int = 0
    ) -> None:
        """Copy the layers of ``ids`` (n,) (unchecked) into rows ``start : start + n`` of the buffers."""
        stop = start + ids.numel()
        for (wk, bk), w, b in zip(self._layer_keys, weights, biases, strict=True):
            torch.index_select(self._params.get(wk), 0, ids, out=w[start:stop])
            torch.index_select(self._params.get(bk), 0, ids, out=b[start:stop])

    def gather(self, policy_ids: torch.Tensor, *, out: GatheredPolicies | None = None) -> GatheredPolicies:
        """Gather the weights of an assignment of policies to slots, once.

        Args:
            policy_ids: ``(*slot_shape)`` int64 ids into this pool, e.g. ``(num_envs, team_size)``.
            out: an earlier result with the same number of slots and architecture, whose buffers are overwritten
                and which is returned (saves the allocation when a rollout gathers every episode).

        Returns:
            A :class:`GatheredPolicies` mapping obs ``(..., *slot_shape, obs_dim)`` to actions
            ``(..., *slot_shape, action_dim)``; a copy, unaffected by later changes to the pool.
        """
        ids = self._check_ids(policy_ids, "policy_ids")
        weights, biases = _buffers(ids.numel(), layer_dims(self.cfg), self.device, out)
        self._gather_into(ids.reshape(-1), weights, biases)
        return _finish(out, weights, biases, ids.shape, None)

    def forward(self, obs: torch.Tensor, policy_ids: torch.Tensor) -> torch.Tensor:
        """Evaluate each slot with its own policy: ``self.gather(policy_ids)(obs)``.

        Args:
            obs: ``(..., *slot_shape, obs_dim)``, e.g. ``(num_envs, n_slots, obs_dim)``.
            policy_ids: ``(*slot_shape)`` int64 ids into this pool.

        Returns:
            ``(..., *slot_shape, action_dim)`` actions in [-1, 1].
        """
        _check_obs_dim(obs, self.cfg.obs_dim)
        return self.gather(policy_ids)(obs)

    __call__ = forward

    def subset(self, ids: IdsLike, *, capacity: int | None = None) -> PolicyPool:
        """A new pool holding copies of entries ``ids`` (in that order) as entries ``0 .. len(ids) - 1``.

        Used to compact a pool to the policies still in use. The generator is shared with this pool.

        Args:
            ids: entries to keep.
            capacity: entries to allocate (>= ``len(ids)``), so that adding to the new pool does not grow it
                again; default ``len(ids)``.
        """
        index = self._as_index(ids)
        if capacity is not None and (isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < index.numel()):
            raise ValueError(f"capacity must be an integer >= len(ids) = {index.numel()}, got {capacity!r}")
        size = index.numel() if capacity is None else capacity
        out = self.empty(max(1, size))
        if index.numel():
            torch.index_select(self._flat, 0, index, out=out._flat[: index.numel()])
            out._size = index.numel()
        return out

    def derive(self, keep: IdsLike, copies: IdsLike) -> PolicyPool:
        """A new pool holding copies of entries ``keep`` (distinct, as :meth:`subset`), then one copy of each
        entry of ``copies`` (repeats allowed).

        The mainland makes a generation with it: the kept policies, and a copy of each mutated slot's parent that
        the mutation then perturbs in place through :attr:`flat` (one copy per policy, no intermediate buffer).

        Args:
            keep: entries kept, in that order (:meth:`subset`).
            copies: entries copied after them.

        Returns:
            A pool of ``len(keep) + len(copies)`` entries sharing this pool's generator.
        """
        keep = self._as_index(keep, "keep")
        copies = self._as_index(copies, "copies")
        k, n = keep.numel(), copies.numel()
        out = self.subset(keep, capacity=k + n)
        if n:
            torch.index_select(self._flat, 0, copies, out=out._flat[k : k + n])
            out._size = k + n
        return out

    @property
    def flat(self) -> torch.Tensor:
        """``(len(self), P)`` live view of the storage (valid until the next growth).

        Writes through it change the policies in place and skip :meth:`set_flat`'s checks: the writer keeps every
        entry finite (the mainland's mutation checks the values it writes).
        """
        return self._flat[: self._size]

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """A copy of the entries as plain tensors (``torch.load(..., weights_only=True)`` reads it back).

        Returns:
            ``{"cfg": dict of the ActorConfig fields, "flat": (n, P), "generator": generator state (uint8
            tensor) or None}``.
        """
        return {
            "cfg": self.architecture(),
            "flat": self.flat.clone(),
            "generator": None if self.generator is None else self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Replace all entries (and the generator state) with those of ``state`` from :meth:`state_dict`.

        Raises:
            ValueError: ``state`` comes from a pool of another architecture, or its entries are inconsistent.
        """
        if state["cfg"] != self.architecture():
            raise ValueError(f"state holds a pool of {state['cfg']}, this pool has {self.architecture()}")
        flat = state["flat"]
        if flat.dim() != 2 or flat.shape[1] != self.num_params:
            raise ValueError(f"state['flat'] must have shape (n, {self.num_params}), got {tuple(flat.shape)}")
        value = self._validated(flat, "state['flat']")
        n = flat.shape[0]
        self._size = 0
        self._reserve(n)
        self._store(slice(0, n), value)
        self._size = n
        if self.generator is not None and state["generator"] is not None:
            self.generator.set_state(state["generator"])


def gather_slots(
    pools: Sequence[PolicyPool | None],
    class_ids: torch.Tensor,
    policy_ids: torch.Tensor,
    *,
    out: GatheredPolicies | None = None,
) -> GatheredPolicies:
    """Gather the weights of a multi-class assignment once: slot j runs ``pools[class_ids[j]]``'s policy
    ``policy_ids[j]``.

    Loops over the classes, never over slots; the result evaluates all slots of all classes in one batched
    matmul per layer, so the pools used must share one architecture (same :class:`ActorConfig` layer sizes).

    Args:
        pools: one pool per class, indexed by class id; ``None`` for a class without a pool.
        class_ids: ``(*slot_shape)`` integer class of every slot, e.g. ``(num_envs, team_size)``.
        policy_ids: ``(*slot_shape)`` integer id of every slot's policy in its class's pool.
        out: an earlier result with the same number of slots and architecture, whose buffers are overwritten
            and which is returned.

    Returns:
        A :class:`GatheredPolicies` over ``slot_shape`` (a copy of the weights).

    Raises:
        ValueError: a class id without a pool, a policy id out of range for its class, shapes that differ, or
            pools of different architectures.

    Examples:
        >>> import torch
        >>> from daim_torchrl.policies import ActorConfig, PolicyPool, gather_slots
        >>> g = torch.Generator().manual_seed(0)
        >>> pools = [PolicyPool(ActorConfig(obs_dim=24), 4, generator=g) for _ in range(3)]
        >>> for pool in pools:
        ...     _ = pool.init_random(4)
        >>> class_ids = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2]).expand(100, 12)
        >>> policies = gather_slots(pools, class_ids, torch.randint(4, (100, 12)))
        >>> policies(torch.randn(100, 12, 24)).shape
        torch.Size([100, 12, 3])
    """
    class_ids = _check_index_tensor(class_ids, "class_ids")
    policy_ids = _check_index_tensor(policy_ids, "policy_ids")
    if class_ids.shape != policy_ids.shape:
        raise ValueError(
            f"policy_ids must have the shape of class_ids {tuple(class_ids.shape)}, got {tuple(policy_ids.shape)}"
        )
    available = [c for c, pool in enumerate(pools) if pool is not None]
    if not available:
        raise ValueError("pools must hold at least one PolicyPool")
    for c in available:
        if not isinstance(pools[c], PolicyPool):
            raise TypeError(f"pools[{c}] must be a PolicyPool (or a subclass such as ModulePool) or None, "
                            f"got {type(pools[c]).__name__}")
    device = pools[available[0]].device  # type: ignore[union-attr]
    classes = class_ids.reshape(-1).to(device=device, dtype=torch.int64)
    ids = policy_ids.reshape(-1).to(device=device, dtype=torch.int64)
    if classes.numel() and bool(((classes < 0) | (classes >= len(pools))).any()):
        raise ValueError(
            f"class_ids must be in [0, {len(pools)}) (one pool per class), got {classes.unique().tolist()}"
        )
    counts = torch.bincount(classes, minlength=len(pools)).tolist()
    used = [c for c, count in enumerate(counts) if count]
    missing = [c for c in used if pools[c] is None]
    if missing:
        raise ValueError(f"class_ids refers to classes {missing}, which have no pool")
    # Rows are grouped by class: each pool copies into one contiguous block (or runs its own block of slots).
    order = torch.argsort(classes, stable=True)
    if any(pools[c].cfg is None for c in (used or available)):  # pools of other architectures: each class its own forward
        return _gather_groups(pools, ids, order, used, counts, class_ids.shape)
    ref: PolicyPool = pools[used[0] if used else available[0]]  # type: ignore[assignment]
    for c in used:
        pool: PolicyPool = pools[c]  # type: ignore[assignment]
        if layer_dims(pool.cfg) != layer_dims(ref.cfg) or pool.device != device:
            raise ValueError(
                f"pools must share one architecture and device: pools[{c}] has {pool.cfg} on {pool.device}, "
                f"pools[{used[0]}] has {ref.cfg} on {ref.device}"
            )
    weights, biases = _buffers(classes.numel(), layer_dims(ref.cfg), device, out)
    start = 0
    for c in used:
        pool = pools[c]  # type: ignore[assignment]
        count = counts[c]
        rows = ids[order[start : start + count]]
        pool._gather_into(pool._check_ids(rows, f"policy_ids (class {c})"), weights, biases, start)
        start += count
    in_order = bool((order == torch.arange(order.numel(), device=device)).all())
    return _finish(out, weights, biases, class_ids.shape, None if in_order else order)


def _gather_groups(pools, ids, order, used, counts, slot_shape) -> GroupedSlots:
    """:func:`gather_slots` for pools without the MLP kernel: one ``pool.gather`` per class present, on the slots
    ``order`` groups by class."""
    groups, start = [], 0
    for c in used:
        rows = ids[order[start : start + counts[c]]]
        groups.append(pools[c].gather(pools[c]._check_ids(rows, f"policy_ids (class {c})")))
        start += counts[c]
    return GroupedSlots(groups, [counts[c] for c in used], order, slot_shape)


def forward_slots(
    pools: Sequence[PolicyPool | None], obs: torch.Tensor, class_ids: torch.Tensor, policy_ids: torch.Tensor
) -> torch.Tensor:
    """Actions of a multi-class assignment in one call: ``gather_slots(pools, class_ids, policy_ids)(obs)``.

    Args:
        pools: one pool per class (``None`` for a class without one).
        obs: ``(..., *slot_shape, obs_dim)``.
        class_ids: ``(*slot_shape)`` integer class of every slot.
        policy_ids: ``(*slot_shape)`` integer policy id of every slot in its class's pool.

    Returns:
        ``(..., *slot_shape, action_dim)`` actions in [-1, 1].
    """
    first = next((p for p in pools if p is not None), None)
    if first is not None and first.cfg is not None:
        _check_obs_dim(obs, first.cfg.obs_dim)
    return gather_slots(pools, class_ids, policy_ids)(obs)
