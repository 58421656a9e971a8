"""L :class:`~daim_torchrl.learners.DDPGLearner` s of one architecture in one batched update (the islands'
learners of Algorithm 4 line 6, every class at once).

Each step computes, for every learner l on its own minibatch, what TorchRL's ``DDPGLoss`` computes for it alone
(the oracle of ``tests/learners/test_ddpg_stack.py``): the TD(0) target ``y = r + gamma * (1 - terminated) *
Q'(s', mu'(s'))`` from the target networks, the critic loss ``mean((Q(s, a) - y)^2)`` (``loss_function="l2"``)
and the actor loss ``-mean(Q(s, mu(s)))`` through the critic's detached parameters; then one Adam step of every
actor and every critic (:class:`~daim_torchrl.learners.stack.StackedAdam`) and the soft target update
``target <- lerp(target, online, tau)`` (TorchRL's ``SoftUpdate``). All L learners run each layer in one
``baddbmm``; learner l's losses reach only learner l's parameters.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer

from daim_torchrl.learners.ddpg import DDPGLearner
from daim_torchrl.learners.stack import (
    DISTANCE,
    LearnerStack,
    check_finite,
    clip_rows,
    linear_layers,
    stacked_mlp,
)


class DDPGStack(LearnerStack):
    """DDPG updates of L learners at once, with the results each learner's own :meth:`DDPGLearner.update` gives.

    Each learner keeps its buffer, reward function, target networks, Adam moments and update count; the stack holds
    them only during :meth:`update`. A stack of one is a single learner's update.

    Args:
        learners: L :class:`DDPGLearner` of one ``actor_cfg``, ``cfg`` and device.

    Raises:
        TypeError, ValueError: as :class:`~daim_torchrl.learners.stack.LearnerStack`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from daim_torchrl import keys
        >>> from daim_torchrl.policies import ActorConfig
        >>> learners = [DDPGLearner(ActorConfig(obs_dim=16), seed=s) for s in range(3)]
        >>> def buffer(n=64):
        ...     rows = TensorDict({
        ...         keys.OBSERVATION: torch.randn(n, 16), keys.ACTION: torch.rand(n, 3) * 2 - 1,
        ...         keys.NEXT_OBSERVATION: torch.randn(n, 16), keys.NEXT_AGENT_REWARD: torch.rand(n, 1),
        ...         keys.NEXT_DONE: torch.zeros(n, 1, dtype=torch.bool),
        ...         keys.NEXT_TERMINATED: torch.zeros(n, 1, dtype=torch.bool)}, batch_size=[n])
        ...     b = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=32)
        ...     _ = b.extend(rows)
        ...     return b
        >>> stats = DDPGStack(learners).update([buffer() for _ in learners], num_steps=5)
        >>> [s["num_steps"] for s in stats], [learner.num_updates for learner in learners]
        ([5, 5, 5], [5, 5, 5])
    """

    name = "DDPG"

    def __init__(self, learners: Sequence[DDPGLearner]) -> None:
        super().__init__(learners, DDPGLearner)
        self.critic_layers = linear_layers(self.learners[0].critic.module.net)

    def update(
        self,
        buffers: Sequence[ReplayBuffer],
        num_steps: int,
        *,
        reward_fns: Sequence[Callable[[TensorDictBase], torch.Tensor] | None] | None = None,
    ) -> list[dict[str, float]]:
        """``num_steps`` DDPG minibatch steps of every learner, learner l on ``buffers[l]`` with ``reward_fns[l]``.

        Args:
            buffers: L replay buffers (:data:`~daim_torchrl.buffers.LEARNER_KEYS` rows) of one ``batch_size``.
            num_steps: minibatches S of every learner.
            reward_fns: per learner ``batch -> (N, 1)`` rewards replacing the stored ones, or None.

        Returns:
            Per learner ``{"loss_actor", "loss_value"}`` (means over the steps) and ``"num_steps"``, as
            :meth:`DDPGLearner.update`.

        Raises:
            ValueError: as :meth:`LearnerStack.minibatches`.
            FloatingPointError: a non-finite loss, naming the learners and the step; every learner then holds the
                parameters, moments and targets of the previous step.
        """
        cfg = self.learners[0].cfg
        data = self.minibatches(buffers, num_steps, reward_fns)
        networks = self.gather_actor_critic("value")
        (actor_layout, actor, actor_adam), (critic_layout, critic, critic_adam), (target_layout, target, _) = networks
        split = len(actor_layout.shapes)
        distance = DISTANCE[cfg.loss_function]
        tau = 1 - (1 - cfg.tau)  # SoftUpdate's weight, eps = 1 - tau
        sums = torch.zeros(2, len(self), dtype=actor.dtype, device=actor.device)
        done = 0
        actor_leaves, critic_leaves = actor_layout.leaves(actor), critic_layout.leaves(critic)
        targets = target_layout.views(target)
        target_actor, target_critic = targets[:split], targets[split:]
        critic_detached = [leaf.detach() for leaf in critic_leaves]
        try:
            for step in range(num_steps):
                obs, action = data["obs"][:, step], data["action"][:, step]
                next_obs, reward = data["next_obs"][:, step], data["reward"][:, step]
                not_terminated = (~data["terminated"][:, step]).int()
                with torch.no_grad():
                    next_action = stacked_mlp(self.actor_layers, target_actor, next_obs)
                    next_value = stacked_mlp(self.critic_layers, target_critic, torch.cat([next_obs, next_action], -1))
                    value_target = (reward + cfg.gamma * not_terminated * next_value).squeeze(-1)
                value = stacked_mlp(self.critic_layers, critic_leaves, torch.cat([obs, action], -1)).squeeze(-1)
                loss_value = distance(value, value_target, reduction="none").mean(-1)  # (L,)
                policy_action = stacked_mlp(self.actor_layers, actor_leaves, obs)
                q_policy = stacked_mlp(self.critic_layers, critic_detached, torch.cat([obs, policy_action], -1))
                loss_actor = -q_policy.squeeze(-1).mean(-1)  # (L,)
                both = torch.stack([loss_actor.detach(), loss_value.detach()])
                check_finite(both, ("loss_actor", "loss_value"), self.name, step, num_steps)
                grads = torch.autograd.grad((loss_value + loss_actor).sum(), actor_leaves + critic_leaves)
                actor_grad = actor_layout.cat_grads(grads[: len(actor_leaves)])
                critic_grad = critic_layout.cat_grads(grads[len(actor_leaves) :])
                critic_adam.step(critic, clip_rows(critic_grad, cfg.grad_clip_norm))
                actor_adam.step(actor, clip_rows(actor_grad, cfg.grad_clip_norm))
                target.lerp_(torch.cat([actor, critic], 1), tau)
                sums += both
                done += 1
        finally:
            self.scatter_actor_critic("value", networks)
            for learner in self.learners:
                learner.num_updates += done
        means = (sums / num_steps).T.tolist()
        return [{"loss_actor": m[0], "loss_value": m[1], "num_steps": num_steps} for m in means]


__all__ = ["DDPGStack"]
