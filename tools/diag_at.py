"""Diagnostics of finished runs at one frame count: the last ``iteration`` row at or below it, per run.

    python tools/diag_at.py runs/b26_abl1M_cm_c3 runs/b26_cm_c3 --methods daim,daim_no_fire --frames 1M --seeds 10-12 \
        --keys 'diag/fire/*/pg' 'diag/reach/*/share' 'diag/best_team/*/transitions' --out docs/data/b26_fire_mechanism.csv

Reads ``<dir>/runs/<method>/<problem>/seed<k>/metrics.csv`` of each compare.py batch (not ``seed<k>.failed<n>/``).
``--keys`` are shell-style patterns over the metric names (``docs/metrics_reference.md`` says what each one
measures). Writes one CSV row per run (method, problem, seed, the row's frames, every matching key) and prints the
mean of each key per method and problem as a markdown table, with the range of the rows' frames (a run that ended
before ``--frames`` gives its last row).
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import re
import sys
from collections import defaultdict
from pathlib import Path

from daim_torchrl.compare.plan import parse_seeds
from daim_torchrl.config import ConfigError, parse_frames

SEED_DIR = re.compile(r"seed(\d+)")


def row_at(metrics_csv: Path, frames: int, patterns: list[str]) -> dict | None:
    """The run's last ``iteration`` row with frames <= ``frames``, cut to the keys matching ``patterns`` (those
    with a value); None when no iteration row is that early."""
    with metrics_csv.open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["kind"] == "iteration" and int(r["frames"]) <= frames]
    if not rows:
        return None
    last = rows[-1]
    keys = sorted(k for k in last if last[k] != "" and any(fnmatch.fnmatchcase(k, p) for p in patterns))
    return {"frames": int(last["frames"]), **{k: float(last[k]) for k in keys}}


def collect(dirs: list[Path], methods: list[str], frames: int, patterns: list[str],
            seeds: list[int] | None = None) -> list[dict]:
    """One dict per run of ``methods`` in the batches ``dirs`` (see :func:`row_at`), of ``seeds`` only if given."""
    out = []
    for directory in dirs:
        for method in methods:
            for run in sorted((directory / "runs" / method).glob("*/seed*/metrics.csv")):
                match = SEED_DIR.fullmatch(run.parent.name)  # not seed0.failed1/ (a run moved aside)
                if match is None or (seeds is not None and int(match[1]) not in seeds):
                    continue
                found = row_at(run, frames, patterns)
                if found is not None:
                    out.append({"method": method, "problem": run.parent.parent.name, "seed": int(match[1]), **found})
    return out


def means_table(rows: list[dict]) -> str:
    """A markdown table: one line per (problem, method), the number of runs and the mean of every key."""
    keys = list(dict.fromkeys(k for r in rows for k in r if k not in ("method", "problem", "seed", "frames")))
    groups: dict = defaultdict(list)
    for r in rows:
        groups[r["problem"], r["method"]].append(r)
    lines = ["| problem | method | runs | frames of the rows | " + " | ".join(f"`{k}`" for k in keys) + " |",
             "|---|---|---|---|" + "---|" * len(keys)]
    for (problem, method), runs in sorted(groups.items()):
        cells = []
        for k in keys:
            values = [r[k] for r in runs if k in r]
            cells.append(f"{sum(values) / len(values):.3f}" if values else "")
        span = f"{min(r['frames'] for r in runs):,}-{max(r['frames'] for r in runs):,}"
        lines.append(f"| {problem} | `{method}` | {len(runs)} | {span} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_rows(path: Path, rows: list[dict]) -> None:
    """``rows`` as a CSV, the columns in the order they first appear (a missing value left empty)."""
    names = list(dict.fromkeys(k for row in rows for k in row))
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=names, restval="")
        writer.writeheader()
        writer.writerows(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", type=Path, nargs="+", help="compare.py output directories")
    parser.add_argument("--methods", required=True, help="comma-separated method names")
    parser.add_argument("--frames", required=True, help="a frame count: 1M, 500k, 3000000")
    parser.add_argument("--keys", nargs="+", required=True, help="metric name patterns (fnmatch)")
    parser.add_argument("--seeds", type=parse_seeds, default=None, help="only these seeds (10-12 or 10,11,12)")
    parser.add_argument("--out", type=Path, help="the CSV to write (default: print the table only)")
    args = parser.parse_args(argv)
    try:
        frames = parse_frames("--frames", args.frames)
    except ConfigError as err:
        parser.error(str(err))
    if frames is None:
        parser.error(f"--frames: expected a frame count such as 1M or 500k, got {args.frames!r}")
    rows = collect(args.dirs, [m for m in args.methods.split(",") if m], frames, args.keys, args.seeds)
    if not rows:
        print("diag_at: no run with an iteration row at or below that frame count", file=sys.stderr)
        return 1
    if args.out is not None:
        write_rows(args.out, rows)
        print(f"{len(rows)} runs -> {args.out}")
    print(means_table(rows), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
