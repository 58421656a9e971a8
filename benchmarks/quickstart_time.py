"""Wall time of the README's main job, ``python recipes/daim_cim.py``, and the frames/s it ran at.

    python benchmarks/quickstart_time.py                      # the whole job (3 M frames, as the README runs it)
    python benchmarks/quickstart_time.py --max-frames 300000  # a tenth, projected to 3 M at the same frames/s

Runs the recipe in a subprocess into a temporary ``out_dir`` and reads ``metrics.csv`` back. The README states
its time as a range over such runs (this machine's speed swings 2-3x): docs/performance.md lists them.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from daim_torchrl.logging import METRICS_CSV, read_metrics

ROOT = Path(__file__).resolve().parents[1]
README_FRAMES = 3_000_000


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--max-frames", type=int, default=README_FRAMES)
    parser.add_argument("--recipe", default="daim_cim")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, str(ROOT / "recipes" / f"{args.recipe}.py"), f"out_dir={out}", f"max_frames={args.max_frames}",
               "progress=false"]
        start = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=out)
        wall = time.perf_counter() - start
        rows = read_metrics(Path(out) / args.recipe / "seed0" / METRICS_CSV)
    frames = int(rows[-1]["frames"])
    best = max(r["mainland/best_phi_so_far"] for r in rows if "mainland/best_phi_so_far" in r)
    rate = frames / wall
    print(f"| recipe | frames | wall | frames/s | best phi | projected to {README_FRAMES:,} frames |")
    print("|---|---|---|---|---|---|")
    print(f"| {args.recipe} | {frames:,} | {wall / 60:.1f} min | {rate:,.0f} | {best:.3f} | {README_FRAMES / rate / 60:.1f} min |")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
