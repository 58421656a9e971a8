"""The novelty archive ``A^N`` (:class:`NoveltyArchive`) and the kNN of equation 1 (:func:`knn_mean_distance`)."""

from __future__ import annotations

import math
from typing import Any

import torch

from daim_torchrl.archives.checks import _tensor
from daim_torchrl.archives.store import Archive

#: Largest number of query-entry distances held at once by the kNN (queries are processed in chunks of
#: ``_KNN_CHUNK_ELEMENTS // archive_size`` rows): 4M float32 distances = 16 MiB.
_KNN_CHUNK_ELEMENTS = 1 << 22


def _check_k(k: Any) -> int:
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be an integer >= 1, got {k!r}")
    return k


def knn_mean_distance(
    queries: torch.Tensor, points: torch.Tensor, k: int, *, exclude_self: bool = False
) -> torch.Tensor:
    """Mean Euclidean distance of each query to its ``k`` nearest ``points`` (equation 1 without the archive).

    Vectorized ``torch.cdist`` + ``topk``, in chunks of queries so that at most ``2**22`` distances are held
    at once. Distances are computed directly (``compute_mode="donot_use_mm_for_euclid_dist"``), not via the
    matrix-product expansion, so a query identical to a point is at distance exactly 0.

    Args:
        queries: ``(m, d)`` descriptors to score.
        points: ``(N, d)`` reference descriptors.
        k: number of neighbours ``K >= 1``. With fewer than ``k`` candidates, all candidates are used (the mean
            is over the candidates, not divided by ``k``).
        exclude_self: drop, for each query, one point at distance exactly 0 (the query's own copy when the
            queries are the points themselves); queries with no exact match are unaffected. Further exact
            duplicates still count, at distance 0.

    Returns:
        ``(m,)`` mean distances, dtype of ``points``. A query with no candidate (``N == 0``, or ``N == 1`` and
        excluded) scores 0.
    """
    k = _check_k(k)
    m, n = queries.shape[0], points.shape[0]
    out = torch.zeros(m, dtype=points.dtype, device=points.device)
    if m == 0 or n == 0:
        return out
    queries = queries.to(dtype=points.dtype, device=points.device)
    k_eff = min(k, n)
    chunk = max(1, _KNN_CHUNK_ELEMENTS // n)
    for start in range(0, m, chunk):
        dist = torch.cdist(
            queries[start : start + chunk], points, compute_mode="donot_use_mm_for_euclid_dist"
        )
        if exclude_self:
            zero = dist == 0
            first = zero.to(torch.uint8).argmax(dim=1, keepdim=True)
            own = zero.gather(1, first)
            dist.scatter_(1, first, torch.where(own, math.inf, dist.gather(1, first)))
        nearest = torch.topk(dist, k_eff, dim=1, largest=False, sorted=False).values
        finite = torch.isfinite(nearest)
        count = finite.sum(dim=1)
        total = torch.where(finite, nearest, 0.0).sum(dim=1)
        out[start : start + chunk] = torch.where(count > 0, total / count.clamp(min=1), 0.0)
    return out


class NoveltyArchive(Archive):
    """Novelty archive ``A^N``: every policy that played on the mainland; scores novelty (equation 1).

    Filled like the elite archive (Algorithm 2 line 12, Algorithm 4 line 7; the paper says it "retains all
    policies that have participated on the mainland"). :meth:`novelty` is the ES objective ``psi``.

    Eviction: when an add would overflow ``capacity``, the least recently seen entries (oldest last add or
    fitness update) go, whatever their ``Phi`` (why not least-novel or fitness-based: docs/islands.md). Default
    ``capacity`` 10000 (the paper's archive is unbounded; kNN cost in ``benchmarks/archive_knn.py``).

    Args:
        k: default number of neighbours ``K`` of :meth:`novelty`. The paper gives none; 10 is NS-ES's value
            (Conti et al. 2018).
        **kwargs: see :class:`Archive`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> archive = NoveltyArchive(num_params=3, latent_dim=2, capacity=3, k=2)
        >>> archive.novelty(torch.zeros(1, 2))            # empty archive: novelty 0
        tensor([0.])
        >>> corners = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
        >>> episodes = TensorDict({"x": torch.zeros(3, 5, 1)}, batch_size=[3, 5])
        >>> archive.add(torch.zeros(3, 3), torch.zeros(3), corners, episodes=episodes)   # ids assigned
        tensor([0, 1, 2])
        >>> archive.novelty(torch.tensor([[0.0, 0.0]]))    # (0 + 3) / 2
        tensor([1.5000])
        >>> archive.novelty(torch.tensor([[0.0, 0.0]]), k=10)   # k > len: all 3 entries, (0 + 3 + 4) / 3
        tensor([2.3333])
        >>> archive.novelty(corners, exclude_self=True)    # each corner against the other two
        tensor([3.5000, 4.0000, 4.5000])
        >>> archive.add(torch.zeros(1, 3), torch.zeros(1), torch.ones(1, 2), episodes=episodes[:1])
        tensor([3])
        >>> archive.slots_of(torch.tensor([3]))    # full: the least recently seen (uid 0) was evicted, uid 3 took slot 0
        tensor([0])
        >>> archive.uids.tolist()
        [3, 1, 2]
    """

    name = "novelty"
    default_capacity = 10_000

    def __init__(self, num_params: int, latent_dim: int, *, k: int = 10, **kwargs: Any) -> None:
        super().__init__(num_params, latent_dim, **kwargs)
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"NoveltyArchive.k must be an integer >= 1, got {k!r}")
        self.k = k

    def _keep_priority(self, phi: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(phi)

    def novelty(
        self, descriptors: torch.Tensor, k: int | None = None, *, exclude_self: bool = False
    ) -> torch.Tensor:
        """Novelty ``psi`` of equation 1: mean distance to the ``K`` nearest stored descriptors.

        ``psi(theta) = 1/K sum_{k=1..K} ||d_theta - d_k||_2`` over the ``K`` nearest neighbours ``d_k`` of
        ``d_theta`` in the archive (paper section 2.3). Vectorized: :func:`knn_mean_distance`.

        * ``k`` larger than the archive: every stored entry is used (the mean over ``len`` entries).
        * Empty archive: every query scores 0. Zeros rather than ``+inf`` keep the ES arithmetic finite (an
          infinite fitness turns ``sum F_i eps_i`` into inf/NaN); with all novelty equal the ES step is a
          no-op. The island fills the archive from the mainland before the first ES step, so this only guards
          against misuse.
        * ``exclude_self=True`` scores archive members against the others: for each query, one stored entry at
          distance exactly 0 (its own copy) is left out, so ``k`` real neighbours are used. Leave it False for
          ES candidates, which are not in the archive (a candidate that lands exactly on a stored behavior is
          then correctly scored with a 0 distance).

        Args:
            descriptors: ``(m, latent_dim)`` descriptors to score.
            k: number of neighbours ``K >= 1``; default :attr:`k`.
            exclude_self: see above.

        Returns:
            ``(m,)`` novelty scores, in the archive's dtype.
        """
        k = self.k if k is None else _check_k(k)
        descriptors = _tensor(descriptors, "descriptors", (None, self._latent_dim))
        return knn_mean_distance(
            descriptors.to(device=self.device, dtype=self.dtype),
            self.descriptors,
            k,
            exclude_self=exclude_self,
        )
