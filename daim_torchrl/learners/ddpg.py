"""Per-class DDPG on the island (paper section 3.2, "Reinforcing Class-Specific Behaviors"; Algorithm 4 line 6).

:class:`DDPGLearner` trains one actor of the paper's architecture (:func:`~daim_torchrl.policies.make_actor`) on
the dense class reward r_d, off-policy, from the class's replay buffer R_i that the mainland fills. It is
TorchRL's :class:`~torchrl.objectives.DDPGLoss` with its keys remapped to the replay row layout of
:data:`daim_torchrl.buffers.LEARNER_KEYS`, a TD(0) value estimator, :class:`~torchrl.objectives.SoftUpdate`
target networks and two Adam optimizers. No exploration noise is added: the learner never acts, it only
replays experience collected by the mainland's populations.

Replay rows have batch ``(N,)`` and the keys ``("agents", "observation")`` (N, obs_dim), ``("agents", "action")``
(N, action_dim), ``("next", "agents", "observation")`` (N, obs_dim), ``("next", "agents", "reward")`` (N, 1),
``("next", "done")`` (N, 1) and ``("next", "terminated")`` (N, 1); done and terminated must have the reward's
shape (TorchRL's value estimators broadcast them against it). TD(0) bootstraps through truncation (the 50-step
time limit) and stops only at ``terminated``.

The actor is a plain ``TensorDictModule`` whose parameters the loss shares, so a trained actor drops into its
class's :class:`~daim_torchrl.policies.PolicyPool` as is (:meth:`DDPGLearner.actor_flat`), and archive weights
loaded with :meth:`DDPGLearner.load_actor_flat` are trained from at once (the targets are re-synced then).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import itertools
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.data import ReplayBuffer
from torchrl.modules import ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from daim_torchrl import keys
from daim_torchrl.buffers import LEARNER_KEYS
from daim_torchrl.policies import ActorConfig, flat_to_module, make_actor, module_to_flat
from daim_torchrl.validation import Validated, param

#: Key the critic writes: Q(s, a) per row, (N, 1).
STATE_ACTION_VALUE = keys.STATE_ACTION_VALUE

#: Keys a sampled replay batch must hold: the replay row layout of ``daim_torchrl.buffers``.
REQUIRED_KEYS = LEARNER_KEYS

LossFunction = Literal["l2", "l1", "smooth_l1"]


@dataclass(frozen=True)
class DDPGConfig(Validated):
    """DDPG hyperparameters. The paper gives only the architecture (3 hidden ReLU layers for actor and critic);
    every other value is taken from a named source.

    Sources: Lillicrap et al. 2016, the DDPG paper DA-IM cites (gamma 0.99, tau 1e-3, actor lr 1e-4, critic lr
    1e-3, critic L2 1e-2); TorchRL's DDPG recipe (``sota-implementations/ddpg/config.yaml``: gamma 0.99, Adam lr
    3e-4 and weight decay 1e-4 for both nets, polyak 0.995 i.e. tau 0.005, l2 loss, batch 256, no gradient
    clipping); MERL (Khadka et al. 2019, whose parameters the DA-IM paper reuses for its baselines;
    ``ShawK91/MERL`` ``train.py``: gamma 0.997, tau 5e-3, lr 1e-3 for both, hidden 100).

    The minibatch size is not a field: it is the replay buffer's own ``batch_size``
    (:class:`~daim_torchrl.buffers.ReplayConfig`, 256, TorchRL's recipe). The number of minibatches per island
    step is the ``num_steps`` of :meth:`DDPGLearner.update` (paper: N = 1000).

    Examples:
        >>> DDPGConfig().gamma, DDPGConfig().tau
        (0.99, 0.005)
        >>> DDPGConfig(tau=0.0)
        Traceback (most recent call last):
        ...
        daim_torchrl.config.ConfigError: DDPGConfig.tau: must be a finite number in (0, 1], got 0.0
    """

    gamma: float = param(0.99, ge=0, lt=1)
    """Discount of the TD(0) target. TorchRL recipe and Lillicrap et al. (MERL: 0.997). With 50-step episodes
    the effective horizon 1 / (1 - gamma) = 100 covers a whole episode."""
    tau: float = param(0.005, gt=0, le=1)
    """Polyak rate of the target networks, ``target <- (1 - tau) target + tau online`` after every minibatch.
    TorchRL recipe (``target_update_polyak: 0.995``) and MERL (5e-3); Lillicrap et al. use 1e-3."""
    actor_lr: float = param(1e-4, gt=0)
    """Adam learning rate of the actor, Lillicrap et al. (TorchRL recipe 3e-4, MERL 1e-3). Measured on
    cooperative mining (``docs/notebook.md``, "DDPG learns a class-specific skill"): with the recipe's 3e-4 for both nets the actor's tanh outputs
    saturate at +-1 within 250 minibatches, the rovers walk off the map, and the actor only recovers after about
    2000 minibatches; with 1e-4 / 1e-3 it reaches the same plateau about 1000 minibatches sooner. The mining
    observations are small (ore features have a standard deviation of about 0.1), so a fresh actor's output
    barely depends on its input and a fast actor first learns a constant direction."""
    critic_lr: float = param(1e-3, gt=0)
    """Adam learning rate of the critic, Lillicrap et al. and MERL (TorchRL recipe 3e-4). A critic that learns
    faster than the actor moves is what makes the actor lr above work."""
    weight_decay: float = param(1e-4, ge=0)
    """Adam weight decay of both nets. TorchRL recipe (Lillicrap et al.: 1e-2 on the critic only; MERL: 0)."""
    critic_hidden_dim: int = param(64, ge=1)
    """Width of every hidden layer of the critic. The paper gives none; 64 is the actor's width
    (:class:`~daim_torchrl.policies.ActorConfig`), MERL uses 100 and TorchRL's recipe 256."""
    critic_num_hidden_layers: int = param(3, ge=1)
    """Hidden ReLU layers of the critic; 3 in the paper (section 4.4.1)."""
    loss_function: LossFunction = "l2"
    """Critic regression loss, TorchRL's ``DDPGLoss`` default and recipe ("l2")."""
    grad_clip_norm: float | None = param(None, gt=0)
    """Max global gradient norm of each net per minibatch, or ``None`` for no clipping. Neither TorchRL's recipe
    nor MERL clips (MERL's line is commented out); dense rewards lie in [0, 1], so Q is bounded by
    1 / (1 - gamma)."""


class StateActionCritic(torch.nn.Module):
    """Q(s, a): ``concat(observation, action)`` -> hidden ReLU layers -> 1.

    Args:
        obs_dim: observation size.
        action_dim: action size.
        hidden_dim: width of every hidden layer.
        num_hidden_layers: number of hidden ReLU layers (3 in the paper).
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden_dim: int, num_hidden_layers: int) -> None:
        super().__init__()
        widths = [obs_dim + action_dim] + [hidden_dim] * num_hidden_layers
        layers: list[torch.nn.Module] = []
        for fan_in, fan_out in itertools.pairwise(widths):
            layers += [torch.nn.Linear(fan_in, fan_out), torch.nn.ReLU()]
        layers.append(torch.nn.Linear(hidden_dim, 1))
        self.net = torch.nn.Sequential(*layers)

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(..., obs_dim)``, ``(..., action_dim)`` -> ``(..., 1)``."""
        return self.net(torch.cat([observation, action], dim=-1))


class DDPGLearner:
    """DDPG on one agent class's dense reward, from its replay buffer (Algorithm 4 line 6).

    Args:
        actor_cfg: architecture of the class's policies; the actor is ``make_actor(actor_cfg)``.
        cfg: hyperparameters.
        device: device of the nets; sampled batches are moved to it.
        seed: seeds the initial weights of actor and critic. Torch's global RNG is left untouched, and the
            same seed gives the same learner. Minibatch sampling is the buffer's own RNG
            (``ClassReplayBuffers`` seeds it per class).

    Attributes:
        actor: the trained ``TensorDictModule``, ``("agents", "observation")`` (..., obs_dim) ->
            ``("agents", "action")`` (..., action_dim). Its parameters are the loss's parameters.
        critic: ``ValueOperator`` (observation, action) -> ``("agents", "state_action_value")`` (..., 1).
        loss: the TorchRL ``DDPGLoss`` (holds the target networks).
        target_updater: the ``SoftUpdate``.
        num_updates: minibatch steps taken so far (over all :meth:`update` calls).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from daim_torchrl import keys
        >>> from daim_torchrl.policies import ActorConfig
        >>> learner = DDPGLearner(ActorConfig(obs_dim=16), DDPGConfig(), seed=0)
        >>> n = 64
        >>> rows = TensorDict({
        ...     keys.OBSERVATION: torch.randn(n, 16), keys.ACTION: torch.rand(n, 3) * 2 - 1,
        ...     keys.NEXT_OBSERVATION: torch.randn(n, 16), keys.NEXT_AGENT_REWARD: torch.rand(n, 1),
        ...     keys.NEXT_DONE: torch.zeros(n, 1, dtype=torch.bool),
        ...     keys.NEXT_TERMINATED: torch.zeros(n, 1, dtype=torch.bool)}, batch_size=[n])
        >>> buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=32)
        >>> _ = buffer.extend(rows)
        >>> stats = learner.update(buffer, num_steps=3)
        >>> sorted(stats), learner.num_updates
        (['loss_actor', 'loss_value', 'num_steps'], 3)
        >>> learner.actor_flat().shape  # drop it into the class's PolicyPool
        torch.Size([9603])
    """

    def __init__(
        self,
        actor_cfg: ActorConfig,
        cfg: DDPGConfig | None = None,
        *,
        device: torch.device | str = "cpu",
        seed: int,
    ) -> None:
        cfg = checked_learner_args(actor_cfg, cfg, DDPGConfig, seed)
        self.actor_cfg = actor_cfg
        self.cfg = cfg
        self.device = torch.device(device)
        self.seed = seed

        # Initialise on CPU under a forked global RNG: nn.Linear draws from it, and the caller's RNG stream
        # must not depend on how many learners were built.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            actor = make_actor(actor_cfg)
            critic_net = StateActionCritic(
                actor_cfg.obs_dim, actor_cfg.action_dim, cfg.critic_hidden_dim, cfg.critic_num_hidden_layers
            )
        self.actor: TensorDictModule = actor.to(self.device)
        self.critic = ValueOperator(
            critic_net.to(self.device), in_keys=[keys.OBSERVATION, keys.ACTION], out_keys=[STATE_ACTION_VALUE]
        )
        self.loss = DDPGLoss(
            self.actor, self.critic, loss_function=cfg.loss_function, delay_actor=True, delay_value=True
        )
        self.loss.set_keys(
            reward=keys.AGENT_REWARD,
            done=keys.DONE,
            terminated=keys.TERMINATED,
            state_action_value=STATE_ACTION_VALUE,
        )
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=cfg.tau)
        self._actor_params = list(self.loss.actor_network_params.values(True, True))
        self._critic_params = list(self.loss.value_network_params.values(True, True))
        self.actor_optimizer = torch.optim.Adam(
            self._actor_params, lr=cfg.actor_lr, weight_decay=cfg.weight_decay
        )
        self.critic_optimizer = torch.optim.Adam(
            self._critic_params, lr=cfg.critic_lr, weight_decay=cfg.weight_decay
        )
        self.num_updates = 0

    # ------------------------------------------------------------------ training
    def update(
        self,
        buffer: ReplayBuffer,
        num_steps: int,
        *,
        frozen_outputs: Sequence[int] = (),
        reward_fn: Callable[[TensorDictBase], torch.Tensor] | None = None,
    ) -> dict[str, float]:
        """Take ``num_steps`` DDPG minibatch steps on samples of ``buffer`` (Algorithm 4 line 6).

        Each step samples one minibatch of the buffer's ``batch_size`` rows, computes the critic's TD(0) loss
        and the actor's loss -Q(s, actor(s)) on the same batch with the same (pre-step) parameters, checks both
        are finite, steps both Adam optimizers and soft-updates the targets.

        Args:
            buffer: the class's replay buffer R_i (a TorchRL ``TensorDictReplayBuffer`` with a ``batch_size``,
                e.g. ``ClassReplayBuffers[class_index]``), rows as in the module docstring.
            num_steps: minibatches N (paper: 1000 per island step).
            frozen_outputs: action components the actor does not learn (``(2,)``: the fire output,
                ``IslandConfig.fire="parent"``). They stay the same function of the state, bit for bit: the hidden
                layers and these outputs' rows of the last layer are held at their values from the start of the
                call (restored after every optimizer step, as Adam's weight decay would move them), and the actor
                loss's gradient through them is blocked; only the other outputs' rows of the last layer learn
                (holding the last-layer rows alone would let hidden-layer learning flip the fire decision:
                docs/islands.md). The actor's forward is unchanged.
            reward_fn: ``batch -> (N, 1)`` rewards replacing ``("next", "agents", "reward")`` in every sampled
                minibatch (reward shaping; the buffer itself is not changed). ``None``: the stored reward.

        Returns:
            ``{"loss_actor": mean over steps, "loss_value": mean over steps, "num_steps": num_steps}``.

        Raises:
            ValueError: ``num_steps < 1``, an empty buffer, or a batch missing a replay key (named) or whose
                done / terminated shape differs from the reward's.
            FloatingPointError: a non-finite loss, naming the step; nothing was stepped with it (the learner
                holds the parameters, optimizer state and targets of the previous step).
        """
        if isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps < 1:
            raise ValueError(f"num_steps must be an integer >= 1, got {num_steps!r}")
        if len(buffer) == 0:
            raise ValueError(
                "DDPG update on an empty replay buffer: the mainland has not stored any transition of this "
                "class yet (extend the buffer before calling update)"
            )
        frozen = sorted({int(i) for i in frozen_outputs})
        if any(i < 0 or i >= self.actor_cfg.action_dim for i in frozen):
            raise ValueError(f"frozen_outputs must be action indices in [0, {self.actor_cfg.action_dim}), got {frozen}")
        sums = torch.zeros(2, device=self.device)
        with _frozen_outputs(self.actor, frozen) as hold:
            for step in range(num_steps):
                batch = buffer.sample()
                if step == 0:
                    check_replay_batch(batch)
                batch = batch.to(self.device)
                if reward_fn is not None:
                    batch.set(keys.NEXT_AGENT_REWARD, checked_reward(reward_fn(batch), batch))
                sums += self._step(batch, step, num_steps, hold)
        means = (sums / num_steps).tolist()
        return {"loss_actor": means[0], "loss_value": means[1], "num_steps": num_steps}

    def _step(
        self, batch: TensorDictBase, step: int, num_steps: int, hold: Callable[[], None] | None = None
    ) -> torch.Tensor:
        """One minibatch step; returns the detached ``(loss_actor, loss_value)``. ``hold`` runs after the
        optimizer steps and before the target update (it restores frozen outputs' rows)."""
        loss_value, _ = self.loss.loss_value(batch)
        loss_actor, _ = self.loss.loss_actor(batch)
        both = torch.stack([loss_actor.detach(), loss_value.detach()])
        if not bool(torch.isfinite(both).all()):
            raise FloatingPointError(
                f"DDPG update step {step} of {num_steps} (learner update {self.num_updates}): non-finite loss "
                f"(loss_actor={both[0].item()}, loss_value={both[1].item()}); no optimizer was stepped. "
                "Check the replay batch for NaN/inf observations, actions or rewards."
            )
        self.critic_optimizer.zero_grad(set_to_none=True)
        self.actor_optimizer.zero_grad(set_to_none=True)
        # The critic loss reaches only critic params (targets are buffers), the actor loss only actor params
        # (the loss uses detached critic params), so one backward pass serves both optimizers.
        (loss_value + loss_actor).backward()
        if self.cfg.grad_clip_norm is not None:
            torch.nn.utils.clip_grad_norm_(self._critic_params, self.cfg.grad_clip_norm)
            torch.nn.utils.clip_grad_norm_(self._actor_params, self.cfg.grad_clip_norm)
        self.critic_optimizer.step()
        self.actor_optimizer.step()
        if hold is not None:
            hold()
        self.target_updater.step()
        self.num_updates += 1
        return both

    # ------------------------------------------------------------------ flat vectors
    def actor_flat(self) -> torch.Tensor:
        """``(P,)`` detached copy of the actor's parameters, in the layout of :mod:`daim_torchrl.policies.flat`."""
        return module_to_flat(self.actor)

    def load_actor_flat(self, flat: torch.Tensor, *, reset_optimizer: bool = True) -> None:
        """Load a ``(P,)`` policy vector (e.g. from an archive) into the actor and hard re-sync the targets.

        The loss shares the actor's parameters, so the next :meth:`update` trains from ``flat``. Both target
        networks are set equal to their online nets, as at construction, so that the TD targets are not
        computed with the previous policy.

        Args:
            flat: ``(P,)`` with ``P = num_params(actor_cfg)``.
            reset_optimizer: clear the actor's Adam moments, which belong to the previous weights.

        Raises:
            ValueError: wrong shape, or non-finite values.
        """
        if isinstance(flat, torch.Tensor) and not bool(torch.isfinite(flat).all()):
            raise ValueError("DDPG load_actor_flat: flat contains NaN or inf")
        flat_to_module(flat.to(self.device) if isinstance(flat, torch.Tensor) else flat, self.actor)
        self.sync_targets()
        if reset_optimizer:
            self.actor_optimizer.state.clear()

    def sync_targets(self) -> None:
        """Hard-copy actor and critic into their target networks."""
        with torch.no_grad():
            self.loss.target_actor_network_params.data.update_(self.loss.actor_network_params.data)
            self.loss.target_value_network_params.data.update_(self.loss.value_network_params.data)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Actor, critic, both targets, both optimizers, the update count and the config."""
        return {
            "loss": self.loss.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "num_updates": self.num_updates,
            "cfg": dataclasses.asdict(self.cfg),
            "actor_cfg": dataclasses.asdict(self.actor_cfg),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` in place (the actor module and its parameter objects are kept; nothing of
        ``state`` is aliased).

        Raises:
            ValueError: the checkpoint was written by a learner of another architecture or config.
        """
        for name, own in (("cfg", self.cfg), ("actor_cfg", self.actor_cfg)):
            if name in state and state[name] != dataclasses.asdict(own):
                raise ValueError(f"DDPG checkpoint has {name}={state[name]}, this learner has {own}")
        self.loss.load_state_dict(state["loss"])
        # Optimizer.load_state_dict keeps the given tensors when dtype and device match: copy them, or two
        # learners restored from one in-memory state would step each other's Adam moments.
        self.actor_optimizer.load_state_dict(copy.deepcopy(state["actor_optimizer"]))
        self.critic_optimizer.load_state_dict(copy.deepcopy(state["critic_optimizer"]))
        self.num_updates = int(state["num_updates"])


@contextlib.contextmanager
def _frozen_outputs(actor: TensorDictModule, frozen: list[int]) -> Iterator[Callable[[], None]]:
    """:meth:`DDPGLearner.update`'s ``frozen_outputs``: while open, a gradient mask on the actor's output (a
    forward hook on its network; the values are untouched); yields ``hold()``, which writes the hidden layers
    and the frozen outputs' last-layer rows back after an optimizer step. With no frozen output it does
    nothing."""
    if not frozen:
        yield lambda: None
        return
    net = actor.module
    last = [m for m in net.modules() if isinstance(m, torch.nn.Linear)][-1]
    rows = torch.tensor(frozen, device=last.weight.device)
    weight, bias = last.weight.detach()[rows].clone(), last.bias.detach()[rows].clone()
    own = {id(last.weight), id(last.bias)}
    hidden = [(p, p.detach().clone()) for p in net.parameters() if id(p) not in own]
    keep = torch.ones(last.out_features, device=last.weight.device)
    keep[rows] = 0.0

    def mask(module, inputs, output):
        if output.requires_grad:
            output.register_hook(lambda grad: grad * keep)
        return output

    def hold() -> None:
        with torch.no_grad():
            last.weight[rows] = weight
            last.bias[rows] = bias
            for p, saved in hidden:
                p.copy_(saved)

    handle = net.register_forward_hook(mask)
    try:
        yield hold
    finally:
        handle.remove()


def checked_learner_args(actor_cfg: ActorConfig, cfg, config_type: type, seed: int):
    """``cfg`` (``config_type()`` when None), after checking a learner's constructor arguments: TypeError for an
    ``actor_cfg`` or ``cfg`` of another type, ValueError for a seed that is not an integer."""
    if not isinstance(actor_cfg, ActorConfig):
        raise TypeError(f"actor_cfg must be an ActorConfig, got {type(actor_cfg).__name__}")
    cfg = config_type() if cfg is None else cfg
    if not isinstance(cfg, config_type):
        raise TypeError(f"cfg must be a {config_type.__name__}, got {type(cfg).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    return cfg


def checked_reward(reward: torch.Tensor, batch: TensorDictBase, learner: str = "DDPG") -> torch.Tensor:
    """``reward`` if it is a tensor of the batch's reward shape (N, 1), else a ValueError naming ``learner``."""
    expected = batch.get(keys.NEXT_AGENT_REWARD).shape
    if not isinstance(reward, torch.Tensor) or reward.shape != expected:
        got = tuple(reward.shape) if isinstance(reward, torch.Tensor) else type(reward).__name__
        raise ValueError(f"{learner} reward_fn must return a tensor of the reward's shape {tuple(expected)}, got {got}")
    return reward


def check_replay_batch(batch: TensorDictBase, learner: str = "DDPG") -> None:
    """A ValueError naming ``learner`` and the key when a sampled batch lacks a replay key of
    :data:`REQUIRED_KEYS` or its done / terminated shape differs from the reward's."""
    present = set(batch.keys(include_nested=True, leaves_only=True))
    missing = [key for key in REQUIRED_KEYS if key not in present]
    if missing:
        raise ValueError(f"{learner} replay batch lacks the key(s) {missing}; rows need {list(REQUIRED_KEYS)}")
    reward_shape = batch.get(keys.NEXT_AGENT_REWARD).shape
    for key in (keys.NEXT_DONE, keys.NEXT_TERMINATED):
        if batch.get(key).shape != reward_shape:
            raise ValueError(
                f"{learner} replay batch: {key} has shape {tuple(batch.get(key).shape)} but the reward "
                f"{keys.NEXT_AGENT_REWARD} has {tuple(reward_shape)}; they must match (flatten transitions to "
                "single-agent rows, as ClassReplayBuffers does)"
            )
