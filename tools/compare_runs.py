"""Plot best (or mean) phi against frames for several runs on one figure, from their ``metrics.csv``.

    python tools/compare_runs.py runs/daim_cim/seed0 runs/ccea_cim/seed0 --out docs/img/cim_c3.png
    python tools/compare_runs.py runs/daim_cim/seed0 --metric mainland/mean_phi --title "CIM c=3"

Each run directory is what a recipe writes (``<out_dir>/<name>/seed<seed>/``). Also prints a table of the
metric's running maximum at a few frame counts.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from daim_torchrl.logging import METRICS_CSV, read_metrics


def read(run: Path, metric: str) -> list[tuple[float, float]]:
    path = run / METRICS_CSV
    if not path.is_file():
        raise FileNotFoundError(f"no {path} (is {run} a run directory, <out_dir>/<name>/seed<seed>?)")
    return [(r["frames"], r[metric]) for r in read_metrics(path) if metric in r]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--metric", default="mainland/best_phi")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--title", default="")
    parser.add_argument("--at", type=float, nargs="+", default=[2.5e5, 5e5, 1e6, 2e6, 3e6, 6e6])
    args = parser.parse_args(argv)
    series = {f"{run.parent.name}/{run.name}": read(run, args.metric) for run in args.runs}
    print(f"running max of {args.metric} at frames:")
    print(f"{'run':<24} | " + " | ".join(f"{a:>9,.0f}" for a in args.at))
    for name, pts in series.items():
        cells = []
        for a in args.at:
            seen = [v for f, v in pts if f <= a]
            cells.append(f"{max(seen):9.3f}" if seen and pts[-1][0] >= a else f"{'':>9}")
        print(f"{name:<24} | " + " | ".join(cells))
    if args.out is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 3.8))
        for name, pts in series.items():
            ax.plot([p[0] for p in pts], [p[1] for p in pts], label=name, alpha=0.35, linewidth=0.8)
            best, run_max = [], 0.0
            for _, v in pts:
                run_max = max(run_max, v)
                best.append(run_max)
            ax.plot([p[0] for p in pts], best, color=ax.lines[-1].get_color(), label=f"{name} (running max)")
        ax.set_xlabel("frames (team-environment steps)")
        ax.set_ylabel(args.metric.split("/")[-1])
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title(args.title, fontsize=9)
        fig.tight_layout()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.out, dpi=110)
        print(f"figure written to {args.out}")


if __name__ == "__main__":
    main()
