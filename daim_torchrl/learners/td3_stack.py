"""L :class:`~daim_torchrl.learners.TD3Learner` s of one architecture in one batched update (MERL's learners, every
class at once).

Each critic step computes, for every learner l on its own minibatch, what TorchRL's ``TD3Loss.value_loss``
computes for it alone (the oracle of ``tests/learners/test_td3_stack.py``): target-policy noise
``clip(N(0, policy_noise^2), -noise_clip, noise_clip)`` drawn from learner l's own noise stream, the next action
``clip(mu'(s') + noise, -1, 1)``, the target ``y = r + gamma * (1 - terminated) * min_k Q'_k(s', a')`` and the
loss ``sum_k mean((Q_k(s, a) - y)^2)``; one Adam step of every critic pair. Every ``policy_delay``-th critic step
of a learner (counted by its own ``num_updates``) then takes its actor step on ``-mean(Q_1(s, mu(s)))`` with the
stepped, detached first critic, and soft-updates all its targets. The twin critics of all L learners run as one
``2L`` stack of ``baddbmm``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer

from daim_torchrl.learners.stack import DISTANCE, LearnerStack, check_finite, linear_layers, stacked_mlp
from daim_torchrl.learners.td3 import TD3Learner


def _twins(params: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    """(L, 2, ...) critic-pair tensors -> (2L, ...), learner-major (a copy: the rows of a flat matrix do not merge
    into one dimension; call it after every step's parameter change)."""
    return [p.reshape(p.shape[0] * p.shape[1], *p.shape[2:]) for p in params]


class TD3Stack(LearnerStack):
    """TD3 updates of L learners at once, with the results each learner's own :meth:`TD3Learner.update` gives.

    Each learner keeps its buffer, reward function, targets, Adam moments, noise stream and update count (so its
    own policy-delay phase); the stack holds them only during :meth:`update`.

    Args:
        learners: L :class:`TD3Learner` of one ``actor_cfg``, ``cfg`` and device.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from daim_torchrl import keys
        >>> from daim_torchrl.policies import ActorConfig
        >>> learners = [TD3Learner(ActorConfig(obs_dim=16), seed=s) for s in range(3)]
        >>> def buffer(n=64):
        ...     rows = TensorDict({
        ...         keys.OBSERVATION: torch.randn(n, 16), keys.ACTION: torch.rand(n, 3) * 2 - 1,
        ...         keys.NEXT_OBSERVATION: torch.randn(n, 16), keys.NEXT_AGENT_REWARD: torch.rand(n, 1),
        ...         keys.NEXT_DONE: torch.zeros(n, 1, dtype=torch.bool),
        ...         keys.NEXT_TERMINATED: torch.zeros(n, 1, dtype=torch.bool)}, batch_size=[n])
        ...     b = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=32)
        ...     _ = b.extend(rows)
        ...     return b
        >>> stats = TD3Stack(learners).update([buffer() for _ in learners], num_steps=4)
        >>> [learner.num_updates for learner in learners]
        [4, 4, 4]
    """

    name = "TD3"

    def __init__(self, learners: Sequence[TD3Learner]) -> None:
        super().__init__(learners, TD3Learner)
        self.critic_layers = linear_layers(self.learners[0].loss.qvalue_network.module.net)

    def update(
        self,
        buffers: Sequence[ReplayBuffer],
        num_steps: int,
        *,
        reward_fns: Sequence[Callable[[TensorDictBase], torch.Tensor] | None] | None = None,
    ) -> list[dict[str, float]]:
        """``num_steps`` critic steps of every learner, learner l on ``buffers[l]`` with ``reward_fns[l]``; actor and
        target steps every ``policy_delay``-th critic step of each learner.

        Returns:
            Per learner ``{"loss_actor": mean over its actor steps (0 if none), "loss_value": mean, "num_steps"}``,
            as :meth:`TD3Learner.update`.

        Raises:
            ValueError: as :meth:`LearnerStack.minibatches`.
            FloatingPointError: a non-finite loss, naming the learners and the step; nothing is stepped with it
                (a non-finite actor loss comes after that step's critic step, as in :meth:`TD3Learner.update`).
        """
        cfg = self.learners[0].cfg
        L = len(self)
        data = self.minibatches(buffers, num_steps, reward_fns)
        networks = self.gather_actor_critic("qvalue")
        (actor_layout, actor, actor_adam), (critic_layout, critic, critic_adam), (target_layout, target, _) = networks
        split = len(actor_layout.shapes)
        actor_leaves, critic_leaves = actor_layout.leaves(actor), critic_layout.leaves(critic)
        targets = target_layout.views(target)
        target_actor, target_critic = targets[:split], targets[split:]
        first_critic = [leaf.detach()[:, 0] for leaf in critic_leaves]  # Q_1, stepped in place
        distance = DISTANCE[cfg.loss_function]
        tau = 1 - (1 - cfg.tau)  # SoftUpdate's weight, eps = 1 - tau
        generators = []
        for learner in self.learners:
            generator = torch.Generator(device="cpu")
            generator.set_state(learner._noise_state)
            generators.append(generator)
        counts = torch.tensor([learner.num_updates for learner in self.learners], device=actor.device)
        value_sum = torch.zeros(L, dtype=actor.dtype, device=actor.device)
        actor_sum, actor_steps = torch.zeros_like(value_sum), torch.zeros_like(value_sum)
        try:
            for step in range(num_steps):
                obs, action = data["obs"][:, step], data["action"][:, step]
                next_obs, reward = data["next_obs"][:, step], data["reward"][:, step]
                not_terminated = (~data["terminated"][:, step]).int()
                B = obs.shape[1]
                noise = torch.stack([torch.randn(action.shape[1:], generator=g, dtype=action.dtype)
                                     for g in generators]).to(action.device)
                noise = (noise * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
                with torch.no_grad():
                    next_action = (stacked_mlp(self.actor_layers, target_actor, next_obs) + noise).clamp(-1.0, 1.0)
                    twin_in = torch.cat([next_obs, next_action], -1).unsqueeze(1).expand(L, 2, B, -1)
                    next_q = stacked_mlp(self.critic_layers, _twins(target_critic), twin_in.reshape(2 * L, B, -1))
                    next_q = next_q.view(L, 2, B).min(1)[0]
                    value_target = reward.squeeze(-1) + cfg.gamma * not_terminated.squeeze(-1) * next_q
                q_in = torch.cat([obs, action], -1).unsqueeze(1).expand(L, 2, B, -1).reshape(2 * L, B, -1)
                q = stacked_mlp(self.critic_layers, _twins(critic_leaves), q_in).view(L, 2, B)
                loss_value = distance(q, value_target.unsqueeze(1).expand_as(q), reduction="none").sum(1).mean(-1)
                check_finite(loss_value.detach().unsqueeze(0), ("loss_value",), self.name, step, num_steps)
                critic_adam.step(critic, critic_layout.cat_grads(torch.autograd.grad(loss_value.sum(), critic_leaves)))
                counts += 1
                due = counts % cfg.policy_delay == 0  # (L,) this step's actor and target steps
                if bool(due.any()):
                    policy_action = stacked_mlp(self.actor_layers, actor_leaves, obs)
                    q_policy = stacked_mlp(self.critic_layers, first_critic, torch.cat([obs, policy_action], -1))
                    loss_actor = -q_policy.squeeze(-1).mean(-1)
                    check_finite(loss_actor.detach()[due].unsqueeze(0), ("loss_actor",), self.name, step, num_steps)
                    grads = torch.autograd.grad(loss_actor[due].sum(), actor_leaves)
                    actor_adam.step(actor, actor_layout.cat_grads(grads), active=due)
                    weight = (tau * due.to(target.dtype)).unsqueeze(1)
                    target.lerp_(torch.cat([actor, critic], 1), weight)
                    actor_sum += torch.where(due, loss_actor.detach(), torch.zeros_like(actor_sum))
                    actor_steps += due.to(actor_steps.dtype)
                value_sum += loss_value.detach()
        finally:
            self.scatter_actor_critic("qvalue", networks)
            for learner, generator, count in zip(self.learners, generators, counts.tolist(), strict=True):
                learner.num_updates = count
                learner._noise_state = generator.get_state()
        actor_means = (actor_sum / actor_steps.clamp(min=1)).tolist()
        return [{"loss_actor": a, "loss_value": v, "num_steps": num_steps}
                for a, v in zip(actor_means, (value_sum / num_steps).tolist(), strict=True)]


__all__ = ["TD3Stack"]
