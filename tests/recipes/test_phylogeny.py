"""Figure 5's tree (daim_torchrl.compare.phylogeny) against slow walks over a random lineage."""

from __future__ import annotations

import numpy as np
import torch

from daim_torchrl.compare.phylogeny import _layout, descendant_counts, island_tree
from daim_torchrl.lineage import ORIGINS, Lineage


def random_lineage(n: int = 300, seed: int = 0) -> Lineage:
    """Policies of 2 classes; each has a random earlier parent (or none) and a random origin."""
    g = torch.Generator().manual_seed(seed)
    lineage = Lineage()
    for i in range(n):
        uid = lineage.new_uids(1)
        parent = int(torch.randint(-1, i, (1,), generator=g)) if i else -1
        origin = ORIGINS[int(torch.randint(len(ORIGINS), (1,), generator=g))]
        lineage.record(uid, torch.tensor([parent]), class_index=i % 2, generation=i // 10, origin=origin)
    return lineage


def ancestors(parent: dict[int, int], uid: int):
    while parent[uid] >= 0:
        uid = parent[uid]
        yield uid


def test_descendant_counts_and_the_tree_match_slow_walks():
    lineage = random_lineage()
    uid, par = lineage["uid"].tolist(), lineage["parent_uid"].tolist()
    parent = dict(zip(uid, par, strict=True))
    counts = descendant_counts(lineage).tolist()
    expected = [sum(u in ancestors(parent, v) for v in uid) for u in uid]
    assert counts == expected
    origin = [ORIGINS[o] for o in lineage["origin"].tolist()]
    cls = lineage["cls"].tolist()
    for c in (0, 1):
        tree = island_tree(lineage, c)
        chosen = {u for u, o, k in zip(uid, origin, cls, strict=True) if k == c and o in ("island_pg", "island_es")}
        chosen |= {parent[u] for u, o, k in zip(uid, origin, cls, strict=True) if k == c and o == "island_es" and parent[u] >= 0}
        rows = tree["rows"].tolist()
        assert {uid[r] for r in rows} == chosen
        for node, r in enumerate(rows):
            nearest = next((a for a in ancestors(parent, uid[r]) if a in chosen), -1)
            p = int(tree["parent"][node])
            assert (uid[rows[p]] if p >= 0 else -1) == nearest
            assert int(tree["descendants"][node]) == expected[r]


def test_layout_puts_leaves_in_depth_first_order_and_parents_at_their_childrens_mean():
    parent = np.array([-1, 0, 0, 1, 1, -1, 5])
    y = _layout(parent)
    assert y[[3, 4, 2, 6]].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert y[1] == 0.5 and y[0] == (0.5 + 2.0) / 2 and y[5] == 3.0
