"""Per-class PPO (Schulman et al. 2017), the on-policy learner of the Island Model's islands (Dixit and Tumer).

:class:`PPOLearner` trains one actor of the paper's architecture (:func:`~daim_torchrl.policies.make_actor`) on
its own episodes with TorchRL's :class:`~torchrl.objectives.ClipPPOLoss` and
:class:`~torchrl.objectives.value.GAE`. The stochastic policy is the actor's output plus Gaussian noise of a fixed
std (``PPOConfig.action_std``), the exploration :func:`~daim_torchrl.rollout.evaluate_teams` adds with
``action_noise`` and ``clip_noise=False`` (the env clips the taken action to [-1, 1], so the policy's density is
that of the stored, unclipped action). The deterministic actor is what migrates: it drops into its class's
:class:`~daim_torchrl.policies.PolicyPool` as is (:meth:`PPOLearner.actor_flat`).

Episodes have batch ``(B, T)`` (one agent's episode per row) and the keys of
:func:`~daim_torchrl.rollout.evaluate_teams`' trajectories: ``("agents", "observation")`` (B, T, obs_dim),
``("agents", "action")`` (B, T, 3), ``("next", "agents", "observation")``, ``("next", "agents", "reward")``
(B, T, 1), ``("next", "done")``, ``("next", "terminated")`` (B, T, 1) and ``"valid"`` (B, T). GAE runs along T
and stops at ``done``; the steps after a row's end (``valid`` False) are left out of the minibatches.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from daim_torchrl import keys
from daim_torchrl.learners.ddpg import checked_learner_args, checked_reward
from daim_torchrl.policies import ActorConfig, flat_to_module, make_actor, module_to_flat
from daim_torchrl.validation import Validated, param

#: Keys PPO adds to an episode batch: the behaviour policy's log-density, the critic's value, GAE's outputs.
SAMPLE_LOG_PROB = (keys.AGENTS, "sample_log_prob")
STATE_VALUE = (keys.AGENTS, "state_value")
ADVANTAGE = (keys.AGENTS, "advantage")
VALUE_TARGET = (keys.AGENTS, "value_target")
_LOC, _SCALE = (keys.AGENTS, "loc"), (keys.AGENTS, "scale")

#: Keys an episode batch must hold.
EPISODE_KEYS = (keys.OBSERVATION, keys.ACTION, keys.NEXT_OBSERVATION, keys.NEXT_AGENT_REWARD, keys.NEXT_DONE,
                keys.NEXT_TERMINATED, keys.VALID)


@dataclass(frozen=True)
class PPOConfig(Validated):
    """PPO hyperparameters. Sources: TorchRL's PPO recipe (``pytorch/rl`` ``sota-implementations/ppo/
    config_mujoco.yaml``: lr 3e-4, gamma 0.99, GAE lambda 0.95, clip 0.2, critic coefficient 0.25, no entropy
    bonus, l2 critic loss, 10 epochs of minibatches of 64, separate Adam optimizers, no gradient clipping); ours
    where stated (docs/baselines.md).

    Examples:
        >>> PPOConfig().clip_epsilon, PPOConfig().gae_lambda
        (0.2, 0.95)
        >>> PPOConfig(epochs=0)
        Traceback (most recent call last):
        ...
        daim_torchrl.config.ConfigError: PPOConfig.epochs: must be an integer >= 1, got 0
    """

    gamma: float = param(0.99, ge=0, le=1)
    """Discount (TorchRL recipe)."""
    gae_lambda: float = param(0.95, ge=0, le=1)
    """GAE lambda (TorchRL recipe)."""
    clip_epsilon: float = param(0.2, gt=0, le=1)
    """Ratio clip of the surrogate objective (TorchRL recipe)."""
    lr: float = param(3e-4, gt=0)
    """Adam learning rate of actor and critic (TorchRL recipe; its linear annealing is not used: an island runs
    for an open number of iterations)."""
    critic_coef: float = param(0.25, ge=0)
    """Weight of the critic loss (TorchRL recipe)."""
    epochs: int = param(4, ge=1)
    """Passes over each update's episodes (TorchRL recipe: 10; ours 4, for CPU time)."""
    minibatch_size: int = param(512, ge=1)
    """Transitions per minibatch (TorchRL recipe: 64; ours 512, for CPU time: a ``ClipPPOLoss`` step's fixed cost
    dominates, docs/performance.md)."""
    action_std: float = param(0.3, gt=0)
    """Std of the Gaussian policy around the actor's output, fixed (ours: the islands' ``explore.noise``; the recipe
    learns a state-independent scale, which a fixed noise in ``evaluate_teams`` cannot follow)."""
    critic_hidden_dim: int = param(64, ge=1)
    """Width of the critic's hidden layers (the actor's)."""
    critic_num_hidden_layers: int = param(3, ge=1)
    """Hidden ReLU layers of the critic (the paper's 3)."""


class _FixedScale(torch.nn.Module):
    """``loc -> (loc, std)``: the policy's fixed scale, broadcast to the action's shape."""

    def __init__(self, std: float) -> None:
        super().__init__()
        self.register_buffer("std", torch.tensor(float(std)))

    def forward(self, loc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return loc, self.std.expand_as(loc)


class PPOLearner:
    """PPO on one agent class's reward, from its own episodes (the Island Model's islands).

    Args:
        actor_cfg: architecture of the class's policies; the actor is ``make_actor(actor_cfg)``.
        cfg: hyperparameters.
        device: device of the nets.
        seed: seeds the initial weights and the minibatch shuffling (the learner's own generator; torch's global
            RNG is left untouched).

    Attributes:
        actor: the deterministic ``TensorDictModule`` ``("agents", "observation")`` -> ``("agents", "action")``,
            whose parameters the policy and the loss share.
        policy: the ``ProbabilisticActor``: ``IndependentNormal(actor(s), action_std)``.
        critic: ``ValueOperator`` observation -> ``("agents", "state_value")`` (..., 1).
        loss: the TorchRL ``ClipPPOLoss``; ``advantage``: its GAE module.
        num_updates: minibatch steps so far.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from daim_torchrl import keys
        >>> learner = PPOLearner(ActorConfig(obs_dim=16), PPOConfig(minibatch_size=32), seed=0)
        >>> B, T = 4, 10
        >>> episodes = TensorDict({
        ...     keys.OBSERVATION: torch.randn(B, T, 16), keys.ACTION: torch.randn(B, T, 3),
        ...     keys.NEXT_OBSERVATION: torch.randn(B, T, 16), keys.NEXT_AGENT_REWARD: torch.rand(B, T, 1),
        ...     keys.NEXT_DONE: torch.zeros(B, T, 1, dtype=torch.bool),
        ...     keys.NEXT_TERMINATED: torch.zeros(B, T, 1, dtype=torch.bool),
        ...     keys.VALID: torch.ones(B, T, dtype=torch.bool)}, batch_size=[B, T])
        >>> stats = learner.update(episodes)
        >>> learner.num_updates  # 4 epochs x ceil(40 / 32) minibatches
        8
    """

    def __init__(self, actor_cfg: ActorConfig, cfg: PPOConfig | None = None, *, device: torch.device | str = "cpu",
                 seed: int) -> None:
        cfg = checked_learner_args(actor_cfg, cfg, PPOConfig, seed)
        self.actor_cfg, self.cfg, self.device, self.seed = actor_cfg, cfg, torch.device(device), seed
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor = make_actor(actor_cfg)
            widths = [actor_cfg.obs_dim] + [cfg.critic_hidden_dim] * cfg.critic_num_hidden_layers
            layers: list[torch.nn.Module] = []
            for fan_in, fan_out in itertools.pairwise(widths):
                layers += [torch.nn.Linear(fan_in, fan_out), torch.nn.ReLU()]
            value_net = torch.nn.Sequential(*layers, torch.nn.Linear(cfg.critic_hidden_dim, 1))
        self.actor: TensorDictModule = actor.to(self.device)
        loc = TensorDictModule(self.actor.module, in_keys=[keys.OBSERVATION], out_keys=[_LOC])
        scale = TensorDictModule(_FixedScale(cfg.action_std).to(self.device), in_keys=[_LOC], out_keys=[_LOC, _SCALE])
        self.policy = ProbabilisticActor(
            TensorDictSequential(loc, scale), in_keys={"loc": _LOC, "scale": _SCALE}, out_keys=[keys.ACTION],
            distribution_class=IndependentNormal, return_log_prob=False,
        )
        self.critic = ValueOperator(value_net.to(self.device), in_keys=[keys.OBSERVATION], out_keys=[STATE_VALUE])
        self.loss = ClipPPOLoss(self.policy, self.critic, clip_epsilon=cfg.clip_epsilon, entropy_bonus=False,
                                critic_coeff=cfg.critic_coef, loss_critic_type="l2")
        self.loss.set_keys(action=keys.ACTION, sample_log_prob=SAMPLE_LOG_PROB, value=STATE_VALUE,
                           advantage=ADVANTAGE, value_target=VALUE_TARGET, reward=keys.AGENT_REWARD,
                           done=keys.DONE, terminated=keys.TERMINATED)
        self.advantage = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=self.critic, average_gae=False)
        self.advantage.set_keys(advantage=ADVANTAGE, value_target=VALUE_TARGET, value=STATE_VALUE,
                                reward=keys.AGENT_REWARD, done=keys.DONE, terminated=keys.TERMINATED)
        self.actor_optimizer = torch.optim.Adam(list(self.loss.actor_network_params.values(True, True)), lr=cfg.lr)
        self.critic_optimizer = torch.optim.Adam(list(self.loss.critic_network_params.values(True, True)), lr=cfg.lr)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.num_updates = 0

    @torch.no_grad()
    def log_prob(self, batch: TensorDictBase) -> torch.Tensor:
        """(...,) log-density of ``batch``'s actions under the current policy, ``N(actor(s), action_std^2 I)``."""
        return self.policy.get_dist(batch).log_prob(batch.get(keys.ACTION))

    def update(self, episodes: TensorDictBase,
               reward_fn: Callable[[TensorDictBase], torch.Tensor] | None = None) -> dict[str, float]:
        """One PPO update on ``episodes`` (B, T), collected by the current policy.

        The behaviour log-densities are computed first (the policy has not moved yet); then, each of
        ``epochs`` times, GAE over the episodes with the current critic and minibatches of the valid steps in a
        fresh random order (TorchRL's recipe recomputes GAE every epoch too).

        Args:
            episodes: rows as in the module docstring, played by :attr:`actor` with ``action_std`` noise.
            reward_fn: ``episodes -> (B, T, 1)`` rewards replacing ``("next", "agents", "reward")`` (shaping);
                ``None``: the stored reward.

        Returns:
            ``{"loss_objective", "loss_critic"}`` means over the minibatches, ``"num_steps"`` and ``"transitions"``.

        Raises:
            ValueError: ``episodes`` is not (B, T), lacks a key (named), or has no valid step.
            FloatingPointError: a non-finite loss; nothing was stepped with it.
        """
        if episodes.batch_dims != 2:
            raise ValueError(f"PPO update: episodes must have batch (B, T), got {tuple(episodes.batch_size)}")
        present = set(episodes.keys(include_nested=True, leaves_only=True))
        missing = [key for key in EPISODE_KEYS if key not in present]
        if missing:
            raise ValueError(f"PPO episodes lack the key(s) {missing}; rows need {list(EPISODE_KEYS)}")
        data = episodes.select(*EPISODE_KEYS).to(self.device)
        if reward_fn is not None:
            data.set(keys.NEXT_AGENT_REWARD, checked_reward(reward_fn(episodes), data, "PPO").to(self.device))
        valid = data.get(keys.VALID)
        n = int(valid.sum())
        if n == 0:
            raise ValueError("PPO update: the episodes have no valid step")
        data.set(SAMPLE_LOG_PROB, self.log_prob(data))
        size = self.cfg.minibatch_size
        sums, steps = torch.zeros(2, device=self.device), 0
        for _ in range(self.cfg.epochs):
            with torch.no_grad():
                self.advantage(data)
            flat = data[valid]  # (n,) the valid steps
            order = torch.randperm(n, generator=self.generator, device=self.device)
            for start in range(0, n, size):
                batch = flat[order[start : start + size]]
                out = self.loss(batch)
                objective, critic = out["loss_objective"], out["loss_critic"]
                both = torch.stack([objective.detach(), critic.detach()])
                if not bool(torch.isfinite(both).all()):
                    raise FloatingPointError(f"PPO minibatch {steps} (learner update {self.num_updates}): non-finite "
                                             f"loss {both.tolist()}; no optimizer was stepped")
                self.actor_optimizer.zero_grad(set_to_none=True)
                self.critic_optimizer.zero_grad(set_to_none=True)
                (objective + critic).backward()
                self.actor_optimizer.step()
                self.critic_optimizer.step()
                sums += both
                steps += 1
                self.num_updates += 1
        means = (sums / steps).tolist()
        return {"loss_objective": means[0], "loss_critic": means[1], "num_steps": steps, "transitions": n}

    # ------------------------------------------------------------------ flat vectors
    def actor_flat(self) -> torch.Tensor:
        """``(P,)`` detached copy of the actor's parameters (:mod:`daim_torchrl.policies.flat` layout)."""
        return module_to_flat(self.actor)

    def load_actor_flat(self, flat: torch.Tensor, *, reset_optimizer: bool = True) -> None:
        """Load a ``(P,)`` policy vector into the actor (the policy and the loss share it); ``reset_optimizer``
        clears the actor's Adam moments."""
        if not bool(torch.isfinite(flat).all()):
            raise ValueError("PPO load_actor_flat: flat contains NaN or inf")
        flat_to_module(flat.to(self.device), self.actor)
        if reset_optimizer:
            self.actor_optimizer.state.clear()

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Actor, critic, both optimizers, the shuffling generator, the update count and the config (copies)."""
        return copy.deepcopy({
            "loss": self.loss.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "num_updates": self.num_updates,
            "cfg": dataclasses.asdict(self.cfg),
            "actor_cfg": dataclasses.asdict(self.actor_cfg),
        })

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` in place. Raises ValueError for a checkpoint of another config."""
        for name, own in (("cfg", self.cfg), ("actor_cfg", self.actor_cfg)):
            if state[name] != dataclasses.asdict(own):
                raise ValueError(f"PPO checkpoint has {name}={state[name]}, this learner has {own}")
        self.loss.load_state_dict(state["loss"])
        self.actor_optimizer.load_state_dict(copy.deepcopy(state["actor_optimizer"]))
        self.critic_optimizer.load_state_dict(copy.deepcopy(state["critic_optimizer"]))
        self.generator.set_state(state["generator"])
        self.num_updates = int(state["num_updates"])


__all__ = ["PPOConfig", "PPOLearner"]
