"""How much a better pick among a run's elite teams could add to its champion's score, from saved batches.

    python tools/champion_gap.py docs/data/b26h_cim_c3 docs/data/b26h_cim_c6 docs/data/b26h_cm_c3 --frames 3M

Every evaluation (``evaluation.ChampionEval``) scores all of a run's elite teams on the same fresh episodes and
logs the champion's mean (``eval_phi``: the first elite by the run's own ranking, the team it would ship), the
elites' mean (``elite_mean``) and the best elite's (``elite_best``). The best elite is picked on the evaluation
episodes themselves, so its score is an optimistic bound: what re-ranking the elites on fresh episodes could add
to the champion, at most, without changing what the run learns. Per method and problem, at ``--frames`` (each
run's first evaluation at or past it; a run stopped by ``stop_solved`` holds its last): the IQM of each column
over seeds with its stratified bootstrap 95% interval, and the largest and mean per-seed gap ``elite_best -
eval_phi``. One markdown table on stdout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from merge_comparisons import frames_arg  # tools/, the script's own directory

from daim_torchrl.compare.evals import value_at
from daim_torchrl.compare.merge import read_evals_of
from daim_torchrl.compare.stats import iqm_and_mean

COLUMNS = ("eval_phi", "elite_mean", "elite_best")


def values(directories: list[Path], frames: int, methods: list[str] | None = None) -> dict:
    """(method, problem, coupling) -> column -> {seed: value at ``frames``}, for the runs with all three columns
    at ``frames``."""
    by_column = {}
    for column in COLUMNS:
        evals, ends = read_evals_of(directories, column)
        by_column[column] = {run: value_at(runs, frames, end=ends.get(run)) for run, runs in evals.items()}
    out: dict = {}
    for run in sorted(by_column["eval_phi"]):
        method, problem, coupling, seed = run
        row = [by_column[c].get(run) for c in COLUMNS]
        if (methods is not None and method not in methods) or any(v is None for v in row):
            continue
        for column, value in zip(COLUMNS, row, strict=True):
            out.setdefault((method, problem, coupling), {c: {} for c in COLUMNS})[column][seed] = value
    return out


def table(found: dict) -> str:
    """The markdown table of :func:`values`."""
    lines = ["| method | problem | seeds | champion (`eval_phi`) IQM | elites' mean IQM | best elite IQM | "
             "largest gap | mean gap |", "|---|---|---|---|---|---|---|---|"]
    for (method, problem, coupling), cols in found.items():
        arrays = {c: np.array([cols[c][s] for s in sorted(cols[c])]) for c in COLUMNS}
        stats = iqm_and_mean(arrays)
        gap = arrays["elite_best"] - arrays["eval_phi"]
        cells = [str(stats[c]["iqm"]) for c in COLUMNS]
        lines.append(f"| `{method}` | {problem} c={coupling} | {len(gap)} | " + " | ".join(cells)
                     + f" | {gap.max():.3f} | {gap.mean():.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", type=Path, nargs="+", help="saved compare.py batches (docs/data/<batch>)")
    parser.add_argument("--frames", type=frames_arg, default=3_000_000,
                        help="the frame count to read each run at (default 3M)")
    parser.add_argument("--methods", default=None, help="comma-separated methods (default: every one)")
    args = parser.parse_args(argv)
    methods = args.methods.split(",") if args.methods else None
    found = values(args.dirs, args.frames, methods)
    if not found:
        where = ", ".join(map(str, args.dirs))
        print(f"error: no run of {where} has an evaluation at {args.frames:,} frames", file=sys.stderr)
        return 1
    print(table(found))
    return 0


if __name__ == "__main__":
    sys.exit(main())
