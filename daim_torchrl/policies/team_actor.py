"""A fixed assignment of pool policies to slots as a TorchRL policy (the adapter to ``EnvBase.rollout``)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from daim_torchrl import keys
from daim_torchrl.policies.pool import PolicyPool, gather_slots


class TeamActor(TensorDictModuleBase):
    """A fixed assignment of pool policies to slots as a TorchRL policy, gathered once at construction.

    Reads ``keys.OBSERVATION`` ``(*batch, *slot_shape, obs_dim)``, writes ``keys.ACTION`` and
    ``keys.POLICY_ID`` (the slots' policy ids, so a rollout records which policy acted). For a batched env,
    ``slot_shape`` is ``(num_envs, team_size)``.

    Args:
        pools: one pool per class (``None`` for a class without one).
        class_ids: ``(*slot_shape)`` integer class of every slot.
        policy_ids: ``(*slot_shape)`` integer policy id of every slot in its class's pool.

    Examples:
        >>> import torch
        >>> from daim_torchrl import keys
        >>> from daim_torchrl.envs import make_env
        >>> from daim_torchrl.policies import ActorConfig, PolicyPool, TeamActor
        >>> env = make_env("common_interest_mining", num_envs=4, seed=0)
        >>> pools = [PolicyPool(ActorConfig(obs_dim=24), 4) for _ in range(3)]
        >>> for pool in pools:
        ...     _ = pool.init_random(4)
        >>> class_ids = env.reset()[keys.AGENT_CLASS]
        >>> actor = TeamActor(pools, class_ids, torch.randint(4, class_ids.shape))
        >>> env.rollout(5, actor)[keys.ACTION].shape
        torch.Size([4, 5, 12, 3])
    """

    def __init__(
        self, pools: Sequence[PolicyPool | None], class_ids: torch.Tensor, policy_ids: torch.Tensor
    ) -> None:
        super().__init__()
        self.in_keys = [keys.OBSERVATION]
        self.out_keys = [keys.ACTION, keys.POLICY_ID]
        self.policies = gather_slots(pools, class_ids, policy_ids)
        self.policy_ids = policy_ids.to(device=self.policies.weights[0].device, dtype=torch.int64)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(keys.OBSERVATION)
        tensordict.set(keys.ACTION, self.policies(obs))
        tensordict.set(keys.POLICY_ID, self.policy_ids.expand(obs.shape[:-1]))
        return tensordict


__all__ = ["TeamActor"]
