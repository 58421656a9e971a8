"""Policies: the paper's actor, per-class populations (:class:`PolicyPool`) and the one flat-vector conversion."""

from daim_torchrl.policies.actor import ActorConfig, layer_dims, layer_keys, make_actor
from daim_torchrl.policies.flat import (
    flat_to_module,
    flat_to_params,
    module_to_flat,
    num_params,
    params_template,
    params_to_flat,
)
from daim_torchrl.policies.pool import (
    GatheredPolicies,
    PolicyPool,
    TeamActor,
    forward_slots,
    gather_slots,
)

__all__ = [
    "ActorConfig",
    "GatheredPolicies",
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
