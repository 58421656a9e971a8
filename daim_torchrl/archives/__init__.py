"""Elite and novelty archives of one island (paper section 3.2, Figure 2 D/E, Algorithm 4, Algorithm 2 line 12).

Each island ``i`` keeps two instances of its learned behavior space:

* :class:`EliteArchive` (``A^E``): policies from the mainland's elite teams and the island's own products
  (``theta^pg``, ``theta^n``), each with its fitness ``Phi`` = mean team fitness ``phi`` of the teams it took part
  in. :meth:`EliteArchive.sample` draws ES starting points with probability proportional to ``Phi``
  (Algorithm 4 line 3).
* :class:`NoveltyArchive` (``A^N``): every policy that played on the mainland; :meth:`NoveltyArchive.novelty`
  is the novelty score ``psi`` of equation 1, the mean Euclidean distance to the ``K`` nearest stored
  descriptors, used as the ES objective (Algorithm 4 line 5).

Both store, per entry, the flat parameter vector ``(P,)`` (archives trade flat vectors, see
:mod:`daim_torchrl.policies.flat`), one representative episode (so that the archive can re-project itself
when the autoencoder is retrained, Algorithm 4 line 2, :meth:`Archive.update_projection`), its descriptor
``(latent_dim,)``, ``Phi``, the number of team evaluations ``Phi`` averages over (``visits``), the policy
``uid`` and its ``parent_uid``. Storage is preallocated with a fixed ``capacity``; every operation is
vectorized over entries (no Python loop over entries).

Eviction rules (the paper's archives are unbounded; ours are bounded, see each class):

* :class:`EliteArchive`: when full, the lowest-``Phi`` entries are evicted; among equal ``Phi`` the least
  recently seen entry goes first. An incoming policy whose ``Phi`` is below every stored ``Phi`` is rejected.
* :class:`NoveltyArchive`: when full, the least recently seen entries are evicted (a sliding window over the
  mainland's history, refreshed whenever a policy plays again).

"Seen" means added or given a fitness update (:meth:`Archive.add` of a stored uid, :meth:`Archive.update_fitness`).

Where each part lives:

* :mod:`~daim_torchrl.archives.store`: :class:`Archive`, the row store both archives share (rows, growth,
  eviction by each class's priority, the ``Phi`` running mean, projection, ``state_dict``), and the
  :class:`Encoder` protocol of :meth:`Archive.update_projection`;
* :mod:`~daim_torchrl.archives.elite`: :class:`EliteArchive`, its fitness-weighted draw :func:`draw_by_phi` and
  the selection weightings :data:`WEIGHTINGS` (``"proportional"``, the paper's and the default; ``"rank"`` and
  ``"shifted"`` for any real objective);
* :mod:`~daim_torchrl.archives.novelty`: :class:`NoveltyArchive` and its kNN, :func:`knn_mean_distance`;
* :mod:`~daim_torchrl.archives.packing`: the lossless bitmask packing of parameter vectors that
  :meth:`Archive.compact_state_dict` writes;
* :mod:`~daim_torchrl.archives.checks`: the tensor argument checks the archives share.
"""

from __future__ import annotations

from daim_torchrl.archives.elite import (
    WEIGHTINGS,
    EliteArchive,
    Weighting,
    draw_by_phi,
    proportional,
    rank,
    shifted,
)
from daim_torchrl.archives.novelty import NoveltyArchive, knn_mean_distance
from daim_torchrl.archives.store import Archive, Encoder

__all__ = [
    "ARCHIVES",
    "WEIGHTINGS",
    "Archive",
    "EliteArchive",
    "Encoder",
    "NoveltyArchive",
    "Weighting",
    "draw_by_phi",
    "knn_mean_distance",
    "proportional",
    "rank",
    "shifted",
]

#: Every archive class by registry name (contract tests run over all of them).
ARCHIVES: dict[str, type[Archive]] = {class_index.name: class_index for class_index in (EliteArchive, NoveltyArchive)}
