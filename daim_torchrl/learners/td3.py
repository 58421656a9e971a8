"""Per-class TD3 (Fujimoto et al. 2018), MERL's learner (Majumdar et al. 2020; ``core/off_policy_algo.py``).

:class:`TD3Learner` is TorchRL's :class:`~torchrl.objectives.TD3Loss` (twin critics, clipped target-policy noise,
delayed actor and target updates) on the replay row layout of :data:`daim_torchrl.buffers.LEARNER_KEYS`, the
same rows :class:`~daim_torchrl.learners.DDPGLearner` reads. The actor is the paper's MLP
(:func:`~daim_torchrl.policies.make_actor`), so a trained actor drops into its class's
:class:`~daim_torchrl.policies.PolicyPool` as is (:meth:`TD3Learner.actor_flat`).

The target-policy noise is drawn from the learner's own generator state (saved in :meth:`TD3Learner.state_dict`):
torch's global RNG is left as it was, and the same seed gives the same updates.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.data import ReplayBuffer
from torchrl.modules import ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss, ValueEstimators

from daim_torchrl import keys
from daim_torchrl.learners.ddpg import (
    LossFunction,
    StateActionCritic,
    check_replay_batch,
    checked_learner_args,
    checked_reward,
)
from daim_torchrl.policies import ActorConfig, flat_to_module, make_actor, module_to_flat
from daim_torchrl.validation import Validated, param


@dataclass(frozen=True)
class TD3Config(Validated):
    """TD3 hyperparameters; defaults are MERL's public code (``Anonymous991/MERL``, ``train.py`` ``Parameters``
    and ``core/agent.py`` ``update_parameters``; docs/baselines.md cites each)."""

    gamma: float = param(0.5, ge=0, lt=1)
    """Discount; MERL's 0.5 with an evolutionary population (0.97 without one)."""
    tau: float = param(1e-5, gt=0, le=1)
    """Polyak rate of both targets (MERL: 1e-5)."""
    actor_lr: float = param(5e-5, gt=0)
    """Adam learning rate of the actor (MERL: 5e-5)."""
    critic_lr: float = param(1e-5, gt=0)
    """Adam learning rate of the twin critics (MERL: 1e-5)."""
    policy_noise: float = param(0.2, ge=0)
    """Std of the target-policy smoothing noise (MERL: 0.2)."""
    noise_clip: float = param(0.5, ge=0)
    """Clip of that noise (MERL: 0.5)."""
    policy_delay: int = param(2, ge=1)
    """Critic steps per actor and target step (MERL's ``policy_ups_freq``: 2)."""
    critic_hidden_dim: int = param(100, ge=1)
    """Width of each critic's hidden layers (MERL: 100)."""
    critic_num_hidden_layers: int = param(2, ge=1)
    """Hidden ReLU layers of each critic (MERL's ``QNetwork``: 2)."""
    loss_function: LossFunction = "l2"
    """Critic regression loss (MERL: ``nn.MSELoss``; TorchRL's default is smooth_l1)."""


class TD3Learner:
    """TD3 on one class's replay rows.

    Args:
        actor_cfg: architecture of the class's policies (``make_actor(actor_cfg)``, tanh outputs in [-1, 1]).
        cfg: hyperparameters.
        device: device of the nets; sampled batches are moved to it.
        seed: initial weights and the target-noise stream.

    Attributes:
        actor: the trained ``TensorDictModule`` ``("agents", "observation")`` -> ``("agents", "action")``.
        loss: TorchRL's ``TD3Loss`` (holds the twin critics and the targets).
        num_updates: critic steps taken so far.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from daim_torchrl import keys
        >>> learner = TD3Learner(ActorConfig(obs_dim=16), seed=0)
        >>> n = 64
        >>> rows = TensorDict({
        ...     keys.OBSERVATION: torch.randn(n, 16), keys.ACTION: torch.rand(n, 3) * 2 - 1,
        ...     keys.NEXT_OBSERVATION: torch.randn(n, 16), keys.NEXT_AGENT_REWARD: torch.rand(n, 1),
        ...     keys.NEXT_DONE: torch.zeros(n, 1, dtype=torch.bool),
        ...     keys.NEXT_TERMINATED: torch.zeros(n, 1, dtype=torch.bool)}, batch_size=[n])
        >>> buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=32)
        >>> _ = buffer.extend(rows)
        >>> sorted(learner.update(buffer, num_steps=4)), learner.num_updates
        (['loss_actor', 'loss_value', 'num_steps'], 4)
    """

    def __init__(self, actor_cfg: ActorConfig, cfg: TD3Config | None = None, *, device="cpu", seed: int) -> None:
        cfg = checked_learner_args(actor_cfg, cfg, TD3Config, seed)
        self.actor_cfg, self.cfg, self.device, self.seed = actor_cfg, cfg, torch.device(device), seed
        with torch.random.fork_rng(devices=[]):  # weights from the seed; the caller's global RNG untouched
            torch.manual_seed(seed)
            actor = make_actor(actor_cfg)
            critic = StateActionCritic(actor_cfg.obs_dim, actor_cfg.action_dim, cfg.critic_hidden_dim,
                                       cfg.critic_num_hidden_layers)
            self.actor: TensorDictModule = actor.to(self.device)
            qvalue = ValueOperator(critic.to(self.device), in_keys=[keys.OBSERVATION, keys.ACTION],
                                   out_keys=[keys.STATE_ACTION_VALUE])
            # TD3Loss draws the second critic's initial weights from the global RNG: inside the fork.
            self.loss = TD3Loss(self.actor, qvalue, bounds=(-1.0, 1.0), num_qvalue_nets=2,
                                policy_noise=cfg.policy_noise, noise_clip=cfg.noise_clip,
                                loss_function=cfg.loss_function, delay_actor=True, delay_qvalue=True)
            self._noise_state = torch.get_rng_state()
        self.loss.set_keys(action=keys.ACTION, state_action_value=keys.STATE_ACTION_VALUE, reward=keys.AGENT_REWARD,
                           done=keys.DONE, terminated=keys.TERMINATED)
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=cfg.tau)
        self._actor_params = list(self.loss.actor_network_params.values(True, True))
        self._critic_params = list(self.loss.qvalue_network_params.values(True, True))
        self.actor_optimizer = torch.optim.Adam(self._actor_params, lr=cfg.actor_lr)
        self.critic_optimizer = torch.optim.Adam(self._critic_params, lr=cfg.critic_lr)
        self.num_updates = 0

    def update(
        self,
        buffer: ReplayBuffer,
        num_steps: int,
        *,
        reward_fn: Callable[[TensorDictBase], torch.Tensor] | None = None,
    ) -> dict[str, float]:
        """``num_steps`` critic steps on minibatches of ``buffer``; the actor and both targets step every
        ``policy_delay``-th (MERL's order: critic, then actor, then the targets).

        Args:
            buffer: replay rows (:data:`~daim_torchrl.buffers.LEARNER_KEYS`), with a ``batch_size``.
            num_steps: critic steps.
            reward_fn: ``batch -> (N, 1)`` rewards replacing the stored ones (MERL: r_d x 10).

        Returns:
            ``{"loss_actor": mean over actor steps (0 if none), "loss_value": mean, "num_steps"}``.

        Raises:
            ValueError: ``num_steps < 1``, an empty buffer, a batch missing a replay key.
            FloatingPointError: a non-finite loss (nothing stepped with it).
        """
        if isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps < 1:
            raise ValueError(f"num_steps must be an integer >= 1, got {num_steps!r}")
        if len(buffer) == 0:
            raise ValueError("TD3 update on an empty replay buffer: extend it before calling update")
        value_sum, actor_sum, actor_steps = 0.0, 0.0, 0
        with torch.random.fork_rng(devices=[]):
            torch.set_rng_state(self._noise_state)
            for step in range(num_steps):
                batch = buffer.sample()
                if step == 0:
                    check_replay_batch(batch, "TD3")
                batch = batch.to(self.device)
                if reward_fn is not None:
                    batch.set(keys.NEXT_AGENT_REWARD, checked_reward(reward_fn(batch), batch, "TD3"))
                loss_value, _ = self.loss.value_loss(batch)
                self._check(loss_value, "loss_value", step, num_steps)
                self.critic_optimizer.zero_grad(set_to_none=True)
                loss_value.backward()
                self.critic_optimizer.step()
                value_sum += float(loss_value.detach())
                self.num_updates += 1
                if self.num_updates % self.cfg.policy_delay == 0:
                    loss_actor, _ = self.loss.actor_loss(batch)
                    self._check(loss_actor, "loss_actor", step, num_steps)
                    self.actor_optimizer.zero_grad(set_to_none=True)
                    loss_actor.backward()
                    self.actor_optimizer.step()
                    self.target_updater.step()
                    actor_sum += float(loss_actor.detach())
                    actor_steps += 1
            self._noise_state = torch.get_rng_state()
        return {"loss_actor": actor_sum / max(actor_steps, 1), "loss_value": value_sum / num_steps,
                "num_steps": num_steps}

    def _check(self, loss: torch.Tensor, name: str, step: int, num_steps: int) -> None:
        if not bool(torch.isfinite(loss)):
            raise FloatingPointError(
                f"TD3 update step {step} of {num_steps} (learner update {self.num_updates}): non-finite {name} "
                f"({float(loss)}); check the replay batch for NaN/inf observations, actions or rewards"
            )

    def actor_flat(self) -> torch.Tensor:
        """``(P,)`` detached copy of the actor's parameters (:mod:`daim_torchrl.policies.flat` layout)."""
        return module_to_flat(self.actor)

    def load_actor_flat(self, flat: torch.Tensor) -> None:
        """Load a ``(P,)`` policy vector into the actor and hard re-sync its target; clears the actor's Adam state."""
        if isinstance(flat, torch.Tensor) and not bool(torch.isfinite(flat).all()):
            raise ValueError("TD3 load_actor_flat: flat contains NaN or inf")
        flat_to_module(flat.to(self.device), self.actor)
        with torch.no_grad():
            self.loss.target_actor_network_params.data.update_(self.loss.actor_network_params.data)
        self.actor_optimizer.state.clear()

    def state_dict(self) -> dict[str, Any]:
        """A snapshot (copies, not views) of the nets, targets, optimizers, the noise stream, the update count
        and the configs."""
        return {
            "loss": copy.deepcopy(self.loss.state_dict()),
            "actor_optimizer": copy.deepcopy(self.actor_optimizer.state_dict()),
            "critic_optimizer": copy.deepcopy(self.critic_optimizer.state_dict()),
            "noise_state": self._noise_state.clone(),
            "num_updates": self.num_updates,
            "cfg": dataclasses.asdict(self.cfg),
            "actor_cfg": dataclasses.asdict(self.actor_cfg),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` in place (nothing of ``state`` is aliased).

        Raises:
            ValueError: the state was written by a learner of another architecture or config.
        """
        for name, own in (("cfg", self.cfg), ("actor_cfg", self.actor_cfg)):
            if state[name] != dataclasses.asdict(own):
                raise ValueError(f"TD3 checkpoint has {name}={state[name]}, this learner has {own}")
        self.loss.load_state_dict(state["loss"])
        self.actor_optimizer.load_state_dict(copy.deepcopy(state["actor_optimizer"]))
        self.critic_optimizer.load_state_dict(copy.deepcopy(state["critic_optimizer"]))
        self._noise_state = state["noise_state"].clone()
        self.num_updates = int(state["num_updates"])


__all__ = ["TD3Config", "TD3Learner"]
