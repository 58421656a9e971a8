"""Reported metrics (paper section 4.4.3, Table 1, section 5.3): EAV, normalized team fitness, coverage.

* **Expected action variance** (EAV, ref [28]): for one agent class, the probability that two policies drawn
  from its elite archive ``A^E_i`` select different actions on the same state, measured as the total variation
  (TV) distance between their action distributions, averaged over policy pairs and states
  (:func:`expected_action_variance`, :func:`eav_per_class`). Our actors are deterministic and continuous, so an
  action ``(dx, dy, fire)`` is first discretised into ``(sectors + 1) * 2`` bins (:func:`bin_actions`):
  movement-direction sector or "stay", crossed with fire / no fire. A deterministic policy's distribution on a
  state is then one-hot and the TV distance of two policies is 1 where their bins differ and 0 where they agree.
  Optional Gaussian action noise (:attr:`EAVConfig.noise_std`) turns each policy into a stochastic one whose
  bin distribution is estimated by Monte Carlo.
* **Coverage** (:func:`coverage`): fraction of occupied cells of a uniform grid over the behavior space, and
  :func:`mean_pairwise_distance`, a bound-free spread; both of any descriptors (an archive's ``descriptors``).

Formulas, bins and the reasons for each choice: ``docs/metrics.md``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase

from daim_torchrl import keys
from daim_torchrl.archives import EliteArchive
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.validation import Validated, param

__all__ = [
    "EAVConfig",
    "action_distributions",
    "bin_actions",
    "coverage",
    "eav_per_class",
    "expected_action_variance",
    "mean_pairwise_tv",
    "states_from_trajectories",
    "tv_distance",
]

#: Largest number of elements (policy x state x bin counts, or hidden activations) held at once; states are
#: processed in chunks of ``_CHUNK_ELEMENTS // per_state_cost`` rows: 4M int64 counts = 32 MiB.
_CHUNK_ELEMENTS = 1 << 22

#: Tolerance on ``sum(p) == 1`` when :func:`tv_distance` validates distributions.
_SUM_TOL = 1e-5


@dataclass(frozen=True)
class EAVConfig(Validated):
    """How actions are discretised for EAV, and whether policies are made stochastic.

    Bin of an action ``(dx, dy, fire)`` (after clipping to ``[-1, 1]``, as the env does):
    ``bin = move + (sectors + 1) * fired``, with ``move = 0`` ("stay") when ``||(dx, dy)|| < stay_threshold``
    and otherwise ``move = 1 + k`` for the direction sector ``k`` of ``atan2(dy, dx)``; sector ``k`` is centred
    on ``k * 360 / sectors`` degrees counterclockwise from ``+x``; ``fired = fire > fire_threshold``.

    Attributes:
        sectors: movement-direction sectors (>= 1). 8 sectors of 45 degrees, centred on the compass directions
            E, NE, N, ..., SE: our choice (the paper gives no discretisation). Centring on the compass directions
            puts the tanh-saturated moves (``dx, dy`` in ``{-1, 0, 1}``) at sector centres, 22.5 degrees from any
            boundary, so saturated policies are not split by rounding.
        stay_threshold: moves with ``||(dx, dy)|| < stay_threshold`` are "stay" (>= 0; 0 disables the bin).
            0.1 is our choice: with the env's ``max_speed = 2`` such a move is under 0.2 world units, a
            tenth of the speed and well inside the interaction radius 3, and the direction of so short a move is
            noise.
        fire_threshold: ``fire > fire_threshold`` fires. 0 is the env's own rule (``MiningEnv``: fire > 0), so
            the fire bit is exactly the env's class action.
        noise_std: standard deviation of Gaussian noise added to every action component before clipping and
            binning (>= 0). 0 (default): deterministic policies, one-hot distributions. Above 0 each policy's
            bin distribution on a state is estimated from ``noise_samples`` draws; the same draws are used for
            every policy (common random numbers), so identical policies still score exactly 0.
        noise_samples: Monte Carlo draws per state when ``noise_std > 0`` (>= 1; ignored otherwise).
            A power of two keeps the estimated probabilities exact in float64.

    Examples:
        >>> cfg = EAVConfig()
        >>> cfg.num_bins
        18
        >>> EAVConfig(sectors=0)
        Traceback (most recent call last):
        ...
        daim_torchrl.config.ConfigError: EAVConfig.sectors: must be an integer >= 1, got 0
    """

    sectors: int = param(8, ge=1)
    stay_threshold: float = param(0.1, ge=0)
    fire_threshold: float = param(0.0)
    noise_std: float = param(0.0, ge=0)
    noise_samples: int = param(32, ge=1)

    @property
    def num_bins(self) -> int:
        """Number of action bins, ``(sectors + 1) * 2``."""
        return (self.sectors + 1) * 2

    @property
    def draws(self) -> int:
        """Samples per (policy, state): ``noise_samples`` with noise, 1 without."""
        return self.noise_samples if self.noise_std > 0 else 1


def _finite(t: Any, name: str, shape: tuple[int | None, ...]) -> torch.Tensor:
    """``t`` as a finite real tensor of ``shape`` (``None`` = any size, trailing ``...`` not allowed)."""
    if not isinstance(t, torch.Tensor):
        raise ValueError(f"{name} must be a tensor, got {type(t).__name__}")
    if t.dim() != len(shape) or any(s is not None and s != v for s, v in zip(shape, t.shape, strict=True)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")
    if t.dtype.is_complex or t.dtype == torch.bool:
        raise ValueError(f"{name} must be a real tensor, got dtype {t.dtype}")
    if t.dtype.is_floating_point and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} contains NaN or inf")
    return t


def bin_actions(actions: torch.Tensor, cfg: EAVConfig | None = None) -> torch.Tensor:
    """Discretise actions into the EAV bins of :class:`EAVConfig`.

    Actions are clipped to ``[-1, 1]`` per component first (the env's own clip, so a bin is what the env would
    execute). Angles are computed in float64. A direction exactly on a sector boundary belongs to the sector
    counterclockwise of it; ``atan2`` gives ``+pi`` and ``-pi`` (``dy = +0.0 / -0.0``) the same sector.

    Args:
        actions: ``(..., 3)`` actions ``(dx, dy, fire)``, finite.
        cfg: the bins; default :class:`EAVConfig()` (8 sectors + stay, x fire: 18 bins).

    Returns:
        ``(...)`` int64 bins in ``[0, cfg.num_bins)``: ``move + (sectors + 1) * fired``, ``move = 0`` for stay
        and ``1 + k`` for sector ``k`` (centred on ``k * 360 / sectors`` degrees).

    Examples:
        >>> import torch
        >>> bin_actions(torch.tensor([[0.0, 0.0, -1.0],    # stay, no fire  -> 0
        ...                           [1.0, 0.0, -1.0],    # east (sector 0) -> 1
        ...                           [1.0, 1.0, -1.0],    # north-east      -> 2
        ...                           [0.0, -1.0, 1.0]]))  # south (sector 6), fire -> 7 + 9
        tensor([ 0,  1,  2, 16])
    """
    cfg = EAVConfig() if cfg is None else cfg
    if not isinstance(actions, torch.Tensor) or actions.dim() < 1 or actions.shape[-1] != 3:
        shape = tuple(actions.shape) if isinstance(actions, torch.Tensor) else type(actions).__name__
        raise ValueError(f"actions must have shape (..., 3) = (dx, dy, fire), got {shape}")
    _finite(actions, "actions", (None,) * actions.dim())
    a = actions.to(torch.float64).clamp(-1.0, 1.0)
    dx, dy, fire = a.unbind(-1)
    width = 2.0 * math.pi / cfg.sectors
    sector = torch.floor(torch.atan2(dy, dx) / width + 0.5).long().remainder(cfg.sectors)
    move = torch.where(torch.hypot(dx, dy) < cfg.stay_threshold, 0, 1 + sector)
    return move + (cfg.sectors + 1) * (fire > cfg.fire_threshold).long()


def _check_distributions(x: Any, name: str) -> None:
    if not isinstance(x, torch.Tensor) or x.dim() < 1 or not x.dtype.is_floating_point:
        raise ValueError(f"{name} must be a floating tensor of shape (..., B)")
    if not bool(torch.isfinite(x).all()) or bool((x < 0).any()):
        raise ValueError(f"{name} must hold finite non-negative probabilities")
    if not bool(((x.sum(-1) - 1).abs() <= _SUM_TOL).all()):
        raise ValueError(f"{name} must sum to 1 over its last dimension (bins)")


def tv_distance(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Total variation distance ``TV(p, q) = 1/2 sum_b |p_b - q_b|`` between distributions over bins.

    Args:
        p: ``(..., B)`` probabilities (non-negative, summing to 1 over the last dimension).
        q: ``(..., B)``, broadcastable with ``p``.

    Returns:
        ``(...)`` distances in ``[0, 1]`` (the broadcast shape without the bin dimension), dtype of ``p - q``.

    Raises:
        ValueError: a negative or non-finite entry, or a row that does not sum to 1 (within 1e-5).

    Examples:
        >>> import torch
        >>> tv_distance(torch.tensor([0.5, 0.5, 0.0]), torch.tensor([0.0, 0.5, 0.5]))
        tensor(0.5000)
    """
    _check_distributions(p, "p")
    _check_distributions(q, "q")
    return 0.5 * (p - q).abs().sum(-1)


def _check_policies(flat: Any, actor_cfg: ActorConfig, states: Any) -> tuple[torch.Tensor, torch.Tensor]:
    if not isinstance(actor_cfg, ActorConfig):
        raise TypeError(f"actor_cfg must be an ActorConfig, got {type(actor_cfg).__name__}")
    if actor_cfg.action_dim != 3:
        raise ValueError(
            f"EAV bins need actions (dx, dy, fire): actor_cfg.action_dim must be 3, got "
            f"{actor_cfg.action_dim}"
        )
    flat = _finite(flat, "flat", (None, None))
    states = _finite(states, "states", (None, actor_cfg.obs_dim))
    return flat, states.to(device=flat.device, dtype=torch.float32)


def _chunk(n: int, per_state: int) -> int:
    """States per chunk so that about ``_CHUNK_ELEMENTS`` elements are held at once."""
    return max(1, _CHUNK_ELEMENTS // max(1, n * per_state))


def _draw_noise(
    cfg: EAVConfig, m: int, generator: torch.Generator | None, device: torch.device
) -> torch.Tensor | None:
    """``(draws, m, 3)`` float64 action noise shared by all policies (common random numbers); None without."""
    if cfg.noise_std == 0:
        return None
    return cfg.noise_std * torch.randn(
        cfg.draws, m, 3, generator=generator, device=device, dtype=torch.float64
    )


def _bin_counts(
    flat: torch.Tensor,
    actor_cfg: ActorConfig,
    states: torch.Tensor,
    cfg: EAVConfig,
    noise: torch.Tensor | None,
    extra_per_state: int = 0,
) -> Iterator[tuple[int, torch.Tensor]]:
    """Yield ``(start, counts)`` per chunk of states: ``counts (chunk, n, num_bins)`` int64 bin counts over
    the ``cfg.draws`` draws of every policy on every state of the chunk.

    The ``n`` policies are gathered once into one :class:`~daim_torchrl.policies.GatheredPolicies` and each
    chunk of states is one batched forward over all of them; ``noise`` (:func:`_draw_noise`) is added to the
    deterministic actions. ``extra_per_state`` is the caller's own memory per state, in units of ``n`` elements.
    """
    n, m = flat.shape[0], states.shape[0]
    pool = PolicyPool(actor_cfg, n, device=flat.device)
    pool.add(flat)
    policies = pool.gather(torch.arange(n, device=flat.device))
    per_state = max(actor_cfg.hidden_dim, cfg.draws * 3, cfg.num_bins) + extra_per_state
    step = _chunk(n, per_state)
    with torch.no_grad():
        for start in range(0, m, step):
            obs = states[start : start + step]
            actions = policies(obs.unsqueeze(1).expand(-1, n, -1)).to(torch.float64)  # (c, n, 3)
            actions = actions.unsqueeze(0)  # (1, c, n, 3): one draw without noise
            if noise is not None:
                actions = actions + noise[:, start : start + step].unsqueeze(2)  # (S, c, n, 3)
            bins = bin_actions(actions, cfg).permute(1, 2, 0)  # (c, n, S)
            counts = torch.zeros(*bins.shape[:2], cfg.num_bins, dtype=torch.int64, device=flat.device)
            yield start, counts.scatter_add_(-1, bins, torch.ones_like(bins))


def action_distributions(
    flat: torch.Tensor,
    actor_cfg: ActorConfig,
    states: torch.Tensor,
    *,
    cfg: EAVConfig | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Bin distribution of every policy on every state (one-hot for deterministic policies).

    Args:
        flat: ``(n, P)`` flat parameter vectors (:mod:`daim_torchrl.policies.flat` layout) of actors of
            architecture ``actor_cfg``.
        actor_cfg: the actors' architecture (``action_dim`` must be 3).
        states: ``(m, obs_dim)`` observations.
        cfg: bins and noise; default :class:`EAVConfig()`.
        generator: source of the action noise (unused when ``cfg.noise_std == 0``).

    Returns:
        ``(n, m, cfg.num_bins)`` float64 probabilities: ``counts / cfg.draws``.

    Examples:
        >>> import torch
        >>> from daim_torchrl.policies import ActorConfig, PolicyPool
        >>> actor_cfg = ActorConfig(obs_dim=4, hidden_dim=8)
        >>> pool = PolicyPool(actor_cfg, 2, generator=torch.Generator().manual_seed(0))
        >>> flat = pool.get_flat(pool.init_random(2))
        >>> p = action_distributions(flat, actor_cfg, torch.randn(5, 4))
        >>> p.shape, bool((p.sum(-1) == 1).all()), bool(((p == 0) | (p == 1)).all())
        (torch.Size([2, 5, 18]), True, True)
    """
    cfg = EAVConfig() if cfg is None else cfg
    flat, states = _check_policies(flat, actor_cfg, states)
    out = torch.empty(flat.shape[0], states.shape[0], cfg.num_bins, dtype=torch.float64, device=flat.device)
    noise = _draw_noise(cfg, states.shape[0], generator, flat.device)
    for start, counts in _bin_counts(flat, actor_cfg, states, cfg, noise):
        out[:, start : start + counts.shape[0]] = counts.transpose(0, 1).double() / cfg.draws
    return out


def _all_pairs_l1(x: torch.Tensor) -> torch.Tensor:
    """``sum_{i<j} sum_{s,b} |x[s, i, b] - x[s, j, b]|`` for ``x (m, n, B)``, without forming the pairs.

    For sorted values ``x_(0) <= ... <= x_(n-1)``, ``sum_{i<j} |x_i - x_j| = sum_k (2k - n + 1) x_(k)``: one
    sort along the policy dimension replaces the ``n (n - 1) / 2`` pairs. Exact for integer ``x``.
    """
    n = x.shape[1]
    coef = 2 * torch.arange(n, device=x.device, dtype=x.dtype) - (n - 1)
    return (x.sort(dim=1).values * coef.view(1, n, 1)).sum()


def _sampled_pairs(n: int, num_pairs: int, generator: torch.Generator | None, device) -> torch.Tensor:
    """``(num_pairs, 2)`` ordered pairs ``(i, j)``, ``i != j``, uniform and independent (with replacement)."""
    i = torch.randint(n, (num_pairs,), generator=generator, device=device)
    j = (i + torch.randint(1, n, (num_pairs,), generator=generator, device=device)) % n
    return torch.stack([i, j], 1)


def _check_num_pairs(num_pairs: Any, n: int) -> int | None:
    """``None`` for all pairs (also when ``num_pairs`` reaches the number of unordered pairs)."""
    if num_pairs is None:
        return None
    if isinstance(num_pairs, bool) or not isinstance(num_pairs, int) or num_pairs < 1:
        raise ValueError(f"num_pairs must be None (all pairs) or an integer >= 1, got {num_pairs!r}")
    return None if num_pairs >= n * (n - 1) // 2 else num_pairs


def _pairs_l1(x: torch.Tensor, pairs: torch.Tensor) -> torch.Tensor:
    """``sum_{(i, j) in pairs} sum_{s,b} |x[s, i, b] - x[s, j, b]|`` for ``x (m, n, B)``."""
    return (x[:, pairs[:, 0]] - x[:, pairs[:, 1]]).abs().sum()


def mean_pairwise_tv(
    distributions: torch.Tensor, *, num_pairs: int | None = None, generator: torch.Generator | None = None
) -> float:
    """Mean TV distance between the distributions of two distinct policies on the same state.

    ``1 / (|pairs| m) sum_{(i, j)} sum_s TV(p_i(s), p_j(s))``, over all unordered pairs ``i < j`` (``num_pairs``
    None or at least ``n (n - 1) / 2``; computed exactly by sorting, see ``docs/metrics.md``) or over
    ``num_pairs`` ordered pairs ``(i, j)``, ``i != j``, drawn uniformly with replacement.

    Args:
        distributions: ``(n, m, B)`` probabilities of ``n >= 2`` policies on ``m >= 1`` states.
        num_pairs: see above.
        generator: source of the pair draws.

    Returns:
        The mean, in ``[0, 1]``.

    Examples:
        >>> import torch
        >>> p = torch.tensor([[[1.0, 0.0]], [[0.0, 1.0]], [[0.5, 0.5]]])   # 3 policies, 1 state, 2 bins
        >>> mean_pairwise_tv(p)    # (1 + 0.5 + 0.5) / 3
        0.6666666666666666
    """
    if not isinstance(distributions, torch.Tensor) or distributions.dim() != 3:
        raise ValueError("distributions must be a tensor of shape (n, m, B)")
    n, m, _ = distributions.shape
    if n < 2 or m < 1:
        raise ValueError(f"distributions must hold n >= 2 policies on m >= 1 states, got shape {(n, m)}")
    _check_distributions(distributions, "distributions")
    x = distributions.to(torch.float64).transpose(0, 1)
    k = _check_num_pairs(num_pairs, n)
    if k is None:
        return float(0.5 * _all_pairs_l1(x)) / (n * (n - 1) / 2 * m)
    pairs = _sampled_pairs(n, k, generator, x.device)
    return float(0.5 * _pairs_l1(x, pairs)) / (k * m)


def expected_action_variance(
    flat: torch.Tensor,
    actor_cfg: ActorConfig,
    states: torch.Tensor,
    *,
    cfg: EAVConfig | None = None,
    num_pairs: int | None = None,
    generator: torch.Generator | None = None,
) -> float:
    """Expected action variance of one class (paper section 4.4.3, Table 1, ref [28]).

    ``EAV = 1 / (|pairs| m) sum_{(i, j) in pairs} sum_{s=1..m} TV(pi_i(.|s), pi_j(.|s))``, with ``pi_i(.|s)``
    the distribution of policy ``i``'s binned action (:func:`bin_actions`) on state ``s``. For deterministic
    policies (``cfg.noise_std == 0``) ``TV = 1[bin_i(s) != bin_j(s)]``, so EAV is the probability that two
    distinct policies drawn uniformly pick different action bins on a state drawn uniformly from ``states``:
    0 for identical policies, 1 for policies that never agree.

    Pairs: all unordered pairs ``i < j`` when ``num_pairs`` is None (default) or at least ``n (n - 1) / 2``,
    computed exactly by one sort per state and bin (no pair is formed); otherwise ``num_pairs`` ordered pairs
    ``i != j`` drawn uniformly with replacement, an unbiased estimate of the all-pairs value (the paper's
    "sampled randomly from the elite archive"). Policies are evaluated in one batched forward per chunk of
    states (one chunk for up to about ``2**22 / (n * 64)`` states); nothing loops over policies or pairs.

    Args:
        flat: ``(n, P)`` flat parameter vectors of ``n >= 2`` policies of one class (e.g. ``archive.flat``).
        actor_cfg: their architecture (``action_dim`` 3).
        states: ``(m, obs_dim)`` states, ``m >= 1`` (e.g. :func:`states_from_trajectories`).
        cfg: bins and action noise; default :class:`EAVConfig()`.
        num_pairs: see above.
        generator: source of the pair draws and the action noise (noise first, then pairs).

    Returns:
        EAV in ``[0, 1]``.

    Raises:
        ValueError: fewer than 2 policies, no state, wrong shapes or non-finite values.

    Examples:
        >>> import torch
        >>> from daim_torchrl.policies import ActorConfig, num_params
        >>> actor_cfg = ActorConfig(obs_dim=4, hidden_dim=8)
        >>> flat = torch.zeros(2, num_params(actor_cfg))
        >>> flat[:, -3:] = torch.tensor([[0.5, 0.0, 0.5], [0.0, 0.5, 0.5]])   # output bias: east / north
        >>> expected_action_variance(flat, actor_cfg, torch.randn(10, 4))
        1.0
        >>> expected_action_variance(flat[[0, 0, 0]], actor_cfg, torch.randn(10, 4))
        0.0
    """
    cfg = EAVConfig() if cfg is None else cfg
    flat, states = _check_policies(flat, actor_cfg, states)
    n, m = flat.shape[0], states.shape[0]
    if n < 2 or m < 1:
        raise ValueError(f"EAV needs n >= 2 policies and m >= 1 states, got n={n}, m={m}")
    k = _check_num_pairs(num_pairs, n)
    noise = _draw_noise(cfg, m, generator, flat.device)
    pairs = None if k is None else _sampled_pairs(n, k, generator, flat.device)
    extra = 0 if k is None else -(-k * cfg.num_bins // n)
    total = torch.zeros((), dtype=torch.int64, device=flat.device)
    for _, counts in _bin_counts(flat, actor_cfg, states, cfg, noise, extra_per_state=extra):
        total += _all_pairs_l1(counts) if pairs is None else _pairs_l1(counts, pairs)
    num = n * (n - 1) // 2 if k is None else k
    return float(total) / (2 * cfg.draws * num * m)


def states_from_trajectories(
    trajectories: TensorDictBase,
    class_index: int | None,
    num_states: int,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Sample valid states of the agent slots of one class (the states EAV is measured on).

    Args:
        trajectories: a TensorDict with batch dims ``(*B)`` holding ``("agents", "observation")`` ``(*B, obs_dim)``,
            ``"valid"`` and, unless ``class_index`` is None, ``("agents", "class")``, both broadcastable to ``(*B)``:
            e.g. ``evaluate_teams(...)["trajectories"]`` of the elite teams, ``(num_teams, E, team_size, T)``.
        class_index: class id whose slots are sampled; None for every slot (e.g. an archive's single-class
            ``archive.episodes``, ``(n, T)``).
        num_states: number of states ``m`` to draw (>= 1), uniformly without replacement among the valid steps
            of the class's slots; all of them (in storage order) when there are fewer.
        generator: source of the draw.

    Returns:
        ``(m, obs_dim)`` observations, ``m = min(num_states, available)`` (``(0, obs_dim)`` when none is valid).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from daim_torchrl import keys
        >>> traj = TensorDict({keys.OBSERVATION: torch.arange(8.0).reshape(1, 2, 4, 1),
        ...                    keys.VALID: torch.tensor([[True, True, False, False]]).expand(1, 2, 4),
        ...                    keys.AGENT_CLASS: torch.tensor([[[0], [1]]]).expand(1, 2, 4)},
        ...                   batch_size=[1, 2, 4])      # 1 team, 2 slots (classes 0, 1), T = 4
        >>> states_from_trajectories(traj, 1, 10).flatten().tolist()   # slot 1, steps 0 and 1
        [4.0, 5.0]
    """
    if not isinstance(trajectories, TensorDictBase):
        raise TypeError(f"trajectories must be a TensorDict, got {type(trajectories).__name__}")
    if isinstance(num_states, bool) or not isinstance(num_states, int) or num_states < 1:
        raise ValueError(f"num_states must be an integer >= 1, got {num_states!r}")
    needed = [keys.OBSERVATION, keys.VALID] + ([] if class_index is None else [keys.AGENT_CLASS])
    present = set(trajectories.keys(True))
    missing = [k for k in needed if k not in present]
    if missing:
        raise KeyError(f"trajectories lack the key(s) {missing} (pass evaluate_teams(...)['trajectories'])")
    batch = trajectories.batch_size
    obs = trajectories.get(keys.OBSERVATION)
    if obs.shape[: len(batch)] != batch or obs.dim() != len(batch) + 1:
        raise ValueError(f"{keys.OBSERVATION} must have shape (*batch, obs_dim), got {tuple(obs.shape)}")
    mask = torch.broadcast_to(trajectories.get(keys.VALID).to(torch.bool), batch)
    if class_index is not None:
        mask = mask & torch.broadcast_to(trajectories.get(keys.AGENT_CLASS) == class_index, batch)
    candidates = obs.reshape(-1, obs.shape[-1])[mask.reshape(-1)]
    if candidates.shape[0] <= num_states:
        return candidates.clone()
    order = torch.randperm(candidates.shape[0], generator=generator, device=candidates.device)
    return candidates[order[:num_states]]


def eav_per_class(
    archives: Sequence[EliteArchive],
    actor_cfg: ActorConfig,
    states_per_class: Sequence[torch.Tensor],
    *,
    cfg: EAVConfig | None = None,
    num_pairs: int | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """EAV of every class (one row of the paper's Table 1): :func:`expected_action_variance` of each elite
    archive's policies on that class's states.

    Args:
        archives: the elite archive ``A^E_i`` of each class, in class order.
        actor_cfg: the actors' architecture (shared by all classes).
        states_per_class: per class, ``(m_i, obs_dim)`` states (:func:`states_from_trajectories`).
        cfg: bins and action noise; default :class:`EAVConfig()`.
        num_pairs: pairs per class (None: all pairs).
        generator: shared by the classes, in class order.

    Returns:
        ``(num_classes,)`` float64; NaN for a class whose archive holds fewer than 2 policies or that has no
        state (EAV is undefined there, and a run logs it rather than failing).

    Examples:
        >>> import torch
        >>> from daim_torchrl.archives import EliteArchive
        >>> from daim_torchrl.policies import ActorConfig, num_params
        >>> actor_cfg = ActorConfig(obs_dim=4, hidden_dim=8)
        >>> archives = [EliteArchive(num_params(actor_cfg), 2, capacity=4) for _ in range(2)]
        >>> _ = archives[0].add(torch.zeros(2, num_params(actor_cfg)), torch.zeros(2), torch.zeros(2, 2))
        >>> eav_per_class(archives, actor_cfg, [torch.randn(5, 4)] * 2)   # class 1 has no policy
        tensor([0., nan], dtype=torch.float64)
    """
    if len(archives) != len(states_per_class):
        raise ValueError(
            f"states_per_class must hold one tensor per archive: {len(archives)} archives, "
            f"{len(states_per_class)} state tensors"
        )
    out = torch.full((len(archives),), math.nan, dtype=torch.float64)
    for c, (archive, states) in enumerate(zip(archives, states_per_class, strict=True)):
        if len(archive) >= 2 and states.shape[0] >= 1:
            out[c] = expected_action_variance(
                archive.flat, actor_cfg, states, cfg=cfg, num_pairs=num_pairs, generator=generator
            )
    return out


def _descriptors(descriptors: Any) -> torch.Tensor:
    if not isinstance(descriptors, torch.Tensor) or descriptors.dim() != 2 or descriptors.shape[1] < 1:
        shape = tuple(descriptors.shape) if isinstance(descriptors, torch.Tensor) else type(descriptors).__name__
        raise ValueError(f"descriptors must have shape (n, d) with d >= 1, got {shape}")
    if not bool(torch.isfinite(descriptors).all()):
        raise ValueError("descriptors contains NaN or inf")
    return descriptors if descriptors.dtype.is_floating_point else descriptors.float()


def coverage(descriptors: torch.Tensor, *, bounds: tuple[Any, Any] | None = None, cells: int = 10) -> float:
    """Fraction of occupied cells of a uniform grid over the behavior space (paper Figure 6, section 5.3).

    The box ``[low, high]`` is cut into ``cells`` equal intervals per dimension (the upper edge belongs to the
    last cell); coverage is the number of cells holding at least one descriptor over ``cells ** d``.
    Descriptors outside the box do not count. With fixed ``bounds`` coverage never decreases as points are
    added; the default bounds (the descriptors' bounding box) are scale-free but not comparable across times.

    Args:
        descriptors: ``(n, d)`` behavior descriptors, ``d >= 1`` (an archive's: ``archive.descriptors``).
        bounds: ``(low, high)``, each a float or a ``(d,)`` tensor. A zero-width dimension puts every
            descriptor in its first cell.
        cells: intervals per dimension (>= 1).

    Returns:
        Coverage in ``[0, 1]``; 0 for no descriptors.

    Examples:
        >>> import torch
        >>> coverage(torch.tensor([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9]]), bounds=(0.0, 1.0), cells=2)
        0.75
    """
    points = _descriptors(descriptors)
    if isinstance(cells, bool) or not isinstance(cells, int) or cells < 1:
        raise ValueError(f"cells must be an integer >= 1, got {cells!r}")
    d = points.shape[1]
    if points.shape[0] == 0:
        return 0.0
    if bounds is None:
        low, high = points.min(0).values, points.max(0).values
    else:
        low, high = (torch.as_tensor(b, dtype=points.dtype, device=points.device).expand(d) for b in bounds)
        if not bool((high >= low).all()) or not bool(torch.isfinite(low).all() & torch.isfinite(high).all()):
            raise ValueError(f"bounds must be finite with high >= low, got {bounds!r}")
    inside = ((points >= low) & (points <= high)).all(1)
    width = (high - low).clamp(min=torch.finfo(points.dtype).tiny)
    index = ((points[inside] - low) / width * cells).floor().long().clamp(0, cells - 1)
    occupied = torch.unique(index, dim=0).shape[0] if index.shape[0] else 0
    return occupied / float(cells) ** d


#: Rows of distances held at once by :func:`mean_pairwise_distance`: ``2**22 // n`` rows of n.
_PAIR_CHUNK_ELEMENTS = 1 << 22


def mean_pairwise_distance(descriptors: torch.Tensor) -> float:
    """Mean Euclidean distance between distinct rows of ``descriptors`` ``(n, d)`` (a bound-free spread).

    ``O(n^2)`` distances in float64, in chunks of rows. 0 with fewer than two rows.

    Examples:
        >>> import torch
        >>> mean_pairwise_distance(torch.tensor([[0.0, 0.0], [3.0, 4.0]]))
        5.0
    """
    points = _descriptors(descriptors).double()
    n = points.shape[0]
    if n < 2:
        return 0.0
    chunk = max(1, _PAIR_CHUNK_ELEMENTS // n)
    total = sum(
        float(torch.cdist(points[s : s + chunk], points, compute_mode="donot_use_mm_for_euclid_dist").sum())
        for s in range(0, n, chunk)
    )
    return total / (n * (n - 1))
