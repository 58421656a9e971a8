"""The lineage of every policy a run creates: one uid counter and one record (Figure 5's phylogeny).

An algorithm owns one :class:`Lineage` and passes it down: the mainland draws the uids of its initial and mutated
policies from it, the islands those of their products, and each records where a policy came from. Uids never
change or repeat, so a policy is followed through pools, archives and checkpoints by its uid alone.
"""

from __future__ import annotations

import torch

#: Where a policy came from: the initial population, a mainland mutation (Algorithm 3 line 9), an island's
#: theta^pg (Algorithm 4 line 6) or theta^n (lines 4-5), a learner migrated by MERL or DA-IM's generation learners,
#: or a mutation of an island actor migrated by IM.
ORIGINS: tuple[str, ...] = ("initial", "mutation", "island_pg", "island_es", "learner", "island_mutation")
_FIELDS = ("uid", "parent_uid", "cls", "generation", "origin")


class Lineage:
    """Rows ``(uid, parent_uid, cls, generation, origin)`` of every recorded policy, and the uid counter.

    Read a field as ``lineage["uid"]`` (an ``(n,)`` int64 tensor; ``parent_uid`` is -1 for none; ``origin``
    indexes :data:`ORIGINS`).

    Examples:
        >>> lineage = Lineage()
        >>> first = lineage.new_uids(3)
        >>> lineage.record(first, torch.full((3,), -1), class_index=0, generation=0, origin="initial")
        >>> child = lineage.new_uids(1)
        >>> lineage.record(child, first[:1], class_index=0, generation=1, origin="mutation")
        >>> lineage["parent_uid"].tolist(), lineage.uids_of("mutation").tolist()
        ([-1, -1, -1, 0], [3])
    """

    def __init__(self, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.next_uid = 0
        self._rows = {k: torch.zeros(0, dtype=torch.long, device=self.device) for k in _FIELDS}

    def __getitem__(self, field: str) -> torch.Tensor:
        return self._rows[field]

    def __len__(self) -> int:
        return self._rows["uid"].numel()

    def new_uids(self, n: int) -> torch.Tensor:
        """(n,) fresh uids, never drawn before."""
        out = torch.arange(self.next_uid, self.next_uid + n, dtype=torch.long, device=self.device)
        self.next_uid += n
        return out

    def record(self, uids: torch.Tensor, parent_uids: torch.Tensor, *, class_index: int, generation: int, origin: str) -> None:
        """Append policies ``uids`` (n,) with their ``parent_uids`` (n,) (-1: none), class, generation and origin."""
        if origin not in ORIGINS:
            raise ValueError(f"origin must be one of {ORIGINS}, got {origin!r}")
        uids, parent_uids = uids.reshape(-1).to(self.device), parent_uids.reshape(-1).to(self.device)
        if uids.numel() != parent_uids.numel():
            raise ValueError(f"record: {uids.numel()} uids but {parent_uids.numel()} parent uids")
        n = uids.numel()
        part = {"uid": uids, "parent_uid": parent_uids, "cls": torch.full((n,), class_index, dtype=torch.long, device=self.device),
                "generation": torch.full((n,), generation, dtype=torch.long, device=self.device),
                "origin": torch.full((n,), ORIGINS.index(origin), dtype=torch.long, device=self.device)}
        for k, v in part.items():
            self._rows[k] = torch.cat([self._rows[k], v])

    def uids_of(self, *origins: str) -> torch.Tensor:
        """(m,) uids recorded with any of ``origins``, in record order."""
        codes = torch.tensor([ORIGINS.index(o) for o in origins], device=self.device)
        return self._rows["uid"][torch.isin(self._rows["origin"], codes)]

    def rows(self, start: int = 0) -> dict[str, torch.Tensor]:
        """The recorded rows from row ``start`` on, per field (n,): what :meth:`append` copies into another lineage."""
        return {k: v[start:].clone() for k, v in self._rows.items()}

    def append(self, rows: dict[str, torch.Tensor]) -> None:
        """Append another lineage's :meth:`rows` (recorded elsewhere with uids drawn from this one)."""
        for k in _FIELDS:
            self._rows[k] = torch.cat([self._rows[k], rows[k].to(self.device)])

    def state_dict(self) -> dict:
        return {"next_uid": self.next_uid, **{k: v.clone() for k, v in self._rows.items()}}

    def load_state_dict(self, state: dict) -> None:
        """Load in place (every holder of this object sees the loaded lineage)."""
        self.next_uid = int(state["next_uid"])
        self._rows = {k: state[k].to(self.device) for k in _FIELDS}


__all__ = ["ORIGINS", "Lineage"]
