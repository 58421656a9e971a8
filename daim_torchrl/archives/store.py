"""The row store under both archives: :class:`Archive` (as pyribs' archives over ``ArrayStore``).

One preallocated row per entry (flat parameter vector, descriptor, ``Phi``, visits, uid, parent uid, last seen
time, representative episode), grown by doubling up to the capacity; pyribs' ``add`` with eviction by a
priority each subclass gives (:meth:`Archive._keep_priority`); the ``Phi`` running mean; re-projection through
an :class:`Encoder`; ``state_dict`` and its compact form (:mod:`daim_torchrl.archives.packing`).
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase

from daim_torchrl.archives.checks import _tensor
from daim_torchrl.archives.packing import _pack_flat, _unpack_flat
from daim_torchrl.buffers import bit_view, pack_rows, unpack_rows


@runtime_checkable
class Encoder(Protocol):
    """Anything that maps a batch of episodes to behavior descriptors.

    :class:`daim_torchrl.behavior.BehaviorSpace` is one; tests use small fakes.
    """

    def encode(self, episodes: TensorDictBase) -> torch.Tensor:
        """Map episodes with batch size ``(n, ...)`` to descriptors ``(n, latent_dim)``."""
        ...



class Archive:
    """Common storage of :class:`~daim_torchrl.archives.elite.EliteArchive` and
    :class:`~daim_torchrl.archives.novelty.NoveltyArchive`; not used on its own.

    Entries occupy slots ``0 .. len(archive) - 1`` of preallocated tensors of leading size ``capacity``; the
    accessors (:attr:`flat`, :attr:`descriptors`, :attr:`phi`, ...) return views of the occupied slots, in slot
    order (an entry keeps its slot until it is evicted). Do not write into them.

    ``Phi`` of an entry is the mean team fitness of the teams it took part in, kept as a running mean over
    ``visits`` team evaluations: adding a stored uid (or :meth:`update_fitness`) with ``phi`` over ``v`` teams
    sets ``Phi <- (Phi * visits + phi * v) / (visits + v)`` and ``visits <- visits + v``. A row with
    ``visits = 0`` carries a prior ``Phi`` (e.g. for an island product that has not played yet): it is replaced
    by the first real evaluation and never changes a measured ``Phi``.

    Args:
        num_params: length ``P`` of the flat parameter vectors.
        latent_dim: size of the behavior descriptors (>= 1).
        capacity: maximum number of entries (>= 1).
        device: storage device.
        dtype: floating dtype of parameters and descriptors (``Phi`` is kept in float64 so that long running
            means do not drift).
    """

    #: Registry name (``ARCHIVES[name]``).
    name: ClassVar[str] = "archive"
    #: Default ``capacity``; each subclass states where its value comes from.
    default_capacity: ClassVar[int] = 1000
    #: Rows allocated at construction; the store doubles as entries arrive, up to the capacity.
    initial_rows: ClassVar[int] = 64

    def __init__(
        self,
        num_params: int,
        latent_dim: int,
        *,
        capacity: int | None = None,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        capacity = self.default_capacity if capacity is None else capacity
        for field, value in (("num_params", num_params), ("latent_dim", latent_dim), ("capacity", capacity)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{type(self).__name__}.{field} must be an integer >= 1, got {value!r}")
        if not dtype.is_floating_point:
            raise ValueError(f"{type(self).__name__}.dtype must be a floating dtype, got {dtype}")
        self._capacity, self._num_params, self._latent_dim = capacity, num_params, latent_dim
        self.device, self.dtype = torch.device(device), dtype
        #: One row per slot (pyribs' ``ArrayStore``): every field of every entry; ``"episodes"`` joins it at the
        #: first add with episodes (their shapes come from the caller). Rows are allocated as entries arrive
        #: (doubling, up to ``capacity``), so a large capacity costs nothing until it fills.
        rows = min(capacity, self.initial_rows)
        self._store = TensorDict(
            {
                "flat": torch.zeros(rows, num_params, dtype=dtype),
                "descriptors": torch.zeros(rows, latent_dim, dtype=dtype),
                "phi": torch.zeros(rows, dtype=torch.float64),
                "visits": torch.zeros(rows, dtype=torch.long),
                "uids": torch.full((rows,), -1, dtype=torch.long),
                "parent_uids": torch.full((rows,), -1, dtype=torch.long),
                "last_seen": torch.zeros(rows, dtype=torch.long),
                "has_episode": torch.zeros(rows, dtype=torch.bool),
            },
            batch_size=[rows],
        ).to(self.device)
        #: Ids handed out when ``add`` gets no uids: above every uid this archive has seen.
        self._next_id = 0
        self._size = 0
        self._clock = 0

    # ------------------------------------------------------------------ accessors
    def __len__(self) -> int:
        return self._size

    @property
    def capacity(self) -> int:
        """Maximum number of entries."""
        return self._capacity

    @property
    def num_params(self) -> int:
        """Length ``P`` of the flat parameter vectors."""
        return self._num_params

    @property
    def latent_dim(self) -> int:
        """Size of the descriptors."""
        return self._latent_dim

    @property
    def data(self) -> TensorDict:
        """The occupied slots as one TensorDict, batch size ``(len,)``: the fields below (and ``"episodes"``),
        views in slot order. Do not write into them."""
        return self._store[: self._size]

    def _field(name: str, doc: str) -> property:
        return property(lambda self: self._store.get(name)[: self._size], doc=doc)

    flat = _field("flat", "``(len, P)`` flat parameter vectors.")
    descriptors = _field("descriptors", "``(len, latent_dim)`` behavior descriptors under the current projection.")
    phi = _field("phi", "``(len,)`` float64 fitness ``Phi``: mean team fitness of the teams each entry took part in.")
    visits = _field("visits", "``(len,)`` number of team evaluations ``Phi`` averages over.")
    uids = _field("uids", "``(len,)`` int64 policy uids (unique within the archive).")
    parent_uids = _field("parent_uids", "``(len,)`` int64 uid of each entry's parent, ``-1`` for none.")
    last_seen = _field("last_seen", "``(len,)`` int64 logical time of each entry's last add or fitness update.")
    del _field

    @property
    def episodes(self) -> TensorDict | None:
        """Representative episodes, batch size ``(len, ...)``; ``None`` before the first add with episodes."""
        return self._store.get("episodes")[: self._size] if "episodes" in self._store.keys() else None

    def slots_of(self, uids: torch.Tensor) -> torch.Tensor:
        """Slot of each uid, ``-1`` where the uid is not stored.

        Args:
            uids: ``(n,)`` integer uids.

        Returns:
            ``(n,)`` int64 slots (indices into the accessors).
        """
        uids = _tensor(uids, "uids", (None,), integer=True).to(device=self.device, dtype=torch.long)
        if self._size == 0:
            return torch.full_like(uids, -1)
        stored, order = torch.sort(self._store["uids"][: self._size])
        pos = torch.searchsorted(stored, uids).clamp(max=self._size - 1)
        return torch.where(stored[pos] == uids, order[pos], -1)

    # ------------------------------------------------------------------ eviction rule
    def _keep_priority(self, phi: torch.Tensor) -> torch.Tensor:
        """Primary eviction key of entries with fitness ``phi`` (higher is kept); ties go to ``last_seen``."""
        raise NotImplementedError

    # ------------------------------------------------------------------ writing
    def _reserve(self, rows: int) -> None:
        """Allocate storage for at least ``rows`` entries (doubling, at most ``capacity``); new rows are zero, with
        uid -1. Occupied rows keep their values."""
        have = self._store.batch_size[0]
        if rows <= have:
            return
        grown = min(self._capacity, max(rows, 2 * have))
        extra = self._store[:1].apply(
            lambda v: torch.zeros((grown - have, *v.shape[1:]), dtype=v.dtype, device=self.device),
            batch_size=[grown - have, *self._store.batch_size[1:]],
        )
        extra["uids"].fill_(-1)
        extra["parent_uids"].fill_(-1)
        self._store = torch.cat([self._store, extra], 0)

    def _allocate_episodes(self, like: TensorDictBase) -> TensorDict:
        """Zero storage for the allocated rows' episodes with the keys, per-episode shapes and dtypes of ``like``."""
        rows = self._store.batch_size[0]
        return like.apply(
            lambda v: torch.zeros((rows, *v.shape[1:]), dtype=v.dtype, device=self.device),
            batch_size=[rows, *like.batch_size[1:]],
        )

    def _validate_episodes(self, episodes: Any, n: int) -> TensorDictBase:
        if not isinstance(episodes, TensorDictBase):
            raise ValueError(f"episodes must be a TensorDict, got {type(episodes).__name__}")
        if episodes.batch_dims < 1 or episodes.batch_size[0] != n:
            raise ValueError(f"episodes must have batch size (n={n}, ...), got {tuple(episodes.batch_size)}")
        leaves = dict(episodes.items(include_nested=True, leaves_only=True))
        if not leaves:
            raise ValueError("episodes holds no tensors")
        for key, leaf in leaves.items():
            if not isinstance(leaf, torch.Tensor):
                raise ValueError(f"episodes[{key!r}] must be a tensor, got {type(leaf).__name__}")
            if leaf.dtype.is_floating_point and not bool(torch.isfinite(leaf).all()):
                raise ValueError(f"episodes[{key!r}] contains NaN or inf")
        stored_episodes = self._store.get("episodes", None)
        if stored_episodes is not None:
            if episodes.batch_size[1:] != stored_episodes.batch_size[1:]:
                raise ValueError(
                    f"episodes must have batch size (n, {', '.join(map(str, stored_episodes.batch_size[1:]))}) "
                    f"like the stored episodes, got {tuple(episodes.batch_size)}"
                )
            stored = dict(stored_episodes.items(include_nested=True, leaves_only=True))
            if set(stored) != set(leaves):
                raise ValueError(
                    f"episodes must have the stored keys {sorted(map(str, stored))}, got {sorted(map(str, leaves))}"
                )
            for key, leaf in leaves.items():
                if leaf.shape[1:] != stored[key].shape[1:] or leaf.dtype != stored[key].dtype:
                    raise ValueError(
                        f"episodes[{key!r}] must have per-episode shape {tuple(stored[key].shape[1:])} and dtype "
                        f"{stored[key].dtype}, got {tuple(leaf.shape[1:])} {leaf.dtype}"
                    )
        return episodes

    def _validate_phi(self, phi: Any, n: int, visits: Any) -> tuple[torch.Tensor, torch.Tensor]:
        phi = _tensor(phi, "objective", (n,)).to(device=self.device, dtype=torch.float64)
        if visits is None:
            visits = torch.ones(n, dtype=torch.long, device=self.device)
        else:
            visits = _tensor(visits, "visits", (n,), integer=True).to(device=self.device, dtype=torch.long)
            if bool((visits < 0).any()):
                raise ValueError("visits must be >= 0")
        return phi, visits

    def _merge(
        self, uids: torch.Tensor, phi: torch.Tensor, visits: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Merge repeated uids of one call: (unique uids, inverse, last row, visit sum, merged phi)."""
        unique, inverse = torch.unique(uids, return_inverse=True)
        u = unique.shape[0]
        rows = torch.arange(uids.shape[0], device=self.device)
        last = torch.full((u,), -1, dtype=torch.long, device=self.device)
        last = last.scatter_reduce(0, inverse, rows, reduce="amax")
        visit_sum = torch.zeros(u, dtype=torch.long, device=self.device).index_add_(0, inverse, visits)
        weighted = torch.zeros(u, dtype=torch.float64, device=self.device).index_add_(
            0, inverse, phi * visits
        )
        # All rows of a uid priors (visits 0): the latest prior stands.
        merged = torch.where(visit_sum > 0, weighted / visit_sum.clamp(min=1), phi[last])
        return unique, inverse, last, visit_sum, merged

    def _apply_fitness(self, slots: torch.Tensor, visit_sum: torch.Tensor, merged: torch.Tensor) -> None:
        old_visits = self._store["visits"][slots]
        total = old_visits + visit_sum
        mean = (self._store["phi"][slots] * old_visits + merged * visit_sum) / total.clamp(min=1)
        self._store["phi"][slots] = torch.where(total > 0, mean, merged)
        self._store["visits"][slots] = total

    def add(
        self,
        solution: torch.Tensor,
        objective: torch.Tensor,
        measures: torch.Tensor,
        *,
        episodes: TensorDictBase | None = None,
        uids: torch.Tensor | None = None,
        parent_uids: torch.Tensor | None = None,
        visits: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Add solutions, or update the stored entries of known uids (as pyribs' ``ArchiveBase.add``;
        ``add_to_archives``, Algorithm 2 line 12, Algorithm 4 line 7).

        A row whose uid is not stored becomes a new entry (subject to the eviction rule of the class when the
        archive is full). A row whose uid is stored updates that entry: its ``Phi`` running mean and ``visits``
        (see the class docstring), its episode and its measures; a uid names one parameter vector, so a known
        uid with other parameters is refused. Rows repeating a uid within one call are merged: their objectives
        are averaged with their visit weights, and the last row's episode and measures are used.

        Everything is validated before anything is written: on a ``ValueError`` the archive is unchanged.

        Args:
            solution: ``(n, P)`` flat parameter vectors.
            objective: ``(n,)`` any finite reals (DA-IM: the team fitness phi, mean over ``visits`` teams).
            measures: ``(n, latent_dim)`` behavior descriptors under the current projection.
            episodes: one representative episode per row, batch size ``(n, ...)``, the same keys, shapes and
                dtypes every call; :meth:`update_projection` re-encodes them. None: the rows keep their
                ``measures`` through re-projections.
            uids: ``(n,)`` integer ids; default new ids, above every id this archive has seen.
            parent_uids: ``(n,)`` integer parent ids; default ``-1`` (none).
            visits: ``(n,)`` integers >= 0, the number of teams each objective averages over; default 1. ``0``
                marks the objective as a prior (see the class docstring).

        Returns:
            ``(n,)`` int64 uid of each row (``slots_of`` gives the slot, ``-1`` for a row not stored: rejected or
            evicted by the eviction rule).

        Raises:
            ValueError: a shape, dtype or range is wrong, an input is not finite, or a known uid comes with other
                parameters; the message names the argument.
        """
        flat = _tensor(solution, "solution", (None, self._num_params))
        n = flat.shape[0]
        if episodes is not None:
            episodes = self._validate_episodes(episodes, n)
        descriptors = _tensor(measures, "measures", (n, self._latent_dim))
        phi, visits = self._validate_phi(objective, n, visits)
        if uids is None:
            uids = torch.arange(self._next_id, self._next_id + n, dtype=torch.long, device=self.device)
        uids = _tensor(uids, "uids", (n,), integer=True).to(device=self.device, dtype=torch.long)
        if parent_uids is None:
            parent_uids = torch.full((n,), -1, dtype=torch.long, device=self.device)
        else:
            parent_uids = _tensor(parent_uids, "parent_uids", (n,), integer=True)
            parent_uids = parent_uids.to(device=self.device, dtype=torch.long)
        if n == 0:
            return uids
        flat = flat.to(device=self.device, dtype=self.dtype)
        descriptors = descriptors.to(device=self.device, dtype=self.dtype)
        unique, _, last, visit_sum, merged = self._merge(uids, phi, visits)
        slots = self.slots_of(unique)
        known = slots >= 0
        self._refuse_other_parameters(uids, flat, slots, last)
        self._next_id = max(self._next_id, int(uids.max()) + 1)
        if episodes is not None:
            episodes = episodes.to(self.device)
        self._reserve(min(self._capacity, self._size + int((~known).sum())))
        if episodes is not None and "episodes" not in self._store.keys():
            self._store["episodes"] = self._allocate_episodes(episodes)
        seen = self._clock + last

        # Stored uids: running mean of Phi, newest episode and descriptor.
        if bool(known.any()):
            ks, kr = slots[known], last[known]
            self._apply_fitness(ks, visit_sum[known], merged[known])
            if episodes is not None:
                self._store["episodes"][ks] = episodes[kr]
                self._store["has_episode"][ks] = True
            self._store["descriptors"][ks] = descriptors[kr]
            self._store["last_seen"][ks] = seen[known]

        # New uids: append, or compete with the stored entries when the archive would overflow.
        new = (~known).nonzero().squeeze(1)
        size = self._size
        if size + new.numel() <= self._capacity:
            dest = torch.arange(size, size + new.numel(), device=self.device)
            enter = new
        else:
            priority = torch.cat([self._keep_priority(self._store["phi"][:size]), self._keep_priority(merged[new])])
            recency = torch.cat([self._store["last_seen"][:size], seen[new]])
            # Lexicographic (priority desc, recency desc): sort by the secondary key, then stably by the primary.
            order = torch.argsort(recency, descending=True, stable=True)
            order = order[torch.argsort(priority[order], descending=True, stable=True)]
            kept = torch.zeros(size + new.numel(), dtype=torch.bool, device=self.device)
            kept[order[: self._capacity]] = True
            evicted = (~kept[:size]).nonzero().squeeze(1)
            enter = new[kept[size:]]
            dest = torch.cat([evicted, torch.arange(size, self._capacity, device=self.device)])
            if size:
                slots = torch.where(known & ~kept[:size][slots.clamp(min=0)], -1, slots)
        if enter.numel():
            rows = last[enter]
            entries = {
                "flat": flat[rows], "descriptors": descriptors[rows], "phi": merged[enter],
                "visits": visit_sum[enter], "uids": unique[enter], "parent_uids": parent_uids[rows],
                "last_seen": seen[enter], "has_episode": torch.full_like(rows, episodes is not None, dtype=torch.bool),
            }
            if episodes is not None:
                entries["episodes"] = episodes[rows]
            self._store.update_at_(TensorDict(entries, batch_size=[rows.numel()], device=self.device), dest)
            slots[enter] = dest
        self._size = min(self._capacity, size + new.numel())
        self._clock += n
        return uids

    def _refuse_other_parameters(
        self, uids: torch.Tensor, flat: torch.Tensor, slots: torch.Tensor, last: torch.Tensor
    ) -> None:
        """ValueError when a uid (stored, or repeated in this call) comes with another parameter vector.

        ``slots`` (u,) and ``last`` (u,): each distinct uid's stored slot (-1: none) and its last row (``_merge``).
        Rows of one uid are first checked equal among themselves, so its last row stands for all of them."""
        order = torch.argsort(uids, stable=True)
        su, sf = uids[order], flat[order]
        same_uid = su[1:] == su[:-1]
        clash = same_uid & (sf[1:] != sf[:-1]).any(1)
        known = slots >= 0
        stored_clash = known.clone()
        stored_clash[known] = (self._store["flat"][slots[known]] != flat[last[known]]).any(1)
        if bool(clash.any()) or bool(stored_clash.any()):
            bad = su[1:][clash].tolist() + uids[last[stored_clash]].tolist()
            raise ValueError(f"uids {sorted(set(bad))[:5]} come with other parameters than stored: a uid names one "
                             "parameter vector (give new solutions new uids, or none)")

    def update_fitness(
        self, uids: torch.Tensor, phi: torch.Tensor, *, visits: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Fold new team fitness into the ``Phi`` running means of stored entries (repeated uids all count).

        Use it when stored policies play again on the mainland: ``Phi`` stays the mean team fitness of every
        team the policy took part in. Uids that are not stored are ignored.

        Args:
            uids: ``(n,)`` integer uids.
            phi: ``(n,)`` objectives (any finite reals; DA-IM: team fitness), each the mean over ``visits`` teams.
            visits: ``(n,)`` integers >= 0; default 1.

        Returns:
            ``(n,)`` bool, True where the uid is stored (and was updated).
        """
        uids = _tensor(uids, "uids", (None,), integer=True).to(device=self.device, dtype=torch.long)
        phi, visits = self._validate_phi(phi, uids.shape[0], visits)
        if uids.numel() == 0:
            return torch.zeros(0, dtype=torch.bool, device=self.device)
        unique, inverse, last, visit_sum, merged = self._merge(uids, phi, visits)
        slots = self.slots_of(unique)
        known = slots >= 0
        self._apply_fitness(slots[known], visit_sum[known], merged[known])
        self._store["last_seen"][slots[known]] = self._clock + last[known]
        self._clock += uids.numel()
        return known[inverse]

    def update_projection(self, encoder: Encoder) -> None:
        """Re-encode every stored episode with ``encoder`` in one batched call (Algorithm 4 line 2).

        After the autoencoder is retrained the behavior space moves; this replaces every descriptor by
        ``encoder.encode(self.episodes)`` (under ``torch.no_grad()``). An empty archive is a no-op (the encoder
        is not called).

        Args:
            encoder: any object with ``encode(episodes) -> (n, latent_dim)`` (:class:`Encoder`).

        Raises:
            TypeError: ``encoder`` has no ``encode`` method.
            ValueError: the encoder's output is not a finite ``(len, latent_dim)`` tensor; nothing is written.
        """
        if not isinstance(encoder, Encoder):
            raise TypeError(f"encoder must have an encode(episodes) method, got {type(encoder).__name__}")
        rows = self._store["has_episode"][: self._size].nonzero().squeeze(1)
        if rows.numel() == 0:
            return
        every = rows.numel() == self._size
        with torch.no_grad():
            out = encoder.encode(self.episodes if every else self._store["episodes"][rows])
        out = _tensor(out, "encoder.encode(episodes)", (rows.numel(), self._latent_dim))
        self._store["descriptors"][rows] = out.detach().to(device=self.device, dtype=self.dtype)

    # ------------------------------------------------------------------ checkpointing
    #: The store's fields as :meth:`state_dict` writes them (``"episodes"`` apart: it may be absent).
    FIELDS: ClassVar[tuple[str, ...]] = (
        "flat", "descriptors", "phi", "visits", "uids", "parent_uids", "last_seen", "has_episode"
    )

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore the archive (copies of the occupied slots)."""
        data = self.data  # leaves cloned one by one: a TensorDict clone of the store lost the sign of -0.0 here
        return {
            "name": self.name,
            "capacity": self._capacity,
            "num_params": self._num_params,
            "latent_dim": self._latent_dim,
            "size": self._size,
            "clock": self._clock,
            **{field: data.get(field).clone() for field in self.FIELDS},
            "episodes": data.get("episodes").clone() if "episodes" in data.keys() else None,
            "next_id": self._next_id,
        }

    def compact_state_dict(self, shared: Archive | None = None) -> dict[str, Any]:
        """:meth:`state_dict` in a lossless compact form for checkpoints; :meth:`load_state_dict` reads both.

        The parameter vectors are stored as bitmasks of where they differ from a common reference row
        (:func:`_pack_flat`), the episodes without their repeated next observations
        (:func:`daim_torchrl.buffers.pack_rows`). An entry whose uid and parameter vector (bitwise) are also in
        ``shared`` (A^E's entries are in A^N, Algorithm 2 line 12) keeps only the row index into ``shared``;
        restore ``shared`` first and pass it to :meth:`load_state_dict`.

        Args:
            shared: another archive of the same ``P`` holding some of these entries.
        """
        state = self.state_dict()
        flat, s = state.pop("flat"), self._size
        rows = torch.full((s,), -1, dtype=torch.long, device=self.device)
        if shared is not None and s and shared._size:
            order = shared._store["uids"][: shared._size].argsort()
            sorted_uids = shared._store["uids"][: shared._size][order]
            at = torch.searchsorted(sorted_uids, state["uids"]).clamp(max=shared._size - 1)
            found = sorted_uids[at] == state["uids"]
            rows = torch.where(found, order[at], rows)
            same = (bit_view(shared._store["flat"][rows.clamp(min=0)]) == bit_view(flat)).all(1)
            rows = torch.where(found & same, rows, -1)
        state["shared_rows"] = rows
        state["flat_packed"] = _pack_flat(flat[rows < 0])
        episodes = state.pop("episodes")
        state["episodes_packed"] = None if episodes is None else pack_rows(episodes)
        return state

    def load_state_dict(self, state: dict[str, Any], shared: Archive | None = None) -> None:
        """Restore a :meth:`state_dict` or :meth:`compact_state_dict` of an archive of the same class,
        capacity, ``P`` and ``latent_dim`` (``shared``: the archive the compact state was saved against)."""
        if "flat_packed" in state:
            state = dict(state)
            rows = state.pop("shared_rows").to(self.device)
            flat = torch.zeros(rows.shape[0], self._num_params, dtype=self.dtype, device=self.device)
            flat[rows < 0] = _unpack_flat(state.pop("flat_packed"), self.device)
            if (rows >= 0).any():
                if shared is None or int(rows.max()) >= shared._size:
                    raise ValueError("compact state_dict refers to a shared archive: pass it (restored first)")
                if not torch.equal(shared._store["uids"][rows[rows >= 0]], state["uids"].to(self.device)[rows >= 0]):
                    raise ValueError("compact state_dict: the shared archive holds other uids than when saved")
                flat[rows >= 0] = shared._store["flat"][rows[rows >= 0]]
            state["flat"] = flat
            packed = state.pop("episodes_packed")
            state["episodes"] = None if packed is None else unpack_rows(packed, device=self.device)
        for field, mine in (
            ("name", self.name),
            ("capacity", self._capacity),
            ("num_params", self._num_params),
            ("latent_dim", self._latent_dim),
        ):
            if state.get(field) != mine:
                raise ValueError(f"state_dict has {field}={state.get(field)!r}, this archive has {mine!r}")
        s = int(state["size"])
        fields = self.FIELDS
        for field in fields:
            if state[field].shape[0] != s:
                raise ValueError(f"state_dict {field} must have {s} rows, got {state[field].shape[0]}")
        episodes = state["episodes"]
        if episodes is not None and episodes.batch_size[0] != s:
            raise ValueError(f"state_dict episodes must have {s} rows")
        self._reserve(s)
        if "episodes" in self._store.keys():
            del self._store["episodes"]
        if episodes is not None:
            self._store["episodes"] = self._allocate_episodes(episodes)
        self._store["has_episode"].zero_()
        rows = TensorDict({f: state[f] for f in fields}, batch_size=[s]).to(self.device)
        if episodes is not None:
            rows["episodes"] = episodes.to(self.device)
        self._store[:s] = rows
        self._size, self._clock = s, int(state["clock"])
        self._next_id = int(state["next_id"])

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(len={self._size}, capacity={self._capacity}, num_params={self._num_params}, "
            f"latent_dim={self._latent_dim}, device={self.device})"
        )

