"""How far DA-IM's team composition mu moved from uniform in finished runs (``alignment/mu/<class>`` per iteration).

    python tools/alignment_drift.py runs/b26_cim_c3 runs/b26_cm_c3 runs/b26_cim_c6 --method daim --out docs/data/b26_alignment_drift.csv

Reads ``<dir>/runs/<method>/<problem>/seed<k>/metrics.csv`` of each compare.py batch and writes one row per run:
problem, seed, iterations, each class's mu at the end, the largest |mu_c - 1/I| over the run, and the range of the
iteration credits f (``alignment/f/<class>``).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from diag_at import SEED_DIR, write_rows


def drift(metrics_csv: Path) -> dict:
    """One run's row (see the module)."""
    with metrics_csv.open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["kind"] == "iteration"]
    mus = [k for k in rows[0] if k.startswith("alignment/mu/")]
    fs = [k for k in rows[0] if k.startswith("alignment/f/")]
    uniform = 1.0 / len(mus)
    credits = [float(r[k]) for r in rows for k in fs]
    return {"iterations": len(rows),
            **{f"mu_end/{k.rsplit('/', 1)[1]}": round(float(rows[-1][k]), 4) for k in mus},
            "max_mu_drift": round(max(abs(float(r[k]) - uniform) for r in rows for k in mus), 4),
            "f_min": min(credits), "f_max": max(credits)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", type=Path, nargs="+", help="compare.py output directories")
    parser.add_argument("--method", default="daim")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    out = []
    for directory in args.dirs:
        for run in sorted((directory / "runs" / args.method).glob("*/seed*/metrics.csv")):
            match = SEED_DIR.fullmatch(run.parent.name)  # not seed0.failed1/ (a run moved aside)
            if match is not None:
                out.append({"problem": run.parent.parent.name, "seed": int(match[1]), **drift(run)})
    if not out:
        print("alignment_drift: no run found", file=sys.stderr)
        return 1
    write_rows(args.out, out)
    print(f"{len(out)} runs -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
