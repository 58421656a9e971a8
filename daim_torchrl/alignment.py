"""Alignment: the team composition mu(w) and the teams drawn from the elite archives (paper section 3.3).

DA-IM keeps one weight per agent class, ``w`` ``(I,)``, and the softmax ``mu(w)_i = exp(w_i) / sum_j exp(w_j)``
is the probability that a team slot belongs to class ``i``:

* Algorithm 2 line 6: the initial teams draw each slot's class from ``Categorical(mu)``
  (:meth:`TeamComposition.sample_compositions`; the caller fills the slots from the initial populations).
* Algorithm 2 line 13: ``w <- w + alpha * sum_i grad_w mu(i) (f_i - nu log mu(i))`` with ``f_i`` the
  cumulative fitness of class ``i`` (section 4.4.1: ores marked, excavated or refined by the class)
  (:meth:`TeamComposition.update`).
* Algorithm 2 lines 14-15: the ``|T| - e`` non-elite teams are replaced by teams whose composition is drawn
  from ``mu`` and whose policies are drawn from the elite archive ``A^E_i`` of each slot's class, with
  probability proportional to the archived fitness ``Phi`` (:meth:`TeamComposition.sample_teams`; another
  selection weighting for an objective that can be negative: ``TeamComposition(..., weighting="rank")``).

Every sampled team keeps at least ``min_per_class`` agents (default: the coupling ``c``) of every class that
some ore kind needs (:func:`required_classes`), so that every ore kind can be finished; see
:func:`repair_compositions` for the minimal repair and ``docs/alignment.md`` for the choices made here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import torch

from daim_torchrl.archives.elite import Weighting, weighting_of
from daim_torchrl.envs.config import NUM_CLASSES, MiningConfig, mining_rules
from daim_torchrl.teams import TeamBatch
from daim_torchrl.validation import Validated, param

__all__ = [
    "AlignmentConfig",
    "ClassDraw",
    "SampledTeams",
    "TeamComposition",
    "composition_gradient",
    "repair_compositions",
    "required_classes",
]


@dataclass
class AlignmentConfig(Validated):
    """Settings of the composition update and of team sampling (Algorithm 2 lines 6, 13, 14).

    Examples:
        >>> AlignmentConfig().alpha, AlignmentConfig().nu
        (1e-05, 0.01)
        >>> AlignmentConfig(nu=-1.0)
        Traceback (most recent call last):
        ...
        daim_torchrl.config.ConfigError: AlignmentConfig.nu: must be a finite number >= 0, got -1.0
    """

    alpha: float = param(1e-5, ge=0)
    """Adaptation rate alpha of Algorithm 2 line 13. Paper section 4.4.2: 1e-5."""
    nu: float = param(0.01, ge=0)
    """Entropy regularization rate nu of Algorithm 2 line 13. Paper section 4.4.2: 0.01."""
    init: Literal["uniform", "random"] = "random"
    """Initial weights. "random": ``w ~ N(0, init_std^2)`` drawn from the composition's generator, as the paper
    says ("the weights w^I are randomly initialized", section 3); "uniform": ``w = 0``, ``mu = 1/I``."""
    init_std: float = param(0.01, ge=0)
    """Standard deviation of the "random" initialization. Paper: not given. Our choice: 0.01 keeps every
    ``mu_i`` within about 1% (relative) of ``1/I``, so the random start does not outweigh the learned signal:
    with alpha = 1e-5 one update moves ``w`` by about ``alpha * mu_i * (f_i - mean f)``, i.e. 1e-5 to 1e-3
    for ore counts in the tens to hundreds. Only read with ``init="random"``."""
    min_per_class: int | None = param(None, ge=0)
    """Minimum number of agents of each required class in every sampled team. ``None``: the coupling ``c``
    (given to :class:`TeamComposition` or taken from the :class:`MiningConfig`; 0 without one): an ore stage needs ``c`` agents
    of its class at once, so a team with fewer than ``c`` agents of a required class can never finish the ore
    kinds that need that class. Paper: not stated (section 3.3 only says the entropy term keeps "a non-zero
    number of agents from each class" in every team)."""
    repair: Literal["repair", "resample"] = "repair"
    """How a sampled composition that breaks ``min_per_class`` is fixed. "repair" (default): reassign the
    fewest slots, chosen at random among the slots above their class's minimum, to the classes below it
    (:func:`repair_compositions`); one pass, bounded time. "resample": redraw the invalid teams from
    ``Categorical(mu)`` up to ``max_resamples`` rounds (rejection sampling, which draws exactly from
    ``Categorical^S(mu)`` conditioned on the minimum), then repair the teams still invalid."""
    max_resamples: int = param(10, ge=0)
    """Rounds of redrawing with ``repair="resample"`` before falling back to the repair. Our choice."""


def required_classes(problem: str) -> torch.Tensor:
    """Which classes some ore kind needs at some stage, from ``mining_rules(problem).required``.

    Both mining problems need all three classes: cooperative mining needs rovers, excavators and refiners for
    its three stages; in common interest mining iron needs excavators, calcite drillers, gold both, and every
    ore needs refiners for its last stage.

    Args:
        problem: "cooperative_mining" or "common_interest_mining".

    Returns:
        ``(3,)`` bool.

    Examples:
        >>> required_classes("common_interest_mining").tolist()
        [True, True, True]
    """
    required = mining_rules(problem).required  # (num_kinds, num_stages, 3)
    return required.flatten(0, 1).any(0)


def composition_gradient(w: torch.Tensor, f: torch.Tensor, nu: float) -> torch.Tensor:
    """``sum_i grad_w mu_i(w) (f_i - nu log mu_i(w))``, the bracket of Algorithm 2 line 13.

    With ``a = f - nu log mu`` held fixed, as the paper writes it, the sum is ``J_mu^T a`` with the softmax
    Jacobian ``J_mu = diag(mu) - mu mu^T`` (symmetric), i.e. component-wise
    ``g_k = mu_k (a_k - sum_j mu_j a_j)``. It is also the exact gradient of the entropy-regularized objective
    ``sum_i mu_i f_i + nu H(mu)`` with ``H(mu) = -sum_i mu_i log mu_i``: differentiating ``log mu_i`` too adds
    ``-nu sum_i mu_i grad_w log mu_i = -nu sum_i grad_w mu_i = -nu grad_w (sum_i mu_i) = 0``.

    Args:
        w: ``(I,)`` weights.
        f: ``(I,)`` class fitness.
        nu: regularization rate.

    Returns:
        ``(I,)`` gradient, dtype of ``w``. It sums to 0 (``J_mu 1 = 0``): the update never shifts all weights
        together, and adding a constant to every ``f_i`` does not change it.

    Examples:
        >>> composition_gradient(torch.zeros(3), torch.tensor([0.0, 3.0, 0.0]), nu=0.0)
        tensor([-0.3333,  0.6667, -0.3333])
    """
    log_mu = torch.log_softmax(w, dim=-1)
    mu = log_mu.exp()
    a = f.to(w.dtype) - nu * log_mu
    return mu * (a - (mu * a).sum(-1, keepdim=True))


def repair_compositions(
    classes: torch.Tensor, minimum: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Give every team at least ``minimum[k]`` slots of class ``k`` by changing the fewest slots.

    A team with ``n_k`` slots of class ``k`` lacks ``d_k = max(0, minimum_k - n_k)``; changing one slot fixes
    at most one missing agent, so at least ``D = sum_k d_k`` slots must change, and exactly ``D`` change here:

    1. A slot is *free* if its class has more than its minimum in the team and it is not among the first
       ``minimum_k`` slots of its class (in slot order). Taking free slots never opens a new deficit, and a
       team has at least ``D`` free slots whenever ``sum_k minimum_k <= team_size``.
    2. ``D`` free slots are chosen uniformly at random (one uniform key per slot from ``generator``, the ``D``
       smallest keys among the free slots), so the donor classes are drawn in proportion to their surplus.
    3. The chosen slots, in key order, receive the missing classes in class order (``d_0`` times class 0,
       then ``d_1`` times class 1, ...).

    Teams that already satisfy the minimum are unchanged. Vectorized over teams; deterministic given the
    generator (one ``torch.rand((n, team_size))`` call on ``generator``'s device, made even when nothing needs
    repair, so the stream position does not depend on the draw).

    Args:
        classes: ``(n, team_size)`` int64 class of every slot, in ``[0, I)``.
        minimum: ``(I,)`` int64 minimum count of each class (0 for a class without one).
        generator: randomness for the donor slots.

    Returns:
        ``(n, team_size)`` int64 repaired classes (a new tensor, slot order kept).

    Raises:
        ValueError: ``sum(minimum) > team_size`` (no team can satisfy it).

    Examples:
        >>> fixed = repair_compositions(torch.tensor([[0, 0, 0, 0, 1, 2]]), torch.tensor([2, 2, 1]),
        ...                             torch.Generator().manual_seed(0))
        >>> fixed[0].bincount(minlength=3).tolist()   # one class-0 slot became class 1
        [3, 2, 1]
    """
    n, size = classes.shape
    num_classes = minimum.shape[0]
    minimum = minimum.to(device=classes.device, dtype=torch.long)
    if int(minimum.sum()) > size:
        raise ValueError(
            f"minimum {minimum.tolist()} needs {int(minimum.sum())} slots, more than team_size={size}"
        )
    gen_device = generator.device if generator is not None else classes.device
    keys = torch.rand((n, size), generator=generator, device=gen_device).to(classes.device)
    one_hot = torch.nn.functional.one_hot(classes, num_classes)  # (n, S, I)
    counts = one_hot.sum(1)  # (n, I)
    deficit = (minimum - counts).clamp(min=0)  # (n, I)
    missing = deficit.sum(1, keepdim=True)  # (n, 1)
    # 0-based occurrence of each slot's class within its team, in slot order.
    occurrence = (one_hot.cumsum(1) * one_hot).sum(-1) - 1  # (n, S)
    free = occurrence >= minimum[classes]
    keys = torch.where(free, keys, 2.0)  # non-free slots sort after every free one
    rank = torch.empty_like(classes)
    rank.scatter_(1, keys.argsort(1), torch.arange(size, device=classes.device).expand(n, size))
    chosen = rank < missing  # (n, S), exactly D slots per team, all free
    # The r-th chosen slot gets the class c with cumdef[c - 1] <= r < cumdef[c].
    new_class = torch.searchsorted(deficit.cumsum(1).contiguous(), rank.contiguous(), right=True)
    return torch.where(chosen, new_class.clamp(max=num_classes - 1), classes)


@dataclass(frozen=True)
class ClassDraw:
    """The policies drawn from one class's elite archive for the slots of that class.

    Rows are in the row-major order of ``mask`` (team by team, slot by slot within a team), the order of
    ``mask.nonzero()``.

    Attributes:
        mask: ``(n, team_size)`` bool, the slots of this class.
        archive_indices: ``(m,)`` int64 archive slot of each drawn entry, ``m = mask.sum()``.
        flat: ``(m, P)`` copies of the drawn flat parameter vectors (``P`` of this class's archive).
        uids: ``(m,)`` int64 uid of each drawn entry (the parent uid of the new team member).
    """

    mask: torch.Tensor
    archive_indices: torch.Tensor
    flat: torch.Tensor
    uids: torch.Tensor

    def __len__(self) -> int:
        return self.archive_indices.shape[0]


class EliteSource(Protocol):
    """What :meth:`TeamComposition.sample_teams` reads of a class's elite archive (``archives.EliteArchive``
    has it; any store of policies that can draw by fitness can stand in). ``sample`` is called with
    ``weighting=`` only by a composition built with a ``weighting``; otherwise ``sample(n, generator=...)``."""

    device: torch.device

    def __len__(self) -> int: ...

    @property
    def flat(self) -> torch.Tensor:
        """(len, P) parameter vectors."""

    @property
    def uids(self) -> torch.Tensor:
        """(len,) int64 ids."""

    def sample(
        self, n: int, generator: torch.Generator | None = None, *, weighting: str | Weighting = "proportional"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(n,) indices and their (n, P) vectors, drawn with replacement, weighted by ``weighting(Phi)`` (its
        own weighting when not given)."""


@dataclass(frozen=True)
class SampledTeams:
    """New teams drawn by :meth:`TeamComposition.sample_teams` (Algorithm 2 line 14).

    The caller owns the policy pools: it adds each class's ``draws[c].flat`` to pool ``c`` and passes the new
    pool ids to :meth:`team_batch`. Adding one copy per slot (rather than one per distinct archive entry) lets
    the mainland mutate the members of different teams independently.

    Attributes:
        classes: ``(n, team_size)`` int64 class of every slot (sorted within each team).
        draws: one :class:`ClassDraw` per class, in class order.
    """

    classes: torch.Tensor
    draws: tuple[ClassDraw, ...]

    @property
    def num_teams(self) -> int:
        return self.classes.shape[0]

    @property
    def team_size(self) -> int:
        return self.classes.shape[1]

    def team_batch(self, policy_ids: Sequence[torch.Tensor]) -> TeamBatch:
        """The :class:`TeamBatch` whose slots of class ``c`` hold ``policy_ids[c]``, row-major.

        Args:
            policy_ids: per class, ``(len(draws[c]),)`` integer pool ids of the drawn policies, in the row order
                of ``draws[c]``.

        Returns:
            ``TeamBatch(classes, ids)`` with ``ids[draws[c].mask] = policy_ids[c]``.
        """
        if len(policy_ids) != len(self.draws):
            raise ValueError(
                f"policy_ids must hold one tensor per class ({len(self.draws)}), got {len(policy_ids)}"
            )
        ids = torch.full_like(self.classes, -1)
        for c, (draw, pid) in enumerate(zip(self.draws, policy_ids, strict=True)):
            pid = torch.as_tensor(pid, device=ids.device)
            if pid.shape != (len(draw),) or pid.dtype.is_floating_point:
                raise ValueError(
                    f"policy_ids[{c}] must be an integer tensor of shape ({len(draw)},), got "
                    f"{tuple(pid.shape)} {pid.dtype}"
                )
            ids[draw.mask] = pid.long()
        return TeamBatch(self.classes.clone(), ids)


class TeamComposition:
    """Softmax team composition ``mu(w)`` over agent classes (paper section 3.3; Algorithm 2 lines 6, 13-15).

    Holds the weights ``w`` ``(I,)``; :attr:`mu` is ``softmax(w)``. :meth:`update` applies Algorithm 2 line 13,
    :meth:`sample_compositions` draws each slot's class from ``Categorical(mu)`` (lines 6 and 14) and repairs
    the teams below the per-class minimum, :meth:`sample_teams` also draws each slot's policy from the elite
    archive of its class (line 14). ``w`` is kept in float64: the paper's ``alpha = 1e-5`` makes steps that
    float32 would round away once ``|w|`` is of order 1.

    Slots are sorted by class within every team (``[0, 0, 0, 1, 1, ..., 2]``): a team is a multiset of
    classes, and a fixed order lets the mainland's single-point crossover on slot order (Algorithm 3 line 8)
    exchange agents class by class between teams of similar composition.

    Randomness, all from ``generator`` and in this order: the "random" initialization (one
    ``torch.randn((I,))``), then per :meth:`sample_compositions` one ``torch.multinomial`` of ``n * team_size``
    draws, one ``torch.rand((n, team_size))`` for the repair (and with ``repair="resample"`` one multinomial
    per redraw round that has invalid teams), then per class with slots in :meth:`sample_teams` one
    :meth:`EliteArchive.sample`.

    Credit scale and alpha: one :meth:`update` moves ``w_k`` by ``alpha * mu_k * (f_k - sum_j mu_j f_j)`` (the
    entropy term aside), so what sets the step is the product of ``alpha`` and the spread of the credits ``f``,
    not either alone. With ``mu`` uniform over 3 classes and one class credited ``F`` more than the others, one
    update gives ``w`` a spread of ``alpha * F``: at ``alpha * F = 1e-4`` (the paper's ``alpha = 1e-5`` with
    credits of order 10) ``mu`` stays within 0.001 of 1/3 over 100 updates; at ``alpha * F = 0.1`` one update
    moves the credited class's ``mu`` by 0.0075 and 100 updates take it to 0.89; at ``alpha * F = 10`` a
    single update collapses ``mu`` onto that class (0.93). The paper's ``alpha = 1e-5`` suits DA-IM's
    cumulative credits (the total over every team of an iteration's N generations, 1e3-1e5); for credits of
    order 1-10 per update, pick ``alpha`` so that ``alpha * F`` is 0.01 to 0.1 (``mu`` then moves over hundreds
    to tens of updates); at ``alpha * F = 1`` it is at 0.89 within 10 updates. The numbers, from the code (the
    doctest below checks them; ``docs/alignment.md`` shows them as a table):

        >>> def mu_after(alpha, f, updates=1):
        ...     comp = TeamComposition(3, 12, AlignmentConfig(init="uniform", alpha=alpha),
        ...                            generator=torch.Generator())
        ...     for _ in range(updates):
        ...         _ = comp.update(torch.tensor(f))
        ...     return [round(m, 4) for m in comp.mu.tolist()]
        >>> mu_after(1e-5, [0.0, 10.0, 0.0], updates=100)   # paper alpha, credits of order 10: unmoved
        [0.333, 0.3341, 0.333]
        >>> mu_after(1e-5, [0.0, 1e4, 0.0])   # paper alpha, cumulative credits (alpha * F = 0.1): one step
        [0.3296, 0.3408, 0.3296]
        >>> mu_after(1e-2, [0.0, 10.0, 0.0])  # the same alpha * F = 0.1, the same step
        [0.3296, 0.3408, 0.3296]
        >>> mu_after(1e-2, [0.0, 10.0, 0.0], updates=100)
        [0.055, 0.89, 0.055]
        >>> mu_after(1.0, [0.0, 10.0, 0.0])   # alpha * F = 10: collapsed in one update
        [0.0333, 0.9334, 0.0333]

    Args:
        num_classes: number of agent classes ``I`` (the paper's problems have 3).
        team_size: slots per team ``S``.
        config: settings; ``AlignmentConfig()`` when None.
        coupling: the coupling ``c``, the default of ``config.min_per_class``; without either, no class has a
            minimum (any task: :meth:`from_mining` passes the mining problem's coupling).
        required_classes: ``(I,)`` bool, the classes that need ``min_per_class`` agents in every team; default
            all (true of both mining problems, see :func:`required_classes`).
        device: device of ``w``, :attr:`mu` and the sampled classes.
        generator: randomness (consumed, not copied). When None, a private CPU generator seeded from torch's
            global RNG. Its device may differ from ``device``; draws happen there and are moved. The elite
            archives passed to :meth:`sample_teams` must live on the generator's device.
        weighting: how :meth:`sample_teams` weighs the archived fitness ``Phi`` when it draws policies, passed
            to every :meth:`EliteArchive.sample`: ``"rank"`` or ``"shifted"`` for any real objective,
            ``"proportional"``, or a callable ``(m,) Phi -> (m,)`` weights
            (:data:`~daim_torchrl.archives.WEIGHTINGS`). None (default): each archive's own ``sample(n,
            generator=...)``, for an :class:`~daim_torchrl.archives.EliteArchive` ``"proportional"``, the
            paper's ``Phi / sum Phi`` for ``Phi`` in [0, 1] (a negative ``Phi`` weighs as 0 and warns).

    Raises:
        ValueError: a bad size, a minimum that no team of ``team_size`` slots can meet, or an unknown
            ``weighting``; the message names the argument.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from daim_torchrl.archives import EliteArchive
        >>> comp = TeamComposition(3, 12, AlignmentConfig(init="uniform"), coupling=3,
        ...                        generator=torch.Generator().manual_seed(0))
        >>> comp.mu
        tensor([0.3333, 0.3333, 0.3333], dtype=torch.float64)
        >>> info = comp.update(torch.tensor([[1.0, 40.0, 2.0], [3.0, 60.0, 0.0]]))  # (elite teams, I): mean
        >>> bool(comp.mu[1] > 1 / 3), info["grad"].shape
        (True, torch.Size([3]))
        >>> classes = comp.sample_compositions(4)                   # (4, 12), >= 3 agents of each class
        >>> bool((torch.nn.functional.one_hot(classes, 3).sum(1) >= 3).all())
        True
        >>> archives = []
        >>> for c in range(3):
        ...     a = EliteArchive(num_params=5, latent_dim=2, capacity=8)
        ...     _ = a.add(torch.full((2, 5), float(c)), torch.tensor([0.2, 0.8]), torch.zeros(2, 2),
        ...               uids=torch.tensor([10 * c, 10 * c + 1]))
        ...     archives.append(a)
        >>> new = comp.sample_teams(4, archives)
        >>> new.classes.shape, new.draws[1].flat.shape[1]
        (torch.Size([4, 12]), 5)
        >>> teams = new.team_batch([torch.arange(len(d)) for d in new.draws])   # ids after pool.add(d.flat)
        >>> teams.num_teams, teams.team_size
        (4, 12)
    """

    def __init__(
        self,
        num_classes: int,
        team_size: int,
        config: AlignmentConfig | None = None,
        *,
        coupling: int | None = None,
        required_classes: torch.Tensor | Sequence[bool] | None = None,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
        weighting: str | Weighting | None = None,
    ) -> None:
        def integer(x: object) -> bool:
            return isinstance(x, int) and not isinstance(x, bool)

        if not integer(num_classes) or num_classes < 1:
            raise ValueError(f"num_classes must be an integer >= 1, got {num_classes!r}")
        if team_size is None or not integer(team_size) or team_size < 1:
            raise ValueError(f"team_size must be an integer >= 1, got {team_size!r}")
        config = AlignmentConfig() if config is None else config
        if not isinstance(config, AlignmentConfig):
            raise TypeError(f"config must be an AlignmentConfig, got {type(config).__name__}")
        if coupling is not None and (not integer(coupling) or coupling < 1):
            raise ValueError(f"coupling must be None or an integer >= 1, got {coupling!r}")
        if config.min_per_class is not None:
            min_per_class = config.min_per_class
        else:  # None: the coupling when there is one (mining, from_mining), else no minimum
            min_per_class = 0 if coupling is None else coupling
        self.device = torch.device(device)
        if required_classes is None:
            required = torch.ones(num_classes, dtype=torch.bool)
        else:
            required = torch.as_tensor(required_classes)
            if required.dtype != torch.bool or required.shape != (num_classes,):
                raise ValueError(
                    f"required_classes must be a bool tensor of shape ({num_classes},), got "
                    f"{tuple(required.shape)} {required.dtype}"
                )
        required = required.to(self.device)
        num_required = int(required.sum())
        if min_per_class * num_required > team_size:
            raise ValueError(
                f"team_size={team_size} cannot hold min_per_class={min_per_class} agents of each of the "
                f"{num_required} required classes (needs team_size >= {min_per_class * num_required})"
            )
        if generator is None:
            seed = int(torch.randint(0, 2**62, (1,)))
            generator = torch.Generator().manual_seed(seed)
        self.num_classes, self.team_size, self.config = num_classes, team_size, config
        self.min_per_class = min_per_class
        self.required_classes = required
        self.minimum = required.long() * min_per_class  # (I,)
        self.generator = generator
        #: The selection weighting of :meth:`sample_teams`' archive draws (a function of ``Phi``), or None for
        #: each archive's own.
        self.weighting = None if weighting is None else weighting_of(weighting)
        self.num_updates = 0
        if config.init == "random":
            noise = torch.randn(
                (num_classes,), generator=generator, device=generator.device, dtype=torch.float64
            )
            self._w = (noise * config.init_std).to(self.device)
        else:
            self._w = torch.zeros(num_classes, dtype=torch.float64, device=self.device)

    @classmethod
    def from_mining(
        cls,
        mining: MiningConfig,
        config: AlignmentConfig | None = None,
        *,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
    ) -> TeamComposition:
        """The composition for a mining problem: team size, coupling and required classes from ``mining``."""
        return cls(
            NUM_CLASSES,
            mining.team_size,
            config,
            coupling=mining.coupling,
            required_classes=required_classes(mining.problem),
            device=device,
            generator=generator,
        )

    # ------------------------------------------------------------------ weights
    @property
    def w(self) -> torch.Tensor:
        """``(I,)`` float64 copy of the weights."""
        return self._w.clone()

    @property
    def mu(self) -> torch.Tensor:
        """``(I,)`` float64 ``softmax(w)``, the probability of each class per slot."""
        return torch.softmax(self._w, dim=0)

    def entropy(self) -> float:
        """``H(mu) = -sum_i mu_i log mu_i`` in nats (``log I`` for the uniform composition)."""
        log_mu = torch.log_softmax(self._w, dim=0)
        return float(-(log_mu.exp() * log_mu).sum())

    def update(self, f: torch.Tensor) -> dict[str, Any]:
        """Algorithm 2 line 13: ``w <- w + alpha * sum_i grad_w mu_i(w) (f_i - nu log mu_i(w))``.

        The bracket is computed in closed form (no autograd) by :func:`composition_gradient`:
        ``g = J_mu^T (f - nu log mu)`` with ``J_mu = diag(mu) - mu mu^T``, i.e.
        ``g_k = mu_k (a_k - sum_j mu_j a_j)``, ``a = f - nu log mu``, all at the current ``w``. Treating ``f``
        and ``log mu`` as constants, as the paper writes it, gives the exact gradient of
        ``sum_i mu_i f_i + nu H(mu)`` anyway: the term from differentiating ``log mu_i`` is
        ``-nu sum_i grad_w mu_i = 0`` because ``sum_i mu_i = 1``. With ``f`` equal for all classes the step
        raises the entropy (it moves ``mu`` towards uniform): ``g_k`` is positive exactly for the classes
        with ``log mu_k`` below the ``mu``-weighted mean of ``log mu``.

        Args:
            f: ``(I,)`` cumulative fitness of each class, or ``(num_teams, I)`` per team (e.g. the elite
                teams' ``("team", "class_fitness")`` from :func:`~daim_torchrl.rollout.evaluate_teams`),
                reduced by the mean over teams. Section 4.4.1: ``f_i`` counts the ores marked, excavated or
                refined by class ``i``. Any finite values; only differences between classes matter, and their
                size sets the step: DA-IM passes the ``(I,)`` total over every team of the iteration's N
                generations (docs/alignment.md).

        Returns:
            ``{"grad": (I,), "mu": (I,) after the step, "w": (I,) after the step, "f": (I,) the reduced f,
            "grad_norm": float, "step_norm": float, "entropy": float after the step, "objective": float}``,
            tensors float64; ``objective`` is ``sum_i mu_i (f_i - nu log mu_i)`` before the step.

        Raises:
            ValueError: ``f`` has the wrong shape, no rows, or non-finite values.
        """
        f = torch.as_tensor(f)
        if f.dim() not in (1, 2) or f.shape[-1] != self.num_classes or (f.dim() == 2 and f.shape[0] == 0):
            raise ValueError(
                f"f must have shape ({self.num_classes},) or (num_teams >= 1, {self.num_classes}), got "
                f"{tuple(f.shape)}"
            )
        if f.dtype == torch.bool or f.dtype.is_complex:
            raise ValueError(f"f must be a real tensor, got dtype {f.dtype}")
        f = f.to(device=self.device, dtype=torch.float64)
        if not bool(torch.isfinite(f).all()):
            raise ValueError("f contains NaN or inf")
        if f.dim() == 2:
            f = f.mean(0)
        cfg = self.config
        log_mu = torch.log_softmax(self._w, dim=0)
        objective = float((log_mu.exp() * (f - cfg.nu * log_mu)).sum())
        grad = composition_gradient(self._w, f, cfg.nu)
        step = cfg.alpha * grad
        self._w = self._w + step
        self.num_updates += 1
        return {
            "grad": grad,
            "mu": self.mu,
            "w": self.w,
            "f": f,
            "grad_norm": float(grad.norm()),
            "step_norm": float(step.norm()),
            "entropy": self.entropy(),
            "objective": objective,
        }

    # ------------------------------------------------------------------ sampling
    def _draw(self, n: int) -> torch.Tensor:
        mu = self.mu.to(self.generator.device)
        draws = torch.multinomial(mu, n * self.team_size, replacement=True, generator=self.generator)
        return draws.view(n, self.team_size).to(self.device)

    def _valid(self, classes: torch.Tensor) -> torch.Tensor:
        counts = torch.nn.functional.one_hot(classes, self.num_classes).sum(1)
        return (counts >= self.minimum).all(1)

    def sample_compositions(self, n: int) -> torch.Tensor:
        """Draw ``n`` team compositions: each slot's class ~ ``Categorical(mu)`` (Algorithm 2 lines 6, 14).

        Teams with fewer than ``min_per_class`` agents of a required class are then fixed by the rule of
        ``config.repair`` (see :class:`AlignmentConfig` and :func:`repair_compositions`), and the slots of
        every team are sorted by class.

        Args:
            n: number of teams (>= 1).

        Returns:
            ``(n, team_size)`` int64 classes, sorted within each team, with at least ``min_per_class`` agents
            of every required class.
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        classes = self._draw(n)
        if self.config.repair == "resample":
            for _ in range(self.config.max_resamples):
                invalid = (~self._valid(classes)).nonzero().squeeze(1)
                if invalid.numel() == 0:
                    break
                classes[invalid] = self._draw(invalid.numel())
        classes = repair_compositions(classes, self.minimum, self.generator)
        return classes.sort(dim=1).values

    def sample_teams(self, n: int, elite_archives: Sequence[EliteSource], per_team: bool = False) -> SampledTeams:
        """Draw ``n`` new teams from the elite archives (Algorithm 2 line 14, ``T' ~ Categorical^S_{A^E_I}(mu)``).

        The compositions come from :meth:`sample_compositions`; then, for each class ``c`` with ``m_c`` slots
        in total, one :meth:`EliteArchive.sample` of ``m_c`` entries draws the slots' policies with replacement,
        weighted by :attr:`weighting`: by default with probability ``Phi / sum Phi`` (uniform when every ``Phi``
        is 0; a negative ``Phi`` weighs as 0 and warns, pass ``weighting="rank"`` or ``"shifted"`` to the
        constructor for an objective that can be negative). A Python loop over the classes only.

        Args:
            n: number of teams, ``|T| - e`` in line 14.
            elite_archives: the elite archive ``A^E_c`` of each class, in class order (on the generator's
                device).
            per_team: one draw per team and class, given to all of that team's slots of the class (teams that
                share one policy per class, ``MainlandConfig.mutation_unit="team_policy"``); else one per slot.

        Returns:
            :class:`SampledTeams`. A class without slots gets an empty draw (``(0, P)`` flats).

        Raises:
            ValueError: the number of archives is not ``num_classes``, or the archive of a class that the
                sampled teams need is empty.
        """
        if len(elite_archives) != self.num_classes:
            raise ValueError(
                f"elite_archives must hold one archive per class ({self.num_classes}), got {len(elite_archives)}"
            )
        classes = self.sample_compositions(n)
        options = {} if self.weighting is None else {"weighting": self.weighting}
        draws = []
        for c, archive in enumerate(elite_archives):
            mask = classes == c
            m = int(mask.sum())
            if m == 0:
                empty = torch.empty(0, dtype=torch.long, device=archive.device)
                draws.append(ClassDraw(mask, empty, archive.flat[:0].clone(), empty.clone()))
                continue
            if len(archive) == 0:
                raise ValueError(
                    f"elite archive of class {c} is empty, but the sampled teams have {m} slots of class {c}; "
                    "add the elite teams' policies first (Algorithm 2 line 12)"
                )
            if per_team:
                has = mask.any(1)  # (n,)
                indices, flat = archive.sample(int(has.sum()), generator=self.generator, **options)
                team_draw = torch.cumsum(has.long(), 0) - 1  # (n,) row of each team's draw
                pick = team_draw.unsqueeze(1).expand_as(mask)[mask]  # (m,), row-major slots
                indices, flat = indices[pick], flat[pick]
            else:
                indices, flat = archive.sample(m, generator=self.generator, **options)
            draws.append(ClassDraw(mask, indices, flat, archive.uids[indices]))
        return SampledTeams(classes, tuple(draws))

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """The weights, the generator state and the update counter."""
        return {
            "num_classes": self.num_classes,
            "w": self._w.clone(),
            "generator": self.generator.get_state(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a composition with the same ``num_classes``."""
        if state.get("num_classes") != self.num_classes:
            raise ValueError(
                f"state_dict has num_classes={state.get('num_classes')!r}, this has {self.num_classes}"
            )
        w = torch.as_tensor(state["w"])
        if w.shape != (self.num_classes,) or not w.is_floating_point() or not bool(torch.isfinite(w).all()):
            raise ValueError(f"state_dict w must be a finite float tensor of shape ({self.num_classes},)")
        self.generator.set_state(state["generator"])
        self._w = w.to(device=self.device, dtype=torch.float64).clone()
        self.num_updates = int(state["num_updates"])

    def __repr__(self) -> str:
        mu = ", ".join(f"{x:.4f}" for x in self.mu.tolist())
        return (
            f"TeamComposition(num_classes={self.num_classes}, team_size={self.team_size}, "
            f"min_per_class={self.min_per_class}, mu=[{mu}])"
        )
