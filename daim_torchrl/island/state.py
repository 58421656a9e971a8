"""What an island step works with: the elite teams it plays in (:class:`EliteContext`), what it leaves for the
diagnostics (:data:`PRODUCT_FIELDS`) and the error a non-finite component raises (:class:`IslandError`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from daim_torchrl.policies import PolicyPool
from daim_torchrl.teams import TeamBatch


@dataclass
class EliteContext:
    """Teams the island plays its candidates in: the mainland's elite teams and the pools they index."""

    teams: TeamBatch
    pools: Sequence[PolicyPool]
    generation: int = 0
    """The mainland generation the elites come from (the birth generation recorded for the island's products)."""


#: What an island's step leaves for the diagnostics (its products' parameters, Phi, uids and r_d).
PRODUCT_FIELDS = ("last_product_params", "last_product_phi", "last_product_uids", "last_product_rd")


class IslandError(RuntimeError):
    """A component of an island produced non-finite values; nothing was written to the archives."""


__all__ = ["PRODUCT_FIELDS", "EliteContext", "IslandError"]
