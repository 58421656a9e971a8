"""The elite archive ``A^E`` (:class:`EliteArchive`), its fitness-weighted draw (:func:`draw_by_phi`) and the
selection weightings that draw can use (:data:`WEIGHTINGS`: :func:`proportional`, :func:`rank`, :func:`shifted`)."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

from daim_torchrl.archives.store import Archive

#: A selection weighting: ``(m,)`` fitness ``Phi`` -> ``(m,)`` finite weights ``>= 0``, not all 0; the draw is
#: ``P(x) = weight(x) / sum_y weight(y)``. One of :data:`WEIGHTINGS` by name, or any such callable.
Weighting = Callable[[torch.Tensor], torch.Tensor]

#: What :func:`proportional` warns when it meets a negative ``Phi`` (one message, so Python's default warning
#: filter shows it once).
NEGATIVE_PHI_WARNING = (
    "the fitness Phi that the draw weighs by has negative values, which weighting='proportional' (the default: "
    "the paper's, for Phi in [0, 1]) counts as 0: such entries are never drawn while some Phi > 0, and all are "
    "drawn uniformly when none is. For an objective that can be negative pass weighting='rank' or "
    "weighting='shifted' (EliteArchive.sample(n, weighting=...), TeamComposition(..., weighting=...))"
)


def proportional(phi: torch.Tensor) -> torch.Tensor:
    """The paper's weighting, for ``Phi`` in [0, 1] (Algorithm 4 line 3, Algorithm 2 line 14): ``max(Phi, 0)``.

    All ones (the uniform draw, the limit of equal ``Phi``) when no ``Phi`` is positive. A negative ``Phi``
    weighs as 0 and warns (:data:`NEGATIVE_PHI_WARNING`): for an objective that can be negative, :func:`rank`
    or :func:`shifted` keep the selection pressure.

    Args:
        phi: ``(m,)`` fitness.

    Returns:
        ``(m,)`` weights, dtype of ``phi``.

    Examples:
        >>> proportional(torch.tensor([0.0, 0.25, 0.75]))
        tensor([0.0000, 0.2500, 0.7500])
        >>> proportional(torch.zeros(3))
        tensor([1., 1., 1.])
    """
    if bool((phi < 0).any()):
        warnings.warn(NEGATIVE_PHI_WARNING, UserWarning, stacklevel=2)
    weights = phi.clamp(min=0.0)
    if not bool((weights > 0).any()):
        weights = torch.ones_like(weights)
    return weights


def rank(phi: torch.Tensor) -> torch.Tensor:
    """Linear ranking, for any real objective: the weight of an entry is its rank, 1 for the lowest ``Phi`` up
    to ``m`` for the highest; tied entries share the mean of their ranks.

    Depends on the order of the ``Phi`` only (any increasing transform of the objective gives the same draw):
    the entry of rank ``r`` is drawn with probability ``2 r / (m (m + 1))``, the best ``m`` times as often as
    the worst, however far apart their ``Phi`` are.

    Args:
        phi: ``(m,)`` fitness.

    Returns:
        ``(m,)`` float64 ranks.

    Examples:
        >>> rank(torch.tensor([-30.0, 2.0, -1.0, 2.0]))
        tensor([1.0000, 3.5000, 2.0000, 3.5000], dtype=torch.float64)
    """
    ordered = phi.contiguous().sort().values
    below = torch.searchsorted(ordered, phi.contiguous(), side="left")  # entries with a lower Phi
    upto = torch.searchsorted(ordered, phi.contiguous(), side="right")  # ... with a lower or equal Phi
    return (below + upto + 1).to(torch.float64) / 2  # mean of the ranks below + 1 .. upto


def shifted(phi: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Proportional to the distance above the worst entry, for any real objective: ``Phi - min Phi + eps``.

    Keeps the objective's scale (an entry twice as far above the worst is drawn twice as often), unlike
    :func:`rank`; the worst entry weighs ``eps``, so it is almost never drawn while the others are spread by
    more than ``eps``, as a 0 under :func:`proportional`. All equal ``Phi``: the uniform draw. Another ``eps``:
    pass ``functools.partial(shifted, eps=...)``.

    Args:
        phi: ``(m,)`` fitness.
        eps: weight of the worst entry (> 0), in units of ``Phi``.

    Returns:
        ``(m,)`` weights, dtype of ``phi``.

    Examples:
        >>> shifted(torch.tensor([-3.0, -1.0, 0.0], dtype=torch.float64), eps=0.5)
        tensor([0.5000, 2.5000, 3.5000], dtype=torch.float64)
    """
    return phi - phi.min() + eps


#: The named selection weightings (the ``weighting`` argument of :func:`draw_by_phi`, :meth:`EliteArchive.sample`
#: and :class:`~daim_torchrl.alignment.TeamComposition`).
WEIGHTINGS: dict[str, Weighting] = {"proportional": proportional, "rank": rank, "shifted": shifted}


def weighting_of(weighting: str | Weighting) -> Weighting:
    """The weighting function of a name of :data:`WEIGHTINGS`, or ``weighting`` itself when it is callable.

    Raises:
        ValueError: an unknown name. TypeError: neither a name nor a callable.
    """
    if isinstance(weighting, str):
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {sorted(WEIGHTINGS)} or a callable, got {weighting!r}")
        return WEIGHTINGS[weighting]
    if not callable(weighting):
        raise TypeError(f"weighting must be one of {sorted(WEIGHTINGS)} or a callable, got {type(weighting).__name__}")
    return weighting


def draw_by_phi(
    phi: torch.Tensor,
    n: int,
    generator: torch.Generator | None = None,
    weighting: str | Weighting = "proportional",
) -> torch.Tensor:
    """(n,) int64 indices into ``phi`` (m,), drawn with replacement with ``P(x) = w(x) / sum_y w(y)``,
    ``w = weighting(phi)``: :meth:`EliteArchive.sample`'s draw, one ``torch.multinomial``.

    The default, ``"proportional"``, is the paper's ``P(x) = Phi(x) / sum Phi`` (negative ``Phi`` weighs as 0
    and warns; uniform when no ``Phi`` is positive); ``"rank"`` and ``"shifted"`` suit any real objective (see
    :data:`WEIGHTINGS`). A callable of one's own must return ``(m,)`` finite weights ``>= 0``, not all 0
    (checked).
    """
    fn = weighting_of(weighting)
    weights = fn(phi)
    if fn not in WEIGHTINGS.values():
        _check_weights(weights, phi)
    return torch.multinomial(weights, n, replacement=True, generator=generator)


def _check_weights(weights: object, phi: torch.Tensor) -> None:
    if not isinstance(weights, torch.Tensor) or weights.shape != phi.shape or not weights.is_floating_point():
        got = f"{tuple(weights.shape)} {weights.dtype}" if isinstance(weights, torch.Tensor) else type(weights).__name__
        raise ValueError(f"weighting must return a float tensor of the shape of phi {tuple(phi.shape)}, got {got}")
    if not bool((torch.isfinite(weights) & (weights >= 0)).all()) or not bool((weights > 0).any()):
        raise ValueError(f"weighting must return finite weights >= 0, not all 0, got {weights.tolist()}")


class EliteArchive(Archive):
    """Elite archive ``A^E``: policies of elite teams and island products, sampled by fitness.

    Filled by the mainland's elite teams (Algorithm 2 line 12) and the island's ``theta^pg`` and ``theta^n``
    (Algorithm 4 line 7); :meth:`sample` draws the ES starting point ``theta^n`` (Algorithm 4 line 3) and the
    mainland draws new teams from it (Algorithm 2 line 14).

    Eviction: when an add would overflow ``capacity``, stored and incoming entries are ranked by ``Phi``
    (highest kept), ties broken by recency (most recently seen kept), and the lowest-ranked are evicted. The
    archive thus keeps the best ``capacity`` policies by the quantity :meth:`sample` favours, so eviction
    removes exactly the entries least likely to be sampled. Recency breaks ties because early in a run most
    ``Phi`` are 0: the archive then keeps refreshing with the newest policies instead of freezing on the
    first ones. An incoming policy whose ``Phi`` is below every stored ``Phi`` of a full archive is rejected
    (``add`` returns ``-1`` for it).

    Default ``capacity`` 1000: the paper gives none. The archive gains at most the class's policies of the
    ``e`` elite teams plus 2 island products per DA-IM iteration (10 elites x 4 agents of a class + 2 = 42 with
    the mainland's defaults), so 1000 holds roughly the last 25 iterations' best.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> archive = EliteArchive(num_params=3, latent_dim=2, capacity=4)
        >>> episodes = TensorDict({"x": torch.zeros(2, 5, 1)}, batch_size=[2, 5])
        >>> first = torch.randn(2, 3)
        >>> archive.add(first, torch.tensor([0.0, 0.5]), torch.randn(2, 2), episodes=episodes,
        ...             uids=torch.tensor([7, 8]))
        tensor([7, 8])
        >>> indices, flat = archive.sample(1000, generator=torch.Generator().manual_seed(0))
        >>> indices.unique().tolist(), flat.shape   # Phi = 0 is never drawn while another entry has Phi > 0
        ([1], torch.Size([1000, 3]))
        >>> archive.add(first[:1], torch.tensor([1.0]), torch.randn(1, 2), episodes=episodes[:1],
        ...             uids=torch.tensor([7]))    # uid 7 played again: Phi running mean (0 + 1) / 2
        tensor([7])
        >>> archive.phi.tolist(), archive.visits.tolist()
        ([0.5, 0.5], [2, 1])
    """

    name = "elite"
    default_capacity = 1000

    def _keep_priority(self, phi: torch.Tensor) -> torch.Tensor:
        return phi

    def sample(
        self, n: int, generator: torch.Generator | None = None, *, weighting: str | Weighting = "proportional"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw ``n`` entries with replacement, ``P(x) = w(x) / sum_y w(y)`` with ``w = weighting(Phi)``; by
        default ``P(x) = Phi(x) / sum_y Phi(y)`` (Algorithm 4 line 3).

        Uses ``torch.multinomial`` (TorchRL's ``PrioritizedSampler`` does not work here, TORCHRL-NOTES). The
        default weighting, ``"proportional"``, is the paper's, for ``Phi`` in [0, 1]: when every ``Phi`` is 0
        (no stored policy has been in a team that scored yet) the draw is uniform, the limit of the paper's
        distribution with every ``Phi`` equal; entries with ``Phi = 0`` are never drawn while some ``Phi > 0``;
        a negative ``Phi`` weighs as 0, with a warning. The archive stores any real objective: for one that can
        be negative pass ``weighting="rank"`` (linear ranking) or ``"shifted"`` (``Phi - min Phi + eps``), or a
        callable of one's own (:func:`draw_by_phi`).

        Args:
            n: number of draws (>= 1).
            generator: random generator on the archive's device (seed it for reproducible draws).
            weighting: a name of :data:`WEIGHTINGS` or a callable ``(m,) Phi -> (m,)`` weights.

        Returns:
            ``(indices, flat)``: ``(n,)`` int64 slots and ``(n, P)`` copies of their parameter vectors (look up
            ``archive.uids[indices]`` for the parents of the ES products).

        Raises:
            ValueError: the archive is empty, ``n < 1``, or an unknown weighting.

        Examples:
            >>> archive = EliteArchive(num_params=1, latent_dim=1, capacity=3)
            >>> _ = archive.add(torch.zeros(3, 1), torch.tensor([-9.0, -2.0, -1.0]), torch.zeros(3, 1))
            >>> rank(archive.phi) / rank(archive.phi).sum()   # P(x) under weighting="rank": 1/6, 2/6, 3/6
            tensor([0.1667, 0.3333, 0.5000], dtype=torch.float64)
            >>> indices, _ = archive.sample(6000, torch.Generator().manual_seed(0), weighting="rank")
            >>> torch.bincount(indices).tolist()
            [983, 2022, 2995]
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        if self._size == 0:
            raise ValueError(
                "EliteArchive.sample: the archive is empty; add policies first (Algorithm 2 line 12)"
            )
        indices = draw_by_phi(self.phi, n, generator, weighting)
        return indices, self._store["flat"][indices]
