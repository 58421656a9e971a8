"""Figure 5: the phylogenetic tree of one island's diversity search, from a DA-IM run's :class:`Lineage`.

The tree's nodes are the island's products of one class (theta^pg and theta^n, Algorithm 4 lines 5-7) and the
policies its ES started from (the elites drawn at line 3, mainland or island policies); each node hangs from its
nearest ancestor in that set (chains of mainland mutations in between are contracted). A node's size is the number
of its descendants in the whole lineage (mainland mutations included); its color the fitness Phi the island's
archives hold for it (the team fitness it was archived with), gray where neither archive holds it any longer. The
x axis is the mainland generation the policy was created at; y is the leaves' order of a depth-first walk.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from daim_torchrl.lineage import ORIGINS, Lineage


def descendant_counts(lineage: Lineage) -> torch.Tensor:
    """(n,) number of descendants of every lineage row (children, grandchildren, ...), by walking every row's
    ancestors one generation of pointers at a time (a parent always has a smaller uid than its child)."""
    uid, parent = lineage["uid"], lineage["parent_uid"]
    row_of = torch.full((int(uid.max()) + 1 if uid.numel() else 0,), -1, dtype=torch.long, device=uid.device)
    row_of[uid] = torch.arange(uid.numel(), device=uid.device)
    counts = torch.zeros(uid.numel(), dtype=torch.long, device=uid.device)
    ptr = _row(row_of, parent)
    while bool((ptr >= 0).any()):
        alive = ptr >= 0
        counts.index_add_(0, ptr[alive], torch.ones(int(alive.sum()), dtype=torch.long, device=uid.device))
        ptr = torch.where(alive, _row(row_of, parent[ptr.clamp_min(0)]), ptr)
    return counts


def _row(row_of: torch.Tensor, uids: torch.Tensor) -> torch.Tensor:
    """Rows of ``uids`` (-1 for -1 or a uid without a row)."""
    ok = (uids >= 0) & (uids < row_of.numel())
    return torch.where(ok, row_of[uids.clamp(0, max(row_of.numel() - 1, 0))], torch.full_like(uids, -1))


def island_tree(lineage: Lineage, class_index: int) -> dict[str, torch.Tensor]:
    """The Figure 5 tree of class ``class_index``: ``rows`` (m,) lineage rows of its nodes, ``parent`` (m,) index of each
    node's nearest ancestor node (-1 for a root) and ``descendants`` (m,) (:func:`descendant_counts`)."""
    uid, parent_uid, origin = lineage["uid"], lineage["parent_uid"], lineage["origin"]
    row_of = torch.full((int(uid.max()) + 1 if uid.numel() else 0,), -1, dtype=torch.long, device=uid.device)
    row_of[uid] = torch.arange(uid.numel(), device=uid.device)
    products = (lineage["cls"] == class_index) & torch.isin(origin, torch.tensor([ORIGINS.index("island_pg"),
                                                                          ORIGINS.index("island_es")]))
    es = products & (origin == ORIGINS.index("island_es"))
    starts = _row(row_of, parent_uid[es])
    chosen = products.clone()
    chosen[starts[starts >= 0]] = True
    rows = chosen.nonzero().squeeze(1)
    node_of = torch.full((uid.numel(),), -1, dtype=torch.long, device=uid.device)
    node_of[rows] = torch.arange(rows.numel(), device=uid.device)
    ptr = _row(row_of, parent_uid[rows])  # walk up until a chosen row or the root
    while True:
        pending = (ptr >= 0) & (node_of[ptr.clamp_min(0)] < 0)
        if not bool(pending.any()):
            break
        ptr = torch.where(pending, _row(row_of, parent_uid[ptr.clamp_min(0)]), ptr)
    parent = torch.where(ptr >= 0, node_of[ptr.clamp_min(0)], torch.full_like(ptr, -1))
    return {"rows": rows, "parent": parent, "descendants": descendant_counts(lineage)[rows]}


def _layout(parent: np.ndarray) -> np.ndarray:
    """y of every node: leaves numbered in depth-first order, a parent at the mean of its children."""
    children: dict[int, list[int]] = {}
    for node, p in enumerate(parent.tolist()):
        children.setdefault(p, []).append(node)
    y = np.zeros(len(parent))
    leaf = 0
    stack = [(node, False) for node in reversed(children.get(-1, []))]
    while stack:  # iterative post-order walk (deep trees)
        node, done = stack.pop()
        kids = children.get(node, [])
        if not kids:
            y[node], leaf = leaf, leaf + 1
        elif done:
            y[node] = y[kids].mean()
        else:
            stack.append((node, True))
            stack.extend((k, False) for k in reversed(kids))
    return y


def plot_phylogeny(algorithm, class_index: int, path: Path, *, title: str) -> Path | None:
    """Figure 5 for island ``class_index`` of a DA-IM ``algorithm`` (its ``lineage`` and ``islands``); None without
    island products."""
    lineage = algorithm.lineage
    tree = island_tree(lineage, class_index)
    rows = tree["rows"]
    if rows.numel() == 0:
        return None
    island = algorithm.islands[class_index]
    uids = lineage["uid"][rows]
    phi = torch.full((rows.numel(),), float("nan"))
    for archive in (island.novelty, island.elite):
        slots = archive.slots_of(uids)
        held = slots >= 0
        phi[held.cpu()] = archive.phi[slots[held]].float().cpu()
    x = lineage["generation"][rows].cpu().numpy()
    parent = tree["parent"].cpu().numpy()
    y = _layout(parent)
    size = 6 + 60 * np.sqrt(tree["descendants"].cpu().numpy() / max(1, int(tree["descendants"].max())))
    from matplotlib.collections import LineCollection

    from daim_torchrl.plots import _pyplot, _save

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    linked = parent >= 0
    segments = np.stack([np.stack([x[parent[linked]], y[parent[linked]]], 1), np.stack([x[linked], y[linked]], 1)], 1)
    ax.add_collection(LineCollection(segments, colors="0.75", linewidths=0.6, zorder=1))
    known = ~torch.isnan(phi).numpy()
    ax.scatter(x[~known], y[~known], s=size[~known], c="0.8", zorder=2, label="not archived")
    sc = ax.scatter(x[known], y[known], s=size[known], c=phi.numpy()[known], cmap="viridis", vmin=0.0, vmax=1.0,
                    zorder=3, alpha=0.85)
    fig.colorbar(sc, ax=ax, label="Phi (archived team fitness)")
    ax.set_xlabel("mainland generation")
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    return _save(fig, path)


__all__ = ["descendant_counts", "island_tree", "plot_phylogeny"]
