"""Frames per second of the whole DA-IM loop (learning included), split into mainland, ES, DDPG and autoencoder.

    python benchmarks/daim_iteration.py --preset daim_paper --iterations 3
    python benchmarks/daim_iteration.py --preset paper --generations 20 --iterations 1

``--generations`` overrides N of the mainland only (the paper preset's 1000 generations take about 8 minutes
an iteration here; frames/s of the mainland part does not depend on N). One frame = one team-environment step,
mainland and island rollouts alike. Issue 5 target: >= 1,700 frames/s with learning on CIM c=3.
"""

from __future__ import annotations

import argparse
import time

import torch

from daim_torchrl.algorithms import DAIM, PRESETS, DAIMConfig


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="daim_paper")
    parser.add_argument("--generations", type=int, default=None)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = DAIMConfig.preset(args.preset)
    if args.generations is not None:
        cfg.generations = args.generations
    algo = DAIM(cfg)
    names = algo.env.config.class_names
    totals = {"mainland": 0.0, "ES": 0.0, "DDPG": 0.0, "autoencoder": 0.0, "archives + alignment + EAV": 0.0}
    wall = 0.0
    frames0 = algo.frames
    for _ in range(args.iterations):
        start = time.perf_counter()
        m = algo.step()
        elapsed = time.perf_counter() - start
        wall += elapsed
        totals["mainland"] += m["time/mainland"]
        for n in names:
            totals["ES"] += m.get(f"time/island/{n}/es", 0.0)
            totals["DDPG"] += m.get(f"time/island/{n}/ddpg", 0.0)
            totals["autoencoder"] += m.get(f"time/island/{n}/projection", 0.0)
        totals["archives + alignment + EAV"] = wall - sum(v for k, v in totals.items() if k != "archives + alignment + EAV")
    frames = algo.frames - frames0
    print(f"# DA-IM {args.preset} preset on {cfg.env.name} c={cfg.env.coupling}: population "
          f"{cfg.mainland.population_size}, N = {cfg.generations} generations, {cfg.island.num_updates} DDPG "
          f"minibatches and {cfg.island.num_es_steps} ES steps x Z={cfg.island.es.num_perturbations} per island, "
          f"{args.iterations} iterations, {args.threads} threads")
    print(f"{'part':<28} | {'seconds':>8} | {'share':>6}")
    print(f"{'-' * 28}-|-{'-' * 8}-|-{'-' * 6}")
    for k, v in totals.items():
        print(f"{k:<28} | {v:8.1f} | {v / wall:6.1%}")
    print(f"{'total':<28} | {wall:8.1f} |")
    print(f"frames: {frames:,}  ->  {frames / wall:,.0f} frames/s (learning included)")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
