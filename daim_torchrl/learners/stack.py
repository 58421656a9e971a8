"""Many learners of one architecture updated as one stack: the machinery shared by :mod:`.ddpg_stack` and
:mod:`.td3_stack`.

A stack of L learners keeps, for the length of one ``update`` call, each network of the L learners as one flat
parameter matrix ``(L, P)`` (:class:`FlatLayout` gives every layer's view into a row), runs each layer for all L
learners in one ``torch.baddbmm`` (:func:`stacked_mlp`), takes the gradient of the summed losses with one autograd
call (learner l's loss reaches only row l, so row l's gradient is learner l's own) and steps Adam for all rows at
once (:class:`StackedAdam`, one step count per learner). The learners own their state: :meth:`LearnerStack.gather`
copies parameters, targets and Adam moments in at the start of the call and :meth:`LearnerStack.scatter` writes
them back at its end, so a learner used alone, checkpointed or sent to a Ray actor is unchanged.

Shapes: L learners, B rows per minibatch, S minibatch steps. Minibatches are drawn for all S steps at once from
each learner's own buffer (``buffer.sample(S * B)``: uniform with replacement, as S draws of B), so the hot loop
over S touches no buffer.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer

from daim_torchrl import keys
from daim_torchrl.learners.ddpg import check_replay_batch, checked_reward

#: A critic's regression loss by ``loss_function`` name, element-wise (TorchRL's ``distance_loss``).
DISTANCE = {"l2": F.mse_loss, "l1": F.l1_loss, "smooth_l1": F.smooth_l1_loss}


@dataclass(frozen=True)
class FlatLayout:
    """Where each parameter tensor of a network sits in its flat row: ``shapes[k]`` at columns
    ``offsets[k] : offsets[k] + numel(shapes[k])``."""

    shapes: tuple[torch.Size, ...]
    offsets: tuple[int, ...]
    size: int

    @classmethod
    def of(cls, tensors: Sequence[torch.Tensor]) -> FlatLayout:
        shapes = tuple(t.shape for t in tensors)
        offsets, total = [], 0
        for shape in shapes:
            offsets.append(total)
            total += math.prod(shape)
        return cls(shapes, tuple(offsets), total)

    def views(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """``flat`` (L, P) -> per tensor a view ``(L, *shape)`` (autograd flows back into ``flat``)."""
        L = flat.shape[0]
        return [flat[:, o : o + math.prod(s)].view(L, *s) for s, o in zip(self.shapes, self.offsets, strict=True)]

    def flatten(self, tensors: Sequence[torch.Tensor]) -> torch.Tensor:
        """One learner's tensors (in layout order) -> ``(P,)``."""
        return torch.cat([t.detach().reshape(-1) for t in tensors])

    def leaves(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """Per tensor a leaf ``(L, *shape)`` that requires grad and shares ``flat``'s storage: an in-place change
        of ``flat`` (an optimizer step) is seen by the leaves, and their gradients come back per tensor."""
        return [view.detach().requires_grad_(True) for view in self.views(flat)]

    @staticmethod
    def cat_grads(grads: Sequence[torch.Tensor]) -> torch.Tensor:
        """Per-tensor gradients ``(L, *shape)``, in layout order -> ``(L, P)``."""
        return torch.cat([g.reshape(g.shape[0], -1) for g in grads], 1)

    def split(self, row: torch.Tensor) -> list[torch.Tensor]:
        """``(P,)`` -> the tensors of one learner, in layout order (views of ``row``)."""
        return [row[o : o + math.prod(s)].view(s) for s, o in zip(self.shapes, self.offsets, strict=True)]


def linear_layers(net: torch.nn.Module) -> list[torch.nn.Module]:
    """The layers of a ``torch.nn.Sequential`` of ``Linear`` layers and element-wise activations, in order.

    Raises:
        TypeError: ``net`` is not a Sequential, or holds a module other than Linear, ReLU, Tanh, Identity.
    """
    if not isinstance(net, torch.nn.Sequential):
        raise TypeError(f"a learner stack needs nn.Sequential networks, got {type(net).__name__}")
    allowed = (torch.nn.Linear, torch.nn.ReLU, torch.nn.Tanh, torch.nn.Identity)
    layers = list(net)
    bad = [type(m).__name__ for m in layers if not isinstance(m, allowed)]
    if bad:
        raise TypeError(f"a learner stack runs Linear, ReLU, Tanh and Identity layers only, got {bad}")
    return layers


def stacked_mlp(layers: Sequence[torch.nn.Module], params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """The Sequential ``layers`` of every learner at once: ``x`` (L, B, in) -> (L, B, out).

    ``params`` are the Linear layers' ``(L, out, in)`` weights and ``(L, out)`` biases in order (weight, bias, ...);
    activations run as they are (element-wise). Row l of the output is ``layers`` with learner l's parameters
    applied to ``x[l]``, as ``F.linear`` computes it, up to float summation order.
    """
    k = 0
    for layer in layers:
        if isinstance(layer, torch.nn.Linear):
            weight, bias = params[k], params[k + 1]
            k += 2
            x = torch.baddbmm(bias.unsqueeze(-2), x, weight.transpose(-1, -2))
        else:
            x = layer(x)
    return x


@dataclass
class StackedAdam:
    """``torch.optim.Adam`` (L2 weight decay, no amsgrad) on a ``(L, P)`` parameter matrix, one step count per row.

    Row l follows exactly the update ``torch.optim.Adam`` makes on learner l's own tensors (the same formula, in
    the same order of operations); only rows whose ``active`` flag is set step (their count advances), the others
    keep their parameters and moments bit for bit. torch's Adam keeps one step count per tensor, which a stack
    cannot use: a learner's moments may be reset alone, and learners may take different numbers of steps.

    Attributes:
        exp_avg, exp_avg_sq: (L, P) first and second moments; steps: (L,) float64 step counts.
    """

    lr: float
    betas: tuple[float, float]
    eps: float
    weight_decay: float
    exp_avg: torch.Tensor
    exp_avg_sq: torch.Tensor
    steps: torch.Tensor

    def step(self, param: torch.Tensor, grad: torch.Tensor, active: torch.Tensor | None = None) -> None:
        """One Adam step of ``param`` (L, P) in place with ``grad`` (L, P); ``active`` (L,) bool or None (all)."""
        beta1, beta2 = self.betas
        with torch.no_grad():
            if self.weight_decay != 0:
                grad = grad.add(param, alpha=self.weight_decay)
            if active is None:
                self.steps += 1
                self.exp_avg.lerp_(grad, 1 - beta1)
                self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                exp_avg, exp_avg_sq = self.exp_avg, self.exp_avg_sq
            else:
                self.steps += active.to(self.steps.dtype)
                rows = active.unsqueeze(1)
                exp_avg = torch.where(rows, self.exp_avg.lerp(grad, 1 - beta1), self.exp_avg)
                exp_avg_sq = torch.where(rows, (self.exp_avg_sq * beta2).addcmul_(grad, grad, value=1 - beta2),
                                         self.exp_avg_sq)
                self.exp_avg.copy_(exp_avg)
                self.exp_avg_sq.copy_(exp_avg_sq)
            steps = self.steps.clamp(min=1)  # a row that never stepped is masked out below
            step_size = (self.lr / (1 - beta1**steps)).to(param.dtype).unsqueeze(1)
            bias_correction2_sqrt = ((1 - beta2**steps) ** 0.5).to(param.dtype).unsqueeze(1)
            denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
            update = exp_avg / denom * step_size
            if active is None:
                param.sub_(update)
            else:
                param.sub_(torch.where(active.unsqueeze(1), update, torch.zeros_like(update)))


def clip_rows(grad: torch.Tensor, max_norm: float | None) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` of each row of ``grad`` (L, P) on its own: rows whose norm exceeds
    ``max_norm`` are scaled by ``max_norm / (norm + 1e-6)``; ``None`` returns ``grad`` as is."""
    if max_norm is None:
        return grad
    norm = grad.norm(dim=1, keepdim=True)
    return grad * (max_norm / (norm + 1e-6)).clamp(max=1.0)


class LearnerStack:
    """The shared part of :class:`~daim_torchrl.learners.DDPGStack` and :class:`~daim_torchrl.learners.TD3Stack`:
    checks, minibatches for all steps, and moving parameters and Adam state between the learners and the stack.

    Args:
        learners: L learners of one class (``learner_type``), one architecture and one config.
        learner_type: the learner class the stack batches (named in errors).

    Raises:
        TypeError: a learner of another type, or networks the stack cannot run (:func:`linear_layers`).
        ValueError: no learner, or learners whose architecture, config or device differ (the learner named).
    """

    name = "learner"

    def __init__(self, learners: Sequence, learner_type: type) -> None:
        learners = list(learners)
        if not learners:
            raise ValueError(f"a {self.name} stack needs at least one learner")
        for i, learner in enumerate(learners):
            if not isinstance(learner, learner_type):
                raise TypeError(f"{self.name} stack: learner {i} is a {type(learner).__name__}, not a "
                                f"{learner_type.__name__}")
        first = learners[0]
        for i, learner in enumerate(learners[1:], start=1):
            for attr in ("actor_cfg", "cfg", "device"):
                if getattr(learner, attr) != getattr(first, attr):
                    raise ValueError(f"{self.name} stack: learner {i} has {attr}={getattr(learner, attr)}, learner 0 "
                                     f"has {getattr(first, attr)}; a stack needs one architecture and config")
        self.learners = learners
        self.device = first.device
        self.actor_layers = linear_layers(first.actor.module)

    def __len__(self) -> int:
        return len(self.learners)

    # ------------------------------------------------------------------ minibatches
    def minibatches(self, buffers: Sequence[ReplayBuffer], num_steps: int,
                    reward_fns: Sequence[Callable[[TensorDictBase], torch.Tensor] | None] | None) -> dict:
        """Rows for every step of every learner: ``{key: (L, S, B, ...)}`` for the observation, action, next
        observation, reward (after ``reward_fns[l]``) and terminated flag.

        Raises:
            ValueError: a count of buffers or reward functions other than L, an empty buffer, buffers of different
                minibatch sizes, a batch missing a replay key, or a reward of the wrong shape (the learner named).
        """
        L = len(self.learners)
        if isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps < 1:
            raise ValueError(f"num_steps must be an integer >= 1, got {num_steps!r}")
        buffers = list(buffers)
        reward_fns = [None] * L if reward_fns is None else list(reward_fns)
        for name, got in (("buffers", buffers), ("reward_fns", reward_fns)):
            if len(got) != L:
                raise ValueError(f"{self.name} stack of {L} learners got {len(got)} {name}")
        sizes = [getattr(b, "batch_size", None) for b in buffers]
        for i, (buffer, size) in enumerate(zip(buffers, sizes, strict=True)):
            if len(buffer) == 0:
                raise ValueError(f"{self.name} stack: learner {i}'s replay buffer is empty (extend it before updating)")
            if size != sizes[0] or not isinstance(size, int):
                raise ValueError(f"{self.name} stack: learner {i}'s buffer has batch_size {size}, learner 0's has "
                                 f"{sizes[0]}; a stack needs one minibatch size")
        B = sizes[0]
        out: dict[str, list[torch.Tensor]] = {"obs": [], "action": [], "next_obs": [], "reward": [], "terminated": []}
        for i, (buffer, reward_fn) in enumerate(zip(buffers, reward_fns, strict=True)):
            with warnings.catch_warnings():  # sample(S * B) overrides the buffer's batch_size on purpose
                warnings.simplefilter("ignore")
                rows = buffer.sample(num_steps * B)
            check_replay_batch(rows, f"{self.name} stack learner {i}")
            rows = rows.to(self.device)
            reward = rows.get(keys.NEXT_AGENT_REWARD)
            if reward_fn is not None:
                reward = checked_reward(reward_fn(rows), rows, f"{self.name} stack learner {i}")
            for name, value in (("obs", rows.get(keys.OBSERVATION)), ("action", rows.get(keys.ACTION)),
                                ("next_obs", rows.get(keys.NEXT_OBSERVATION)), ("reward", reward),
                                ("terminated", rows.get(keys.NEXT_TERMINATED))):
                out[name].append(value.reshape(num_steps, B, *value.shape[1:]))
        shapes = {name: {tuple(v.shape) for v in values} for name, values in out.items()}
        for name, seen in shapes.items():
            if len(seen) > 1:
                got = [tuple(v.shape) for v in out[name]]
                raise ValueError(f"{self.name} stack: the learners' {name} rows differ in shape {got}; a stack needs "
                                 "one observation and action size")
        return {name: torch.stack(values) for name, values in out.items()}

    # ------------------------------------------------------------------ moving state
    def gather(self, tensors_of: Callable, optimizer_of: Callable | None = None):
        """``(L, P)`` copies of one network of every learner (``tensors_of(learner)``: its tensors in layout order),
        and its :class:`StackedAdam` state from ``optimizer_of(learner)`` (a ``torch.optim.Adam``; missing moments
        are zeros, as Adam's own first step makes them). Returns ``(layout, flat, adam_or_None)``."""
        lists = [tensors_of(learner) for learner in self.learners]
        layout = FlatLayout.of(lists[0])
        flat = torch.stack([layout.flatten(t) for t in lists])
        if optimizer_of is None:
            return layout, flat, None
        avgs, sqs, steps = [], [], []
        for learner, tensors in zip(self.learners, lists, strict=True):
            optimizer = optimizer_of(learner)
            states = [optimizer.state.get(p, {}) for p in tensors]
            avgs.append(torch.cat([s["exp_avg"].reshape(-1) if s else torch.zeros(p.numel(), dtype=p.dtype,
                                                                                    device=p.device)
                                   for s, p in zip(states, tensors, strict=True)]))
            sqs.append(torch.cat([s["exp_avg_sq"].reshape(-1) if s else torch.zeros(p.numel(), dtype=p.dtype,
                                                                                     device=p.device)
                                  for s, p in zip(states, tensors, strict=True)]))
            counts = {float(s["step"]) if s else 0.0 for s in states}
            if len(counts) != 1:
                raise ValueError(f"{self.name} stack: the Adam step counts of one network differ ({sorted(counts)})")
            steps.append(counts.pop())
        group = optimizer_of(self.learners[0]).param_groups[0]
        if group.get("amsgrad") or group.get("maximize") or group.get("decoupled_weight_decay"):
            raise ValueError(f"{self.name} stack runs plain Adam only (no amsgrad, maximize or decoupled decay)")
        adam = StackedAdam(lr=float(group["lr"]), betas=tuple(group["betas"]), eps=float(group["eps"]),
                           weight_decay=float(group["weight_decay"]), exp_avg=torch.stack(avgs),
                           exp_avg_sq=torch.stack(sqs),
                           steps=torch.tensor(steps, dtype=torch.float64, device=flat.device))
        return layout, flat, adam

    def gather_actor_critic(self, critic: str) -> tuple[tuple, tuple, tuple]:
        """:meth:`gather` of the three networks of a TorchRL actor-critic loss whose critic parameters are
        ``loss.<critic>_network_params`` (DDPG: "value", TD3: "qvalue"): ``(actor, critic, targets)``, each
        ``(layout, flat, adam)``; the actor and critic with their learners' ``actor_optimizer`` and
        ``critic_optimizer``, the targets (target actor then target critic) without one."""
        actor = self.gather(loss_tensors("actor_network_params"), lambda x: x.actor_optimizer)
        value = self.gather(loss_tensors(f"{critic}_network_params"), lambda x: x.critic_optimizer)
        targets = self.gather(loss_tensors("target_actor_network_params", f"target_{critic}_network_params"))
        return actor, value, targets

    def scatter_actor_critic(self, critic: str, networks: tuple[tuple, tuple, tuple]) -> None:
        """:meth:`scatter` of :meth:`gather_actor_critic`'s ``networks`` back into every learner."""
        (actor_layout, actor, actor_adam), (value_layout, value, value_adam), (target_layout, target, _) = networks
        self.scatter(loss_tensors("actor_network_params"), actor_layout, actor, lambda x: x.actor_optimizer,
                     actor_adam)
        self.scatter(loss_tensors(f"{critic}_network_params"), value_layout, value, lambda x: x.critic_optimizer,
                     value_adam)
        self.scatter(loss_tensors("target_actor_network_params", f"target_{critic}_network_params"), target_layout,
                     target)

    def scatter(self, tensors_of: Callable, layout: FlatLayout, flat: torch.Tensor, optimizer_of: Callable | None = None,
                adam: StackedAdam | None = None) -> None:
        """Write ``flat`` (L, P) back into each learner's tensors, and ``adam``'s moments and counts into each
        learner's optimizer state (a learner that never stepped keeps an empty state, as torch's Adam does)."""
        with torch.no_grad():
            for row, learner in enumerate(self.learners):
                tensors = tensors_of(learner)
                for target, value in zip(tensors, layout.split(flat[row]), strict=True):
                    target.copy_(value)
                if adam is None:
                    continue
                optimizer = optimizer_of(learner)
                count = float(adam.steps[row])
                for p, avg, sq in zip(tensors, layout.split(adam.exp_avg[row]), layout.split(adam.exp_avg_sq[row]),
                                      strict=True):
                    if count == 0:
                        optimizer.state.pop(p, None)
                        continue
                    optimizer.state[p] = {"step": torch.tensor(count, dtype=torch.float32),
                                          "exp_avg": avg.clone(), "exp_avg_sq": sq.clone()}


def loss_tensors(*names: str) -> Callable:
    """``learner -> its tensors of learner.loss.<name>`` for each of ``names`` in turn (TorchRL's functional
    parameters, ``values(True, True)`` order: the layout order of :func:`linear_layers`)."""
    def tensors_of(learner) -> list[torch.Tensor]:
        return [t for name in names for t in getattr(learner.loss, name).values(True, True)]
    return tensors_of


def check_finite(losses: torch.Tensor, names: Sequence[str], stack: str, step: int, num_steps: int) -> None:
    """A FloatingPointError naming the learners whose loss of ``losses`` (k, L) is not finite at ``step``."""
    finite = torch.isfinite(losses).all(0)
    if not bool(finite.all()):
        bad = (~finite).nonzero().flatten().tolist()
        values = {n: losses[k, bad].tolist() for k, n in enumerate(names)}
        raise FloatingPointError(f"{stack} stack update step {step} of {num_steps}: non-finite loss of learner(s) "
                                 f"{bad} ({values}); no optimizer was stepped. Check the replay batch for NaN/inf "
                                 "observations, actions or rewards.")
