"""One DA-IM iteration with the islands one after the other against the islands' ES candidates batched into one env
call per ES step (``DAIMConfig.island_batching``, issue 14), in the same process, one after the other.

    python benchmarks/island_batching.py                              # paper preset, mainland cut to 20 generations
    python benchmarks/island_batching.py --es-steps 100 --updates 100 # a shorter island phase (the ratio holds)

Both runs use the paper preset (population 100, Z = 16 perturbations per island, N = 1000 DDPG minibatches and ES
steps) with ``island_map="mainland"`` (batching needs one map) and the same seed; the mainland's N is cut to 20
generations as in docs/results.md. Prints the parts' seconds (mainland, ES, DDPG, the rest) of each and the ES
speed-up. This machine's speed swings 2-3x within minutes: read the ratio, measured in one run.
"""

from __future__ import annotations

import argparse
import time

import torch

from daim_torchrl.algorithms import DAIM, DAIMConfig


def iteration(batching: bool, args) -> dict[str, float]:
    cfg = DAIMConfig.preset("paper")
    cfg.generations = args.generations
    cfg.island_map = "mainland"
    cfg.island_batching = batching
    if args.es_steps is not None:
        cfg.island.es_steps = args.es_steps
    if args.updates is not None:
        cfg.island.num_updates = args.updates
    algo = DAIM(cfg)
    names = algo.env.config.class_names
    start = time.perf_counter()
    m = algo.step()
    wall = time.perf_counter() - start
    es = m["time/islands/es"] if batching else sum(m.get(f"time/island/{n}/es", 0.0) for n in names)
    ddpg = sum(m.get(f"time/island/{n}/ddpg", 0.0) for n in names)
    return {"mainland": m["time/mainland"], "ES": es, "DDPG": ddpg,
            "rest": wall - m["time/mainland"] - es - ddpg, "total": wall, "frames": algo.frames,
            "es_steps": cfg.island.num_es_steps, "Z": cfg.island.es.num_perturbations}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--generations", type=int, default=20)
    parser.add_argument("--es-steps", type=int, default=None, help="ES steps per island (paper preset: 1000)")
    parser.add_argument("--updates", type=int, default=None, help="DDPG minibatches per island (paper preset: 1000)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = {"sequential islands": iteration(False, args), "batched islands": iteration(True, args)}
    first = next(iter(rows.values()))
    print(f"# DA-IM paper preset, island_map=mainland, N = {args.generations} mainland generations, "
          f"{first['es_steps']} ES steps x Z={first['Z']} per island, {args.threads} threads")
    print("| islands | mainland s | ES s | DDPG s | rest s | total s | frames |")
    print("|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['mainland']:.1f} | {r['ES']:.1f} | {r['DDPG']:.1f} | {r['rest']:.1f} | {r['total']:.1f} | "
              f"{r['frames']:,} |")
    seq, bat = rows["sequential islands"], rows["batched islands"]
    print(f"ES share (sequential): {seq['ES'] / seq['total']:.1%}; ES speed-up: {seq['ES'] / bat['ES']:.2f}x; "
          f"iteration speed-up: {seq['total'] / bat['total']:.2f}x")


if __name__ == "__main__":
    main()
