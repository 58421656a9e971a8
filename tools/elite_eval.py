"""Score the final elite teams of saved comparisons on fresh episodes, and table them with rliable's statistics.

    python tools/elite_eval.py runs/b25_before runs/b25_after --episodes 64
    python tools/elite_eval.py docs/data/b25_before docs/data/b25_after --table-only   # from saved CSVs

For every finished run of each comparison directory (its ``ends.csv``; the run directories under ``runs/``), the
run is rebuilt from its checkpoint (``algorithms.load_run``) and each final elite team plays ``--episodes`` fresh
episodes (``daim_torchrl.evaluation.evaluate_elites``: its own env and seed, the run's map). Writes
``elite_eval.csv`` (method, problem, coupling, seed, rank, eval_phi) into each directory, then prints per source,
method and problem the IQM and mean over seeds, with stratified bootstrap 95% intervals, of: best phi (the
running max of single episodes, from ``summary.csv``), the champion's fresh phi (the elite the run ranks first),
the best elite's fresh phi (selected on these episodes: optimistic) and the elites' mean; then the probability
that the second source's champion beats the first's, per method and problem.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from daim_torchrl.algorithms import load_run
from daim_torchrl.compare.merge import _open_csv
from daim_torchrl.compare.results import SUMMARY_COLUMNS
from daim_torchrl.compare.stats import iqm_and_mean, probability_of_improvement
from daim_torchrl.evaluation import evaluate_elites

COLUMNS = ["method", "problem", "coupling", "seed", "rank", "eval_phi"]


def run_dirs(directory: Path) -> list[tuple[str, str, int, int, Path]]:
    """(method, problem, coupling, seed, run dir) of every finished run listed in ``ends.csv``."""
    out = []
    with (directory / "ends.csv").open(newline="") as fh:
        for row in csv.DictReader(fh):
            method, problem, coupling, seed = row["method"], row["problem"], int(row["coupling"]), int(row["seed"])
            out.append((method, problem, coupling, seed,
                        directory / "runs" / method / f"{problem}_c{coupling}" / f"seed{seed}"))
    return out


def evaluate_directory(directory: Path, episodes: int) -> Path:
    rows = []
    for method, problem, coupling, seed, run_dir in run_dirs(directory):
        phi = evaluate_elites(load_run(run_dir), episodes=episodes)
        rows += [{"method": method, "problem": problem, "coupling": coupling, "seed": seed, "rank": k,
                  "eval_phi": f"{float(v):.6f}"} for k, v in enumerate(phi)]
        print(f"{directory.name} {method} {problem}_c{coupling} seed{seed}: elites {[round(float(v), 3) for v in phi]}",
              file=sys.stderr, flush=True)
    path = directory / "elite_eval.csv"
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return path


def read_scores(directory: Path) -> dict[tuple[str, str], dict[str, dict[int, float]]]:
    """(method, problem label) -> score name -> seed -> value."""
    out: dict = defaultdict(lambda: defaultdict(dict))
    elites: dict = defaultdict(list)
    with (directory / "elite_eval.csv").open(newline="") as fh:
        for row in csv.DictReader(fh):
            key = (row["method"], f"{row['problem']}_c{row['coupling']}")
            elites[key, int(row["seed"])].append((int(row["rank"]), float(row["eval_phi"])))
    for (key, seed), values in elites.items():
        values.sort()
        out[key]["champion"][seed] = values[0][1]
        out[key]["best_elite"][seed] = max(v for _, v in values)
        out[key]["elite_mean"][seed] = float(np.mean([v for _, v in values]))
    for row in _open_csv(directory, "summary.csv", SUMMARY_COLUMNS) or []:  # summary.csv or summary.csv.gz
        key = (row["method"], f"{row['problem']}_c{row['coupling']}")
        if key in out:
            seed = int(row["seed"])
            out[key]["best_phi"][seed] = max(out[key]["best_phi"].get(seed, 0.0), float(row["best_phi_so_far"]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directories", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--table-only", action="store_true", help="read elite_eval.csv, evaluate nothing")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if not args.table_only:
        for directory in args.directories:
            evaluate_directory(directory, args.episodes)
    scores = {d.name: read_scores(d) for d in args.directories}
    names = ("best_phi", "champion", "best_elite", "elite_mean")
    print(f"IQM and mean over seeds, stratified bootstrap 95% intervals; fresh phi over {args.episodes} episodes per "
          "elite team\n")
    print("| source | method | problem | seeds | " + " | ".join(f"{n} IQM | {n} mean" for n in names) + " |")
    print("|---|---|---|---|" + "---|---|" * len(names))
    for source, by_key in scores.items():
        for (method, problem), values in sorted(by_key.items()):
            seeds = sorted(values["champion"])
            est = iqm_and_mean({n: np.array([values[n][s] for s in seeds]) for n in names})
            cells = " | ".join(f"{est[n]['iqm']} | {est[n]['mean']}" for n in names)
            print(f"| {source} | {method} | {problem} | {len(seeds)} | {cells} |")
    if len(scores) == 2:
        (first, a), (second, b) = scores.items()
        print(f"\nP({second}'s champion > {first}'s), per method and problem (seeds as independent runs):\n")
        print("| method | problem | P(improvement) [95%] |\n|---|---|---|")
        for key in sorted(set(a) & set(b)):
            x = np.array(list(b[key]["champion"].values()))
            y = np.array(list(a[key]["champion"].values()))
            print(f"| {key[0]} | {key[1]} | {probability_of_improvement(x, y)} |")


if __name__ == "__main__":
    main()
