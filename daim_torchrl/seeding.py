"""One run seed split into independent seeds per component (the ground floor: imports nothing of the library)."""

from __future__ import annotations

import numpy as np


def split_seeds(seed: int, names: tuple[str, ...]) -> dict[str, int]:
    """Independent 63-bit seeds per component from one run seed (``numpy.random.SeedSequence.spawn``).

    Examples:
        >>> seeds = split_seeds(0, ("mainland", "env"))
        >>> sorted(seeds) == ["env", "mainland"] and seeds["env"] != seeds["mainland"]
        True
    """
    children = np.random.SeedSequence(seed).spawn(len(names))
    return {name: int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)) for name, child in zip(names, children, strict=True)}


__all__ = ["split_seeds"]
