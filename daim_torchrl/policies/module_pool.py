"""A policy pool of any ``torch.nn.Module``: the same storage as :class:`PolicyPool`, evaluated with ``torch.vmap``.

:class:`PolicyPool` runs the paper's MLP through hand-batched ``baddbmm`` kernels. :class:`ModulePool` holds the
parameters of any module whose forward maps ``(..., obs_dim)`` observations to ``(..., action_dim)`` actions, in
the same ``(capacity, P)`` flat storage (layout: ``module.parameters()`` order, :mod:`daim_torchrl.policies.flat`),
and evaluates the gathered slots as one ``torch.vmap`` of ``torch.func.functional_call`` over the slots. Everything
that takes a pool (the mainland, ``evaluate_teams``, ``gather_slots``, the archives' flat vectors) takes one.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDict

from daim_torchrl.policies.flat import flat_to_module
from daim_torchrl.policies.gathered import slot_prefix
from daim_torchrl.policies.pool import PolicyPool


class ModuleSlots:
    """The parameters of one policy per slot, gathered once, evaluated as one ``vmap`` over the slots.

    Args:
        module: the architecture (its own parameter values are not used).
        params: ``(M, ...)`` stacked parameters, keyed ``tuple(name.split("."))`` per ``named_parameters()``.
        slot_shape: ``prod(slot_shape) == M``.
    """

    def __init__(self, module: torch.nn.Module, params: TensorDict, slot_shape: Sequence[int]) -> None:
        self.module = module
        self.params = params
        self.slot_shape = torch.Size(slot_shape)
        #: ``functional_call``'s name -> (M, ...) stacked parameter, built once per gather (not per step).
        self._by_name = {".".join(key): value for key, value in params.items(True, True)}

    @property
    def num_slots(self) -> int:
        return self.params.batch_size[0]

    @property
    def compile(self) -> bool:
        return False

    @compile.setter
    def compile(self, value: bool) -> None:
        if value:
            raise ValueError("compile_policies=True needs PolicyPool's MLP kernels; a ModulePool runs eager vmap")

    def _one(self, params: dict[str, torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(self.module, params, (obs,))

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs`` ``(*prefix, *slot_shape, obs_dim)`` -> ``(*prefix, *slot_shape, action_dim)``."""
        prefix = slot_prefix(obs, self.slot_shape)
        x = obs.reshape(-1, self.num_slots, obs.shape[-1]).transpose(0, 1)  # (M, K, obs_dim)
        y = torch.vmap(self._one)(self._by_name, x)  # (M, K, action_dim)
        return y.transpose(0, 1).reshape(*prefix, *self.slot_shape, y.shape[-1])


class ModulePool(PolicyPool):
    """All policies of one agent class for any ``nn.Module`` architecture (``TensorDict.from_module`` layout).

    Args:
        module: the architecture, copied; a forward ``(..., obs_dim) -> (..., action_dim)`` that works under
            ``torch.vmap`` (no in-place ops on its input, no data-dependent control flow). Only its parameters
            are stored per policy; its buffers are shared by every policy.
        capacity: initial number of entries (grows by doubling).
        device: device of the parameters and of evaluation.
        generator: randomness of :meth:`init_random`.

    Examples:
        >>> import torch
        >>> net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.LayerNorm(8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
        >>> pool = ModulePool(net, 4, generator=torch.Generator().manual_seed(0))
        >>> ids = pool.init_random(3)
        >>> pool.gather(torch.tensor([[0, 1], [2, 2]]))(torch.randn(5, 2, 2, 4)).shape  # (steps, teams, slots, obs)
        torch.Size([5, 2, 2, 2])
    """

    cfg = None

    def __init__(
        self,
        module: torch.nn.Module,
        capacity: int,
        *,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
    ) -> None:
        if not isinstance(module, torch.nn.Module):
            raise TypeError(f"module must be a torch.nn.Module, got {type(module).__name__}")
        named = list(module.named_parameters())
        if not named:
            raise ValueError("module has no parameters")
        self.module = copy.deepcopy(module).to(device).requires_grad_(False).eval()
        template = TensorDict(
            {tuple(name.split(".")): torch.zeros(p.shape, dtype=p.dtype) for name, p in named}, batch_size=[]
        )
        self._setup(template, capacity, device, generator)

    def empty(self, capacity: int = 1) -> ModulePool:
        return ModulePool(self.module, capacity, device=self.device, generator=self.generator)

    def architecture(self) -> dict[str, Any]:
        """The module's class and its parameters' names and shapes (what a checkpoint is checked against)."""
        shapes = [[".".join(k), list(v.shape)] for k, v in self._template.items(True, True)]
        return {"module": type(self.module).__qualname__, "parameters": shapes}

    def init_random(self, n: int) -> torch.Tensor:
        """Append ``n`` policies initialised by the module's own ``reset_parameters`` (every submodule that has
        one), each under a torch seed drawn from :attr:`generator`: the same generator state gives the same pool.

        One module reset per policy (a Python loop over ``n``, at initialisation only).
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        seeds = torch.randint(2**62, (n,), generator=self.generator).tolist()
        module = copy.deepcopy(self.module).cpu()
        flats = []
        for seed in seeds:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                for sub in module.modules():
                    if hasattr(sub, "reset_parameters"):
                        sub.reset_parameters()
            flats.append(torch.nn.utils.parameters_to_vector(module.parameters()).detach())
        return self.add(torch.stack(flats).to(self.device))

    def as_module(self, id: int) -> torch.nn.Module:
        """A copy of the architecture holding policy ``id``'s parameters."""
        return flat_to_module(self.get_flat(id)[0], copy.deepcopy(self.module))

    def gather(self, policy_ids: torch.Tensor, *, out: Any = None) -> ModuleSlots:
        """The parameters of an assignment of policies to slots (``(*slot_shape)`` ids), gathered once; ``out``
        is accepted for :meth:`PolicyPool.gather`'s signature and not reused."""
        ids = self._check_ids(policy_ids, "policy_ids")
        return ModuleSlots(self.module, self._params[ids.reshape(-1)], ids.shape)

    def forward(self, obs: torch.Tensor, policy_ids: torch.Tensor) -> torch.Tensor:
        """``self.gather(policy_ids)(obs)``."""
        return self.gather(policy_ids)(obs)

    __call__ = forward


__all__ = ["ModulePool", "ModuleSlots"]
