"""The main job's frames/s at ``threads=1`` and ``threads=2``, alone and beside one busy single-threaded process.

    python benchmarks/threads.py                     # daim_learners (the recipes' default), CIM c=3, 100 k frames
    python benchmarks/threads.py --frames 60k --method ccea_fixes

Each cell is a fresh process running the method for ``--frames`` (``benchmarks/method_fps.py``'s measure); the
busy neighbour is a second process doing single-threaded float32 matrix products, started before the run and
stopped after it. Prints a markdown table and, per thread count, the worst case over the best case.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

MEASURE = """
import json, sys, torch
sys.path.insert(0, {here!r})
torch.set_num_threads({threads})
from method_fps import measure
from daim_torchrl.compare import METHODS
from daim_torchrl.compare.plan import parse_problem
r = measure({method!r}, METHODS[{method!r}], parse_problem({problem!r}), {frames}, 0)
print(json.dumps(r))
"""

BUSY = "import torch\ntorch.set_num_threads(1)\nx = torch.randn(1024, 1024)\nwhile True:\n    x = torch.tanh(x @ x)\n"


def fps(method: str, problem: str, frames: int, threads: int, busy: bool) -> float:
    neighbour = subprocess.Popen([sys.executable, "-c", BUSY]) if busy else None
    try:
        code = MEASURE.format(here=str(HERE), threads=threads, method=method, problem=problem, frames=frames)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    finally:
        if neighbour is not None:
            neighbour.kill()
            neighbour.wait()
    return json.loads(out.strip().splitlines()[-1])["fps"]


def main() -> None:
    from daim_torchrl.compare.plan import frame_count

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="daim_learners")
    parser.add_argument("--problem", default="cim_c3")
    parser.add_argument("--frames", default="100k")
    args = parser.parse_args()
    frames = frame_count("--frames", args.frames)
    print(f"{args.method}, {args.problem}, {frames:,} frames per cell\n")
    print("| threads | alone (frames/s) | beside one busy process (frames/s) | worst / best |")
    print("|---|---|---|---|")
    cells = {}
    for threads in (1, 2):
        cells[threads] = [fps(args.method, args.problem, frames, threads, busy) for busy in (False, True)]
    best = max(v for pair in cells.values() for v in pair)
    for threads, (alone, busy) in cells.items():
        print(f"| {threads} | {alone:,.0f} | {busy:,.0f} | {min(alone, busy) / best:.2f} |", flush=True)


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
