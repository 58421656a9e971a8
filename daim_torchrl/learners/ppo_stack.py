"""L :class:`~daim_torchrl.learners.PPOLearner` s of one architecture in one batched update (MRL's species, IM's
islands), each on its own episodes.

Each learner's episodes ``(B_l, T)`` are padded to ``(B_max, T)`` (padding rows are done at every step and never
valid) and stacked. Then, as :meth:`PPOLearner.update` does for one learner (the oracle of
``tests/learners/test_ppo_stack.py``): the behaviour log-densities under every learner's current policy
``N(actor(s), action_std^2 I)``; per epoch, the critics' values of every step and TorchRL's own ``GAE`` over the
stacked episodes in one call, then each learner's valid steps in a fresh order drawn from its own generator, cut
into minibatches of ``minibatch_size``. Minibatch j of every learner runs at once: ``ClipPPOLoss``'s clipped
surrogate ``-mean(min(r A, clip(r, 1 - eps, 1 + eps) A))`` (the clip taken on ``log r``) and ``critic_coef *
mean((V(s) - target)^2)``, as masked means over the learner's rows of the minibatch (its last one is shorter), and
one Adam step of the learners that have a minibatch j.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives.value import GAE

from daim_torchrl import keys
from daim_torchrl.learners.ddpg import checked_reward
from daim_torchrl.learners.ppo import ADVANTAGE, EPISODE_KEYS, STATE_VALUE, VALUE_TARGET, PPOLearner
from daim_torchrl.learners.stack import LearnerStack, check_finite, linear_layers, stacked_mlp


def _actor_params(learner: PPOLearner) -> list[torch.Tensor]:
    """The actor's Linear weights and biases (not the policy's fixed-scale buffer)."""
    return [p for p in learner.loss.actor_network_params.values(True, True) if p.requires_grad]


def _critic_params(learner: PPOLearner) -> list[torch.Tensor]:
    return list(learner.loss.critic_network_params.values(True, True))


class PPOStack(LearnerStack):
    """PPO updates of L learners at once, with the results each learner's own :meth:`PPOLearner.update` gives.

    Each learner keeps its episodes, reward function, Adam moments, shuffling generator and update count; the stack
    holds them only during :meth:`update`.

    Args:
        learners: L :class:`PPOLearner` of one ``actor_cfg``, ``cfg`` and device.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from daim_torchrl import keys
        >>> from daim_torchrl.learners import PPOConfig
        >>> from daim_torchrl.policies import ActorConfig
        >>> learners = [PPOLearner(ActorConfig(obs_dim=16), PPOConfig(minibatch_size=32), seed=s) for s in range(3)]
        >>> def episodes(B, T=10):
        ...     return TensorDict({
        ...         keys.OBSERVATION: torch.randn(B, T, 16), keys.ACTION: torch.randn(B, T, 3),
        ...         keys.NEXT_OBSERVATION: torch.randn(B, T, 16), keys.NEXT_AGENT_REWARD: torch.rand(B, T, 1),
        ...         keys.NEXT_DONE: torch.zeros(B, T, 1, dtype=torch.bool),
        ...         keys.NEXT_TERMINATED: torch.zeros(B, T, 1, dtype=torch.bool),
        ...         keys.VALID: torch.ones(B, T, dtype=torch.bool)}, batch_size=[B, T])
        >>> stats = PPOStack(learners).update([episodes(4), episodes(7), episodes(2)])
        >>> [s["num_steps"] for s in stats]  # 4 epochs x ceil(B * T / 32) minibatches
        [8, 12, 4]
    """

    name = "PPO"

    def __init__(self, learners: Sequence[PPOLearner]) -> None:
        super().__init__(learners, PPOLearner)
        first = self.learners[0]
        self.critic_layers = linear_layers(first.critic.module)
        self.std = torch.tensor(float(first.cfg.action_std), device=self.device)  # the policy's fixed scale
        self.advantage = GAE(gamma=first.cfg.gamma, lmbda=first.cfg.gae_lambda, value_network=None, average_gae=False)
        self.advantage.set_keys(advantage=ADVANTAGE, value_target=VALUE_TARGET, value=STATE_VALUE,
                                reward=keys.AGENT_REWARD, done=keys.DONE, terminated=keys.TERMINATED)

    def _stacked_episodes(self, episodes: Sequence[TensorDictBase],
                          reward_fns: Sequence[Callable | None]) -> tuple[TensorDict, torch.Tensor]:
        """``(L, B_max, T)`` episodes (rewards shaped) and ``(L,)`` valid-step counts."""
        L = len(self)
        if len(episodes) != L or len(reward_fns) != L:
            raise ValueError(f"PPO stack of {L} learners got {len(episodes)} episode batches and {len(reward_fns)} "
                             "reward_fns")
        padded, T = [], None
        for i, (data, reward_fn) in enumerate(zip(episodes, reward_fns, strict=True)):
            if data.batch_dims != 2:
                raise ValueError(f"PPO stack learner {i}: episodes must have batch (B, T), got {tuple(data.batch_size)}")
            missing = [key for key in EPISODE_KEYS if key not in set(data.keys(include_nested=True, leaves_only=True))]
            if missing:
                raise ValueError(f"PPO stack learner {i}: episodes lack the key(s) {missing}; rows need "
                                 f"{list(EPISODE_KEYS)}")
            if T is not None and data.batch_size[1] != T:
                raise ValueError(f"PPO stack learner {i}: episodes of {data.batch_size[1]} steps, learner 0's of {T}")
            T = data.batch_size[1]
            rows = data.select(*EPISODE_KEYS).to(self.device)
            if reward_fn is not None:
                rows.set(keys.NEXT_AGENT_REWARD, checked_reward(reward_fn(data), rows, f"PPO stack learner {i}")
                         .to(self.device))
            padded.append(rows)
        B = max(rows.batch_size[0] for rows in padded)
        out = []
        for rows in padded:
            extra = B - rows.batch_size[0]
            if extra:
                pad = rows[:1].expand(extra, T).clone().zero_()
                pad.set(keys.NEXT_DONE, torch.ones_like(pad.get(keys.NEXT_DONE)))
                pad.set(keys.NEXT_TERMINATED, torch.ones_like(pad.get(keys.NEXT_TERMINATED)))
                rows = torch.cat([rows, pad])
            out.append(rows)
        try:
            data = torch.stack(out)
        except RuntimeError as err:
            raise ValueError(f"PPO stack: the learners' episodes differ in their observation or action size ({err})") from err
        counts = data.get(keys.VALID).flatten(1).sum(1)
        empty = (counts == 0).nonzero().flatten().tolist()
        if empty:
            raise ValueError(f"PPO stack: the episodes of learner(s) {empty} have no valid step")
        return data, counts

    def _log_prob(self, actor: Sequence[torch.Tensor], obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(L, N)`` log-density of ``action`` (L, N, A) under ``N(actor(obs), action_std^2 I)``."""
        loc = stacked_mlp(self.actor_layers, actor, obs)
        scale = self.std.to(loc.dtype).expand_as(loc)
        return torch.distributions.Normal(loc, scale).log_prob(action).sum(-1)

    def update(self, episodes: Sequence[TensorDictBase],
               reward_fns: Sequence[Callable[[TensorDictBase], torch.Tensor] | None] | None = None) -> list[dict]:
        """One PPO update of every learner, learner l on ``episodes[l]`` (B_l, T) with ``reward_fns[l]``.

        Returns:
            Per learner ``{"loss_objective", "loss_critic"}`` (means over its minibatches), ``"num_steps"`` and
            ``"transitions"``, as :meth:`PPOLearner.update`.

        Raises:
            ValueError: a count of episode batches other than L, episodes that are not (B, T), lack a key, have no
                valid step or another observation size (the learner named).
            FloatingPointError: a non-finite loss, naming the learners; nothing was stepped with it.
        """
        cfg = self.learners[0].cfg
        L = len(self)
        reward_fns = [None] * L if reward_fns is None else list(reward_fns)
        data, counts = self._stacked_episodes(list(episodes), reward_fns)
        _, B, T = data.batch_size
        flat = data.reshape(L, B * T)
        obs, next_obs, action = flat.get(keys.OBSERVATION), flat.get(keys.NEXT_OBSERVATION), flat.get(keys.ACTION)
        valid = flat.get(keys.VALID)
        actor_layout, actor, actor_adam = self.gather(_actor_params, lambda x: x.actor_optimizer)
        critic_layout, critic, critic_adam = self.gather(_critic_params, lambda x: x.critic_optimizer)
        actor_leaves, critic_leaves = actor_layout.leaves(actor), critic_layout.leaves(critic)
        with torch.no_grad():
            old_log_prob = self._log_prob(actor_leaves, obs, action)  # (L, B T)
        size = cfg.minibatch_size
        clip_epsilon = self.learners[0].loss.clip_epsilon  # ClipPPOLoss clips log r to [log(1 - eps), log(1 + eps)]
        clip_low, clip_high = (-clip_epsilon).log1p().to(actor.dtype), clip_epsilon.log1p().to(actor.dtype)
        coef = self.learners[0].loss.critic_coeff.to(actor.dtype)
        sums = torch.zeros(2, L, dtype=actor.dtype, device=actor.device)
        steps = torch.zeros(L, dtype=torch.long, device=actor.device)
        positions = [valid[row].nonzero().flatten() for row in range(L)]  # each learner's valid steps in B T
        num_minibatches = (counts + size - 1) // size
        M = int(num_minibatches.max())
        rows = torch.arange(M * size, device=actor.device)
        try:
            for _ in range(cfg.epochs):
                with torch.no_grad():
                    value = stacked_mlp(self.critic_layers, critic_leaves, obs)
                    next_value = stacked_mlp(self.critic_layers, critic_leaves, next_obs)
                    gae = data.select(keys.NEXT_AGENT_REWARD, keys.NEXT_DONE, keys.NEXT_TERMINATED)
                    gae.set(STATE_VALUE, value.view(L, B, T, 1))
                    gae.set(("next", *STATE_VALUE), next_value.view(L, B, T, 1))
                    self.advantage(gae)
                    advantage = gae.get(ADVANTAGE).reshape(L, B * T)
                    target = gae.get(VALUE_TARGET).reshape(L, B * T)
                # Each learner's valid steps in the order its own generator draws (PPOLearner: randperm of n).
                index = torch.zeros(L, M * size, dtype=torch.long, device=actor.device)
                for row, learner in enumerate(self.learners):
                    n = int(counts[row])
                    order = torch.randperm(n, generator=learner.generator, device=self.device)
                    index[row, :n] = positions[row][order]
                member = rows.unsqueeze(0) < counts.unsqueeze(1)  # (L, M size)
                mb_obs = obs.gather(1, index.unsqueeze(-1).expand(-1, -1, obs.shape[-1]))
                mb_action = action.gather(1, index.unsqueeze(-1).expand(-1, -1, action.shape[-1]))
                mb_old, mb_adv = old_log_prob.gather(1, index), advantage.gather(1, index)
                mb_target = target.gather(1, index)
                for j in range(M):
                    cut = slice(j * size, (j + 1) * size)
                    mask = member[:, cut].to(actor.dtype)
                    active = num_minibatches > j
                    n_rows = mask.sum(1).clamp(min=1)
                    log_weight = self._log_prob(actor_leaves, mb_obs[:, cut], mb_action[:, cut]) - mb_old[:, cut]
                    gain1 = log_weight.exp() * mb_adv[:, cut]
                    gain2 = log_weight.clamp(clip_low, clip_high).exp() * mb_adv[:, cut]
                    objective = -(torch.minimum(gain1, gain2) * mask).sum(1) / n_rows
                    state_value = stacked_mlp(self.critic_layers, critic_leaves, mb_obs[:, cut]).squeeze(-1)
                    critic_loss = coef * ((mb_target[:, cut] - state_value) ** 2 * mask).sum(1) / n_rows
                    both = torch.stack([objective.detach(), critic_loss.detach()])
                    check_finite(both[:, active], ("loss_objective", "loss_critic"), self.name, int(steps.max()),
                                 M * cfg.epochs)
                    grads = torch.autograd.grad((objective + critic_loss).sum(), actor_leaves + critic_leaves)
                    actor_adam.step(actor, actor_layout.cat_grads(grads[: len(actor_leaves)]), active=active)
                    critic_adam.step(critic, critic_layout.cat_grads(grads[len(actor_leaves) :]), active=active)
                    sums += torch.where(active, both, torch.zeros_like(both))
                    steps += active.long()
        finally:
            self.scatter(_actor_params, actor_layout, actor, lambda x: x.actor_optimizer, actor_adam)
            self.scatter(_critic_params, critic_layout, critic, lambda x: x.critic_optimizer, critic_adam)
            for learner, count in zip(self.learners, steps.tolist(), strict=True):
                learner.num_updates += count
        means = (sums / steps.clamp(min=1)).T.tolist()
        return [{"loss_objective": m[0], "loss_critic": m[1], "num_steps": s, "transitions": int(n)}
                for m, s, n in zip(means, steps.tolist(), counts.tolist(), strict=True)]


__all__ = ["PPOStack"]
