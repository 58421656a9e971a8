"""Inspect a DA-IM checkpoint: how often each class's DDPG actor fires, and the elite teams' compositions.

    python tools/inspect_run.py runs/daim_cm_laptop
    python tools/inspect_run.py runs/daim_cim_laptop --samples 4096

Loads the run's config and checkpoint into ``DAIM``, samples states from each class's replay buffer R_i (which
holds the mainland's transitions) and prints, per class, the share of those states where the island's DDPG actor
fires (third action output > 0) and the share where the stored (mainland) action fired: the diagnosis behind
"DDPG never learns the class action" in docs/notebook.md. Then prints how many agents of each class the elite
teams of the current population hold.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import load_run


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a DA-IM run directory (config.json and checkpoint.pt)")
    parser.add_argument("--samples", type=int, default=2048)
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore", message="Got conflicting batch_sizes")  # sampling more than the DDPG batch
    algo = load_run(args.run)
    names = algo.env.config.class_names
    print(f"# {args.run}: {algo.frames:,} frames, iteration {algo.iteration}, {args.samples} states per class")
    print(f"{'class':>10} | {'DDPG fires':>10} | {'mainland fired':>14}")
    with torch.no_grad():
        for c, island in enumerate(algo.islands):
            batch = island.replay.sample(args.samples)
            actor = island.learner.actor
            fires = float((actor(batch.clone())[keys.ACTION][..., 2] > 0).float().mean())
            stored = float((batch[keys.ACTION][..., 2] > 0).float().mean())
            print(f"{names[c]:>10} | {fires:10.1%} | {stored:14.1%}")
    pop = algo.mainland.population
    e = algo.config.mainland.num_elites
    counts = torch.stack([(pop.classes[:e] == c).sum(1) for c in range(len(names))], 1)
    print(f"elite teams ({e}), agents per class ({', '.join(names)}): {counts.tolist()}")


if __name__ == "__main__":
    main()
