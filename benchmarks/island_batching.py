"""One DA-IM iteration three ways (issue 14), in the same process, one after the other: the islands one after the
other; their ES candidates batched into one env call per ES step (``DAIMConfig.island_batching``); each island in a
Ray actor, all stepping at once (``backend=ray``, ``algorithms.daim_ray``; a local cluster of this machine's CPUs).

    python benchmarks/island_batching.py                              # paper preset, mainland cut to 20 generations
    python benchmarks/island_batching.py --es-steps 100 --updates 100 # a shorter island phase (the ratio holds)

Both runs use the paper preset (population 100, Z = 16 perturbations per island, N = 1000 DDPG minibatches and ES
steps) and the same seed; the mainland's N is cut to 20
generations as in docs/notebook.md. Prints the parts' seconds (mainland, ES, DDPG, the rest) of each and the ES
speed-up, and the bytes the Ray run moved. This machine's speed swings 2-3x within minutes: read the ratios, measured
in one run. ``--no-ray`` leaves the Ray row out.
"""

from __future__ import annotations

import argparse
import time

import torch

from daim_torchrl.algorithms import DAIM, DAIMConfig


def iteration(mode: str, args) -> dict[str, float]:
    cfg = DAIMConfig.preset("paper")
    cfg.generations = args.generations
    cfg.island_batching = mode == "batched"
    if args.es_steps is not None:
        cfg.island.es_steps = args.es_steps
    if args.updates is not None:
        cfg.island.num_updates = args.updates
    algo = DAIM(cfg)
    names = algo.env.config.class_names
    runner, setup = None, 0.0
    if mode == "ray":
        from daim_torchrl.algorithms.daim_ray import RayIslands

        clock = time.perf_counter()
        runner = RayIslands.attach(algo, threads=args.threads)
        runner.start()  # the actors' start-up, timed apart from the iteration
        setup = time.perf_counter() - clock
    start = time.perf_counter()
    m = algo.step()
    wall = time.perf_counter() - start
    es = m["time/islands/es"] if mode == "batched" else sum(m.get(f"time/island/{n}/es", 0.0) for n in names)
    ddpg = sum(m.get(f"time/island/{n}/ddpg", 0.0) for n in names)
    out = {"mainland": m["time/mainland"], "islands": m["time/islands"], "ES": es, "DDPG": ddpg, "total": wall,
           "frames": algo.frames, "es_steps": cfg.island.num_es_steps, "Z": cfg.island.es.num_perturbations,
           "setup": setup, "sent": m.get("distributed/bytes_sent", 0.0), "received": m.get("distributed/bytes_received", 0.0),
           "per_island": [m[f"time/island/{n}/total"] for n in names if f"time/island/{n}/total" in m]}
    if runner is not None:
        out["workers"], out["bytes_by"] = runner.num_workers, dict(runner.bytes_by)
        out["actor_sums"] = [sum(t for c, t in enumerate(out["per_island"]) if runner.worker_of[c] == k)
                             for k in range(runner.num_workers)]
        runner.close()
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--generations", type=int, default=20)
    parser.add_argument("--es-steps", type=int, default=None, help="ES steps per island (paper preset: 1000)")
    parser.add_argument("--updates", type=int, default=None, help="DDPG minibatches per island (paper preset: 1000)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-ray", action="store_true", help="leave out the backend=ray row")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    modes = {"sequential islands": "sequential", "batched islands": "batched"}
    if not args.no_ray:
        modes["Ray actors"] = "ray"
    rows = {name: iteration(mode, args) for name, mode in modes.items()}
    first = next(iter(rows.values()))
    print(f"# DA-IM paper preset, N = {args.generations} mainland generations, "
          f"{first['es_steps']} ES steps x Z={first['Z']} per island, {args.threads} threads")
    print("| islands | mainland s | island phase s | ES s (sum over islands) | DDPG s (sum) | total s | frames |")
    print("|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['mainland']:.1f} | {r['islands']:.1f} | {r['ES']:.1f} | {r['DDPG']:.1f} | {r['total']:.1f} | "
              f"{r['frames']:,} |")
    seq, bat = rows["sequential islands"], rows["batched islands"]
    print(f"ES share of the iteration (sequential): {seq['ES'] / seq['total']:.1%}; batched: ES {seq['ES'] / bat['ES']:.2f}x, "
          f"island phase {seq['islands'] / bat['islands']:.2f}x, iteration {seq['total'] / bat['total']:.2f}x")
    if "Ray actors" in rows:
        r = rows["Ray actors"]
        print(f"Ray ({r['workers']} actors): island phase {seq['islands'] / r['islands']:.2f}x, iteration "
              f"{seq['total'] / r['total']:.2f}x; actors' start-up {r['setup']:.1f} s (once per run); moved "
              f"{r['sent'] / 1e6:.1f} MB to the actors and {r['received'] / 1e6:.1f} MB back in the iteration")
        print("  bytes by message (MB): " + ", ".join(f"{k} {v / 1e6:.2f}" for k, v in sorted(r["bytes_by"].items())))
        # Scaling from the measured parts: with one actor per island (>= 3 CPUs) the phase takes the slowest
        # island's step plus the messaging overhead measured here (phase minus the busiest actor's work).
        overhead = r["islands"] - max(r["actor_sums"])
        phase = max(seq["per_island"]) + overhead
        total = seq["total"] - seq["islands"] + phase
        print(f"  per island (s, sequential run): {', '.join(f'{t:.1f}' for t in seq['per_island'])}; busiest actor here "
              f"{max(r['actor_sums']):.1f} s of work, overhead {overhead:.1f} s; one actor per island: phase ~{phase:.1f} s, "
              f"iteration ~{total:.1f} s ({seq['total'] / total:.2f}x)")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
