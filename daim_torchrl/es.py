"""OpenAI-ES with a fixed isotropic Gaussian, as an ask/tell optimizer (paper section 2.3, Algorithm 1).

One ES step is one ``ask``/``tell`` round trip; evaluation (rolling the perturbed policies out and scoring
their novelty, equation 1) lives outside the optimizer::

    candidates = es.ask()             # (Z, P): theta_t + sigma * eps_i        (Algorithm 1 lines 2-3)
    fitness = evaluate(candidates)    # (Z,):   F_i, e.g. novelty psi
    info = es.tell(fitness)           # theta_{t+1}                             (Algorithm 1 line 4)

The update is ``theta_{t+1} = theta_t + lr / (Z * sigma) * sum_i F_i eps_i``: the Monte-Carlo estimate of
the gradient of the Gaussian-smoothed objective ``E[F(theta + sigma * eps)]``, scaled by the step size. The
paper's Algorithm 1 writes ``1 / (2 sigma)`` without the ``1 / Z``; see ``docs/es.md`` for why this module
uses ``1 / (Z sigma)``. Fitness is maximised.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import torch

from daim_torchrl.validation import Validated, param

__all__ = ["ESConfig", "OpenAIES", "centered_ranks"]


@dataclass
class ESConfig(Validated):
    """Hyperparameters of the ES step (Algorithm 1). The paper gives none of them; each field says its source.

    Warning: the defaults are Algorithm 1 literally (raw fitness, plain SGD) and diverge on raw returns (CartPole,
    docs/components.md); the islands use ``rank_normalize=True, antithetic=True`` (``IslandConfig.es``), the
    setting to start from on a new task.
    """

    num_perturbations: int = param(16, ge=1)
    """Z, perturbations per step. Each costs one episode rollout (all Z run in one batched env call), and the
    variance of the gradient estimate falls as 1/Z, so Z trades frames for a cleaner step. Paper: not given;
    16 keeps N ES steps per island iteration at laptop scale (Salimans et al. 2017 and Conti et al. 2018 use
    hundreds to thousands of workers)."""
    sigma: float = param(0.02, gt=0)
    """Fixed standard deviation of the perturbations. Paper: "a fixed variance", value not given; 0.02 is the
    noise std of Salimans et al. 2017 (MuJoCo) and Conti et al. 2018 (NS-ES)."""
    lr: float = param(0.01, gt=0)
    """lambda, the step size. Paper: not given; 0.01 is the step size of Salimans et al. 2017 and Conti et al.
    2018, who use it with Adam. With ``optimizer="sgd"`` the step in parameter space is ``lr * ||g||`` and
    scales with the fitness: see ``docs/es.md``."""
    antithetic: bool = False
    """Mirrored sampling (Salimans et al. 2017): eps comes in pairs (e, -e), rows ``Z/2 + j`` are the negatives
    of rows ``j``, so the constant part of F cancels in the gradient. Needs an even Z. Off by default (the
    paper's Algorithm 1 draws Z independent perturbations)."""
    rank_normalize: bool = False
    """Replace F_i by its centred rank in [-0.5, 0.5] before the update (Salimans et al. 2017 fitness shaping;
    ties share their mean rank). Makes the step invariant to the scale and offset of F. Off by default (not in
    Algorithm 1)."""
    weight_decay: float = param(0.0, ge=0)
    """L2 coefficient c: the ascent direction is ``g - c * theta`` (Salimans et al. 2017 use 0.005). Paper: not
    used, so 0."""
    optimizer: Literal["sgd", "adam"] = "sgd"
    """"sgd": the plain step of Algorithm 1 line 4, ``theta + lr * g``. "adam": Adam on the ascent direction,
    as in the reference implementations of Salimans et al. 2017 and Conti et al. 2018."""
    adam_betas: tuple[float, float] = (0.9, 0.999)
    """Adam's moment decay rates (Kingma & Ba 2015 defaults, also those of Salimans et al. 2017). Only read
    with ``optimizer="adam"``."""
    adam_eps: float = param(1e-8, gt=0)
    """Adam's denominator offset (Kingma & Ba 2015). Only read with ``optimizer="adam"``."""

    def check(self) -> None:
        z = self.num_perturbations
        if self.antithetic and z % 2:
            self.fail("num_perturbations", "even when antithetic=True (eps comes in +/- pairs)")
        if self.rank_normalize and z < 2:
            self.fail("num_perturbations", ">= 2 when rank_normalize=True (ranks of one value are undefined)")
        if not all(0 <= x < 1 for x in self.adam_betas):
            self.fail("adam_betas", "a pair of numbers in [0, 1)")
        self.adam_betas = (float(self.adam_betas[0]), float(self.adam_betas[1]))


def centered_ranks(fitness: torch.Tensor) -> torch.Tensor:
    """Centred ranks of a fitness vector, in [-0.5, 0.5] (Salimans et al. 2017 fitness shaping).

    The lowest value maps to -0.5 and the highest to 0.5, linearly in rank: ``rank / (Z - 1) - 0.5`` with
    ranks 0..Z-1. Tied values share their mean rank, so equal fitness gives equal weight and an all-equal
    vector gives all zeros (no update), whatever the order. The output always sums to zero.

    Args:
        fitness: (Z,) finite values, Z >= 2.

    Returns:
        (Z,) shaped fitness, same dtype and device.

    Examples:
        >>> centered_ranks(torch.tensor([3.0, -1.0, 10.0, 3.0]))
        tensor([ 0.0000, -0.5000,  0.5000,  0.0000])
    """
    if fitness.dim() != 1 or fitness.numel() < 2:
        raise ValueError(f"fitness must have shape (Z,) with Z >= 2, got {tuple(fitness.shape)}")
    _, inverse, counts = torch.unique(fitness, sorted=True, return_inverse=True, return_counts=True)
    first = torch.cumsum(counts, 0) - counts  # ordinal rank of the first member of each tie group
    mean_rank = first.to(fitness.dtype) + (counts.to(fitness.dtype) - 1) / 2
    return mean_rank[inverse] / (fitness.numel() - 1) - 0.5


class OpenAIES:
    """OpenAI-ES (Salimans et al. 2017) with fixed sigma and an ask/tell protocol (Algorithm 1).

    ``ask`` draws ``eps`` (Z, P) and returns the candidates ``theta_t + sigma * eps``; ``tell`` takes their
    fitness and applies ``theta_{t+1} = theta_t + lr * g`` with ``g = 1 / (Z * sigma) * sum_i F_i eps_i``
    (plus ``- weight_decay * theta_t``; Adam instead of the plain step with ``optimizer="adam"``). Every
    ``ask`` must be followed by exactly one ``tell``.

    Sampling order, fixed so that a run can be reproduced from the generator alone: one call
    ``torch.randn((Z, P), generator=generator, dtype=theta.dtype, device=generator.device)``, or with
    ``antithetic=True`` one call for ``(Z // 2, P)`` whose rows are then stacked over their negatives.

    Args:
        theta: (P,) floating-point initial mean theta_0. Copied; the caller's tensor is never written.
        config: step settings; ``ESConfig()`` when None.
        generator: source of the perturbations. Consumed, not copied, so a generator shared with other parts
            keeps one stream. When None, a private generator on ``theta``'s device is seeded from torch's
            global RNG (so ``torch.manual_seed`` fixes the run). Its device may differ from ``theta``'s; eps is
            drawn there and moved.

    Examples:
        >>> import torch
        >>> target = torch.tensor([1.0, -2.0, 0.5])
        >>> def objective(x):  # (Z, P) -> (Z,), maximised
        ...     return -((x - target) ** 2).sum(-1)
        >>> es = OpenAIES(torch.zeros(3), ESConfig(num_perturbations=32, sigma=0.1, lr=0.05, antithetic=True),
        ...               generator=torch.Generator().manual_seed(0))
        >>> start = float(objective(es.theta[None]))
        >>> for _ in range(100):
        ...     info = es.step(objective)
        >>> float(objective(es.theta[None])) > 0.5 * start  # -5.25 at the start, close to 0 at the end
        True
        >>> candidates = es.ask()  # the same round trip by hand
        >>> candidates.shape
        torch.Size([32, 3])
        >>> info = es.tell(objective(candidates))
        >>> sorted(info)
        ['fitness_max', 'fitness_mean', 'grad_norm', 'iteration', 'step_norm']
    """

    def __init__(
        self,
        theta: torch.Tensor,
        config: ESConfig | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        if not isinstance(theta, torch.Tensor) or theta.dim() != 1 or theta.numel() == 0:
            shape = tuple(theta.shape) if isinstance(theta, torch.Tensor) else type(theta).__name__
            raise ValueError(f"theta must be a non-empty 1-D tensor of shape (P,), got {shape}")
        if not theta.is_floating_point():
            raise ValueError(f"theta must have a floating-point dtype, got {theta.dtype}")
        if not bool(torch.isfinite(theta).all()):
            raise ValueError("theta contains NaN or inf")
        config = ESConfig() if config is None else config
        if not isinstance(config, ESConfig):
            raise TypeError(f"config must be an ESConfig, got {type(config).__name__}")
        if generator is None:
            seed = int(torch.randint(0, 2**62, (1,)))
            generator = torch.Generator(device=theta.device).manual_seed(seed)
        self.config = config
        self.generator = generator
        self._theta = theta.detach().clone()
        self._eps: torch.Tensor | None = None
        self.iteration = 0
        self._adam_m = torch.zeros_like(self._theta)
        self._adam_v = torch.zeros_like(self._theta)

    # ------------------------------------------------------------------ properties
    @property
    def theta(self) -> torch.Tensor:
        """(P,) the current mean theta_t, a copy."""
        return self._theta.clone()

    @property
    def num_parameters(self) -> int:
        """P, the length of theta."""
        return self._theta.numel()

    @property
    def pending(self) -> bool:
        """True between an ``ask`` and its ``tell``."""
        return self._eps is not None

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> torch.Tensor:
        """Draw the perturbations and return the candidates to evaluate (Algorithm 1 lines 2-3).

        Returns:
            (Z, P) candidates ``theta_t + sigma * eps_i``, on theta's device and dtype; row i is scored as F_i.

        Raises:
            RuntimeError: an earlier ``ask`` has not been told yet.
        """
        if self._eps is not None:
            raise RuntimeError(
                "OpenAIES.ask() called twice without tell(): evaluate the asked candidates and tell their fitness"
            )
        cfg = self.config
        rows = cfg.num_perturbations // 2 if cfg.antithetic else cfg.num_perturbations
        dev = self.generator.device
        eps = torch.randn((rows, self.num_parameters), generator=self.generator, dtype=self._theta.dtype, device=dev)
        if cfg.antithetic:
            eps = torch.cat([eps, -eps])
        self._eps = eps.to(self._theta.device)
        return self._theta + cfg.sigma * self._eps

    def tell(self, fitness: torch.Tensor | Sequence[float]) -> dict[str, float]:
        """Update theta from the fitness of the asked candidates (Algorithm 1 line 4).

        ``g = 1 / (Z * sigma) * sum_i F_i eps_i`` (F_i replaced by its centred rank with ``rank_normalize``;
        with ``antithetic`` this equals ``1 / (Z * sigma) * sum_j (F_j+ - F_j-) e_j`` over the Z/2 pairs), then
        ``d = g - weight_decay * theta_t`` and ``theta_{t+1} = theta_t + lr * d`` ("sgd") or the Adam step on d.

        Args:
            fitness: (Z,) F_i of the candidates returned by the last :meth:`ask`, in that order (higher is
                better). On a validation error nothing changes and the ask stays pending, so a corrected
                fitness can be told.

        Returns:
            summary: ``grad_norm`` (||g||), ``step_norm`` (||theta_{t+1} - theta_t||), ``fitness_mean`` and
            ``fitness_max`` (of the raw F), ``iteration`` (steps done, after this one).

        Raises:
            RuntimeError: no pending ``ask``.
            ValueError: fitness is not (Z,) or has non-finite entries.
        """
        if self._eps is None:
            raise RuntimeError("OpenAIES.tell() called without ask(): call ask() and evaluate those candidates first")
        cfg = self.config
        z = cfg.num_perturbations
        f = torch.as_tensor(fitness).detach()
        if f.dim() != 1 or f.numel() != z:
            raise ValueError(
                f"OpenAIES.tell: fitness must have shape (num_perturbations,) = ({z},), got {tuple(f.shape)}"
            )
        f = f.to(device=self._theta.device, dtype=self._theta.dtype)
        bad = ~torch.isfinite(f)
        if bool(bad.any()):
            raise ValueError(
                f"OpenAIES.tell (iteration {self.iteration}): fitness has non-finite entries at indices "
                f"{bad.nonzero().squeeze(1).tolist()}"
            )
        eps = self._eps
        weights = centered_ranks(f) if cfg.rank_normalize else f
        grad = (weights @ eps) / (z * cfg.sigma)  # (P,): one matvec over all Z perturbations
        direction = grad - cfg.weight_decay * self._theta if cfg.weight_decay else grad
        step = cfg.lr * direction if cfg.optimizer == "sgd" else self._adam_step(direction)
        self._theta = self._theta + step
        self._eps = None
        self.iteration += 1
        return {
            "grad_norm": float(grad.norm()),
            "step_norm": float(step.norm()),
            "fitness_mean": float(f.mean()),
            "fitness_max": float(f.max()),
            "iteration": float(self.iteration),
        }

    def step(self, objective: Callable[[torch.Tensor], torch.Tensor]) -> dict[str, float]:
        """One full ES step (Algorithm 1): ``ask``, ``objective`` on the whole batch, ``tell``.

        Args:
            objective: maps (Z, P) candidates to (Z,) fitness in one call (no loop over candidates).

        Returns:
            the summary of :meth:`tell`.

        Raises:
            Exception: whatever ``objective`` or :meth:`tell` raise; the pending ask is then dropped, so the
                optimizer is ready for the next ``ask``/``step`` with theta unchanged.
        """
        candidates = self.ask()
        try:
            return self.tell(objective(candidates))
        except BaseException:
            self._eps = None
            raise

    def reset(self, theta: torch.Tensor) -> None:
        """Start a new search from ``theta`` (P,): drops any pending ask, Adam moments and the step count.

        The generator stream continues. An island calls this for each starting point drawn from its elite
        archive (Algorithm 4 line 3) before its N ES steps.
        """
        if not isinstance(theta, torch.Tensor) or theta.shape != self._theta.shape:
            shape = tuple(theta.shape) if isinstance(theta, torch.Tensor) else type(theta).__name__
            raise ValueError(f"theta must have shape {tuple(self._theta.shape)}, got {shape}")
        if not bool(torch.isfinite(theta).all()):
            raise ValueError("theta contains NaN or inf")
        self._theta = theta.detach().to(device=self._theta.device, dtype=self._theta.dtype).clone()
        self._eps = None
        self.iteration = 0
        self._adam_m.zero_()
        self._adam_v.zero_()

    def _adam_step(self, direction: torch.Tensor) -> torch.Tensor:
        # Ascent form of the Adam update used by the Salimans et al. reference code (bias correction folded
        # into the step size).
        b1, b2 = self.config.adam_betas
        t = self.iteration + 1
        self._adam_m.mul_(b1).add_(direction, alpha=1 - b1)
        self._adam_v.mul_(b2).addcmul_(direction, direction, value=1 - b2)
        a = self.config.lr * math.sqrt(1 - b2**t) / (1 - b1**t)
        return a * self._adam_m / (self._adam_v.sqrt() + self.config.adam_eps)

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict:
        """Everything needed to resume, mid-protocol included: theta, generator state, pending eps, Adam moments.

        The config is not stored (pass the same one to the constructor, as with ``nn.Module`` hyperparameters).
        """
        return {
            "theta": self._theta.clone(),
            "generator": self.generator.get_state(),
            "pending_eps": None if self._eps is None else self._eps.clone(),
            "iteration": self.iteration,
            "adam_m": self._adam_m.clone(),
            "adam_v": self._adam_v.clone(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` output; sets the state of this optimizer's generator.

        Raises:
            ValueError: a tensor's shape does not match this optimizer's (P,) or (Z, P).
        """
        p, z = self.num_parameters, self.config.num_perturbations
        for name in ("theta", "adam_m", "adam_v"):
            if tuple(state[name].shape) != (p,):
                raise ValueError(f"state_dict[{name!r}] must have shape ({p},), got {tuple(state[name].shape)}")
        eps = state["pending_eps"]
        if eps is not None and tuple(eps.shape) != (z, p):
            raise ValueError(f"state_dict['pending_eps'] must have shape ({z}, {p}), got {tuple(eps.shape)}")
        like = {"device": self._theta.device, "dtype": self._theta.dtype}
        self._theta = state["theta"].to(**like).clone()
        self._adam_m = state["adam_m"].to(**like).clone()
        self._adam_v = state["adam_v"].to(**like).clone()
        self._eps = None if eps is None else eps.to(**like).clone()
        self.iteration = int(state["iteration"])
        self.generator.set_state(state["generator"])
