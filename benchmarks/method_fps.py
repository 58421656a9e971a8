"""Frames per second with learning, per compare method: each method of ``daim_torchrl.compare.METHODS`` (or the
ones named) runs one problem at threads=1 for a frame budget, in this process, one after the other.

    python benchmarks/method_fps.py                                   # every registered method, CIM c=3, 150 k frames
    python benchmarks/method_fps.py --methods merl,daim_fixes --frames 300k --problem cm_c3
    python benchmarks/method_fps.py --variant mlB:merl:grad_steps_per_frame=0.03

Every env step of every rollout counts as a frame (mainland, islands, learners). The first iteration's one-off
costs (allocations, the behavior space's first fit) are inside the budget; the machine's speed swings 2-3x
within minutes, so compare methods measured in the same run. Prints a markdown table (docs/performance.md).
"""

from __future__ import annotations

import argparse
import time

import torch

from daim_torchrl.algorithms import ALGORITHMS, run
from daim_torchrl.compare import METHODS
from daim_torchrl.compare.plan import frame_count, parse_problem, parse_variant
from daim_torchrl.config import merge
from daim_torchrl.recipe import parse


def measure(name: str, method, problem, frames: int, seed: int) -> dict:
    data = merge(method.overrides, {"env": {"name": problem.env_name, "coupling": problem.coupling}, "seed": seed})
    _, config, _ = parse(method.algorithm, data)
    algo_cls, _ = ALGORITHMS[method.algorithm]
    start = time.perf_counter()
    algo = algo_cls(config)
    built = time.perf_counter()
    run(algo, max_frames=frames, progress=False)
    done = time.perf_counter()
    return {"method": name, "algorithm": method.algorithm, "frames": algo.frames, "iterations": algo.iteration,
            "seconds": done - built, "build": built - start, "fps": algo.frames / (done - built),
            "best_phi": algo.best_phi}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated registered methods")
    parser.add_argument("--variant", action="append", default=[], help="NAME:METHOD:key=value,... (as compare.py)")
    parser.add_argument("--problem", default="cim_c3")
    parser.add_argument("--frames", default="150k")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    methods = dict(METHODS)
    names = [m for m in args.methods.split(",") if m]
    for text in args.variant:
        name, method = parse_variant(text, methods)
        methods[name] = method
        names.append(name)
    unknown = [m for m in names if m not in methods]
    if unknown:
        parser.error(f"--methods: unknown {unknown}; registered: {', '.join(methods)}")
    problem, frames = parse_problem(args.problem), frame_count("--frames", args.frames)
    print(f"{problem.label}, {frames:,} frames per method, threads={args.threads}, seed {args.seed}\n")
    print("| method | algorithm | frames | iterations | seconds | frames/s | best phi |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        r = measure(name, methods[name], problem, frames, args.seed)
        print(f"| {r['method']} | {r['algorithm']} | {r['frames']:,} | {r['iterations']} | {r['seconds']:.0f} | "
              f"{r['fps']:,.0f} | {r['best_phi']:.3f} |", flush=True)


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
