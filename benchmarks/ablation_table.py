"""One markdown table of best phi (running max) at given frame counts, from several compare.py outputs.

    python benchmarks/ablation_table.py runs/screen1m runs/ablation1m runs/explore2 --at 1M --at 3M

Reads each directory's ``summary.csv`` (``recipes/compare.py``); a row per (compare, method, problem, coupling):
the seeds, the mean and 95% t-interval half-width over seeds of best phi's running max at each ``--at`` (a seed's
step curve read at that frame count; a seed whose run ended before it is left out), and each seed's value.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

from daim_torchrl.compare import milestone_label, step_value, t_interval


def frames_arg(text: str) -> int:
    text = text.strip().lower().replace("_", "")
    scale = {"k": 1_000, "m": 1_000_000}.get(text[-1], 1)
    return int(float(text.rstrip("km")) * scale)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", type=Path, nargs="+", help="compare.py output directories (runs/<name>)")
    parser.add_argument("--at", type=frames_arg, action="append", required=True, help="frame count, e.g. 1M")
    args = parser.parse_args(argv)
    print("| compare | method | problem | c | seeds | " + " | ".join(milestone_label(a) for a in args.at) + " | per seed (last column) |")
    print("|---" * (6 + len(args.at)) + "|")
    for d in args.dirs:
        curves: dict[tuple, dict[int, list]] = defaultdict(lambda: defaultdict(list))
        with open(d / "summary.csv", newline="") as f:
            for row in csv.DictReader(f):
                key = (row["method"], row["problem"], int(row["coupling"]))
                curves[key][int(row["seed"])].append((int(row["frames"]), float(row["best_phi_so_far"])))
        for (method, problem, c), seeds in sorted(curves.items()):
            cells, last = [], []
            for at in args.at:
                values = []
                for points in seeds.values():
                    frames, phi = np.array([p[0] for p in points]), np.array([p[1] for p in points])
                    if frames.max() >= at * 0.99:  # a run ends within one generation of its budget
                        values.append(float(step_value(frames, phi, np.array([min(at, frames.max())]))[0]))
                mean, half = t_interval(values) if values else (float("nan"), float("nan"))
                cells.append("" if not values else f"{mean:.3f} ± {half:.3f}" + ("" if len(values) == len(seeds) else f" (n={len(values)})"))
                last = values
            print(f"| {d.name} | {method} | {problem.upper()} | {c} | {len(seeds)} | " + " | ".join(cells) + " | " + ", ".join(f"{v:.3f}" for v in last) + " |")


if __name__ == "__main__":
    main()
