"""Policies: the paper's actor (``actor``), the one flat-vector conversion (``flat``), per-class storage
(``pool``: :class:`PolicyPool`; ``module_pool``: :class:`ModulePool` for any ``nn.Module``), the batched forward (``gathered``) and the TorchRL adapter (``team_actor``)."""

from daim_torchrl.policies.actor import ActorConfig, layer_dims, layer_keys, make_actor
from daim_torchrl.policies.flat import (
    flat_to_module,
    flat_to_params,
    module_to_flat,
    num_params,
    params_template,
    params_to_flat,
)
from daim_torchrl.policies.gathered import GatheredPolicies, GroupedSlots
from daim_torchrl.policies.module_pool import ModulePool, ModuleSlots
from daim_torchrl.policies.pool import PolicyPool, forward_slots, gather_slots
from daim_torchrl.policies.team_actor import TeamActor

__all__ = [
    "ActorConfig",
    "GatheredPolicies",
    "GroupedSlots",
    "ModulePool",
    "ModuleSlots",
    "PolicyPool",
    "TeamActor",
    "flat_to_module",
    "flat_to_params",
    "forward_slots",
    "gather_slots",
    "layer_dims",
    "layer_keys",
    "make_actor",
    "module_to_flat",
    "num_params",
    "params_template",
    "params_to_flat",
]
