"""One markdown table of best phi (running max) at given frame counts, from several compare.py outputs.

    python tools/ablation_table.py runs/screen1m runs/ablation1m runs/explore2 --at 1M --at 3M
    python tools/ablation_table.py runs/ablation1m --mechanisms --methods explore

``--mechanisms``: instead, one row per run with the mean over its last 10 iterations of each class's theta^pg
r_d in its evaluation episodes (``island/<class>/product_rd_pg``) and fire rate on within-reach states
(``diag/fire/<class>/pg``), and the most elite policies descending from island products
(``diag/migration/<class>/from_island``, max over the run).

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

from daim_torchrl.compare import frame_count, milestone_label, step_value, t_interval
from daim_torchrl.config import ConfigError


def frames_arg(text: str) -> int:
    """``--at``: a frame count as compare.py reads one (``1M``, ``500k``, ``3000000``)."""
    try:
        value = frame_count("--at", text)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(str(err)) from err
    if not isinstance(value, int):
        raise argparse.ArgumentTypeError(f"expected a frame count such as 1M or 500k, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", type=Path, nargs="+", help="compare.py output directories (runs/<name>)")
    parser.add_argument("--at", type=frames_arg, action="append", help="frame count, e.g. 1M")
    parser.add_argument("--mechanisms", action="store_true", help="per-run mechanism metrics instead")
    parser.add_argument("--methods", nargs="*", default=None, help="only these methods (--mechanisms)")
    args = parser.parse_args(argv)
    if args.mechanisms:
        mechanisms(args.dirs, args.methods)
        return
    if not args.at:
        parser.error("--at is required (or --mechanisms)")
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


def _last(rows: list[dict], key: str) -> str:
    """Mean of ``key`` over the last 10 rows that hold it, or "-"."""
    values = [float(r[key]) for r in rows[-10:] if r.get(key) not in (None, "")]
    return f"{sum(values) / len(values):.2f}" if values else "-"


def mechanisms(dirs: list[Path], methods: list[str] | None) -> None:
    print("| compare | method | problem | seed | per class: theta^pg r_d / fire rate / most elite policies from islands |")
    print("|---|---|---|---|---|")
    for d in dirs:
        for metrics in sorted(d.glob("runs/*/*/seed*/metrics.csv")):
            method, problem, seed = metrics.parts[-4], metrics.parts[-3], metrics.parts[-2]
            if methods and method not in methods:
                continue
            with open(metrics, newline="") as f:
                rows = [r for r in csv.DictReader(f) if r["kind"] == "iteration"]
            names = [k.split("/")[1] for k in rows[0] if k.startswith("island/") and k.endswith("/product_rd_pg")] if rows else []
            cells = []
            for c in names:
                most = max((float(r[f"diag/migration/{c}/from_island"]) for r in rows if r.get(f"diag/migration/{c}/from_island")), default=0.0)
                cells.append(f"{c} {_last(rows, f'island/{c}/product_rd_pg')} / {_last(rows, f'diag/fire/{c}/pg')} / {most:.0f}")
            print(f"| {d.name} | {method} | {problem} | {seed} | " + "; ".join(cells) + " |")


if __name__ == "__main__":
    main()
