"""Table 1 and Figures 5-6 from the finished runs of several compare.py batches at once.

    python tools/diversity_table.py runs/b26h_cim_c3 runs/b26h_shaped_cim_c3 \
        --methods daim,merl_shaped,im_shaped,mrl_shaped --problems cim_c3 --seeds 10-14 --budget 3M --out runs/b26_div

A comparison's Table 1 pools, per problem and seed, the states of every method's elite teams
(:func:`daim_torchrl.compare.diversity.write_diversity`), so the methods of one table must be read together; when
they ran in different batches (the head-to-head first, the baselines later), this reads their run directories
(``<dir>/runs/<method>/<problem>/seed<k>/``, each finished at ``--budget``: compare.py's own test,
:func:`daim_torchrl.compare.running.run_state`) with the package on the path, which must read the runs' configs and
checkpoints (runs of an older commit: ``tools/table1_at.sh <commit> ...`` runs this script with that commit's
package and this checkout's ``compare/diversity.py``), and writes ``<out>/eav.md``, ``<out>/eav.csv`` (the values, to keep
in ``docs/data/``), ``behavior_<problem>.png`` and ``phylogeny_<problem>.png``. A method must be in one directory
only; a run that is not finished is named and left out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

from daim_torchrl.compare.diversity import write_diversity
from daim_torchrl.compare.plan import parse_problem
from daim_torchrl.compare.running import run_state
from daim_torchrl.config import ConfigError, parse_frames


def parse_seeds(text: str) -> list[int]:
    """``--seeds``: ``10-14`` or ``10,11,12`` (parsed here, not by ``compare.plan``, so that this script also runs
    with an older commit's package: ``tools/table1_at.sh``)."""
    out: list[int] = []
    for item in text.split(","):
        lo, dash, hi = item.strip().partition("-")
        if not lo.isdigit() or (dash and not hi.isdigit()) or (dash and int(hi) < int(lo)):
            raise argparse.ArgumentTypeError(f"expected seeds such as 10-14 or 10,11,12, got {text!r}")
        out.extend(range(int(lo), int(hi if dash else lo) + 1))
    return out


def find_runs(dirs: list[Path], methods: list[str], problems: list, seeds: list[int], budget: int):
    """(finished runs as ``SimpleNamespace(method, problem, seed, run_dir)``, titles of the runs not finished).

    Raises:
        SystemExit: a method in no directory, or in two.
    """
    finished, missing = [], []
    for method in methods:
        homes = [d for d in dirs if (d / "runs" / method).is_dir()]
        if len(homes) != 1:
            where = ", ".join(map(str, homes)) or "none of the directories"
            raise SystemExit(f"diversity_table: method {method!r} must be in exactly one directory, found in {where}")
        for problem in problems:
            for seed in seeds:
                run_dir = homes[0] / "runs" / method / problem.label / f"seed{seed}"
                state, _ = run_state(run_dir, budget, stop_phi=1.0)
                spec = SimpleNamespace(method=method, problem=problem, seed=seed, run_dir=run_dir)
                (finished if state == "finished" else missing).append(spec)
    return finished, [f"{s.method} {s.problem.label} seed{s.seed}" for s in missing]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", type=Path, nargs="+", help="compare.py output directories (<out_dir>/<name>)")
    parser.add_argument("--methods", required=True, help="comma-separated methods, in the table's order")
    parser.add_argument("--problems", required=True, help="comma-separated <problem>_c<coupling> (cim_c3,cm_c3)")
    parser.add_argument("--seeds", type=parse_seeds, required=True, help="10-14 or 10,11,12")
    parser.add_argument("--budget", default="3M", help="frames a finished run reached (default 3M)")
    parser.add_argument("--out", type=Path, required=True, help="directory for eav.md, eav.csv and the figures")
    parser.add_argument("--episodes", type=int, default=4, help="episodes per elite team (default 4, as compare.py)")
    args = parser.parse_args(argv)
    try:
        budget = parse_frames("--budget", args.budget)
    except ConfigError:  # a fraction of a frame
        budget = None
    if budget is None or budget < 1:
        print(f"error: --budget: expected a frame count such as 3M or 500k, got {args.budget!r}", file=sys.stderr)
        return 2
    problems = [parse_problem(p) for p in args.problems.split(",")]
    methods = [m for m in args.methods.split(",") if m]
    finished, missing = find_runs(args.dirs, methods, problems, args.seeds, budget)
    if missing:
        print(f"not finished, left out: {', '.join(missing)}", file=sys.stderr)
    if not finished:
        print("diversity_table: no finished run", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    plan = SimpleNamespace(root=args.out, problems=problems,
                           settings=SimpleNamespace(seeds=args.seeds, name=args.out.name))
    written = write_diversity(plan, finished, episodes=args.episodes)
    print(f"{len(finished)} runs; {', '.join(p.name for p in written)} in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
