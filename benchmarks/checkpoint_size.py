"""Size of each part of a DA-IM checkpoint (laptop preset), compact (what ``DAIM.state_dict`` writes) against
TorchRL's / the archives' plain ``state_dict``, after ``--iterations`` DA-IM iterations on 1 CPU thread.

    python benchmarks/checkpoint_size.py                     # 3 iterations (~95 k frames)
    python benchmarks/checkpoint_size.py --iterations 14     # the novelty archives (2000 entries) are full

The replay buffers and the episode store are cyclic: their size stops growing at capacity (the laptop preset
fills R_i within its first iteration), so besides MB the table gives bytes per stored row and the capped size.
The archives stop growing at their capacities (A^N 2000, A^E 500 entries per island); ``mainland`` is the
policy pools and lineage of :class:`daim_torchrl.mainland.Mainland`.
"""

from __future__ import annotations

import argparse
import io
import time

import torch

from daim_torchrl.algorithms.daim import DAIM, DAIMConfig


def megabytes(obj) -> float:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.tell() / 1e6


def plain_state(algo: DAIM) -> dict:
    """``algo.state_dict()`` as it was before the compact forms: TorchRL's buffer states, plain archive states."""
    state = algo.state_dict()
    state["buffers"] = [b.state_dict() for b in algo.buffers]
    state["episodes"] = [s.state_dict() for s in algo.episodes.stores]
    for island, s in zip(algo.islands, state["islands"], strict=True):
        s["elite"], s["novelty"] = island.elite.state_dict(), island.novelty.state_dict()
    return state


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    algo = DAIM(DAIMConfig.daim_paper(seed=args.seed))
    for _ in range(args.iterations):
        metrics = algo.step()
    start = time.perf_counter()
    compact = algo.state_dict()
    megabytes(compact)
    save_s = time.perf_counter() - start
    plain = plain_state(algo)
    frames = metrics["frames"]

    rows = [("mainland", plain["mainland"], compact["mainland"])]
    for part in ("learner", "behavior", "elite", "novelty"):
        rows.append((f"islands: {part} (x3)", [s[part] for s in plain["islands"]], [s[part] for s in compact["islands"]]))
    rows += [("buffers R_i (x3)", plain["buffers"], compact["buffers"]), ("episodes (x3)", plain["episodes"], compact["episodes"])]
    rows.append(("total", plain, compact))
    print(f"laptop preset, {args.iterations} iterations, {frames / 1e6:.3f} M frames; compact state_dict + save {save_s:.1f} s")
    print("| part | plain MB | compact MB | compact MB per M frames |\n|---|---|---|---|")
    for name, before, after in rows:
        b, a = megabytes(before), megabytes(after)
        print(f"| {name} | {b:.1f} | {a:.1f} | {a / frames * 1e6:.1f} |")

    print("\n| cyclic store | rows stored | capacity | plain B/row | compact B/row | capped MB plain -> compact |\n|---|---|---|---|---|---|")
    for name, buffers, before, after in (
        ("buffers R_i (x3)", list(algo.buffers), plain["buffers"], compact["buffers"]),
        ("episodes (x3)", algo.episodes.stores, plain["episodes"], compact["episodes"]),
    ):
        stored = sum(len(b) for b in buffers)
        capacity = sum(b.storage.max_size for b in buffers)
        per_row_after = megabytes(after) * 1e6 / stored
        # TorchRL's plain state holds every preallocated row, filled or not.
        per_row_before = megabytes(before) * 1e6 / capacity
        print(
            f"| {name} | {stored} | {capacity} | {per_row_before:.0f} | {per_row_after:.0f} | "
            f"{per_row_before * capacity / 1e6:.1f} -> {per_row_after * capacity / 1e6:.1f} |"
        )
    print("\narchive entries (elite, novelty):", [(len(i.elite), len(i.novelty)) for i in algo.islands])


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
