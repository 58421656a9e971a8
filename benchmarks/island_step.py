"""Time per island iteration (Algorithm 4) and the share of each part, on 2 CPU threads.

    python benchmarks/island_step.py                          # paper scale: N = 1000 DDPG minibatches, 1000 ES steps
    python benchmarks/island_step.py --updates 100 --es-steps 5 --perturbations 8   # the laptop preset's island

The island is built after mainland generations have filled R_i and the episode store (``--generations``), so
the behavior-space fit, DDPG and the ES run on real data. Z = ``--perturbations`` rollouts per ES step, all in
one batched env call.
"""

from __future__ import annotations

import argparse
import time

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import CCEA, CCEAConfig
from daim_torchrl.buffers import ClassReplayBuffers, EpisodeStore, ReplayConfig
from daim_torchrl.es import ESConfig
from daim_torchrl.island import EliteContext, Island, IslandConfig
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.rollout import evaluate_teams


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=1000, help="N DDPG minibatches")
    parser.add_argument("--es-steps", type=int, default=1000, help="N ES steps")
    parser.add_argument("--perturbations", type=int, default=16, help="Z rollouts per ES step")
    parser.add_argument("--generations", type=int, default=10, help="mainland generations filling the buffers")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    algo = CCEA(CCEAConfig(mainland=MainlandConfig(population_size=100, num_elites=10)))
    m = algo.mainland
    buffers, store = ClassReplayBuffers(3, ReplayConfig()), EpisodeStore(3, ReplayConfig())
    for _ in range(args.generations):
        teams = m.ask()
        result = evaluate_teams(algo.env, m.pools, teams)
        buffers.extend(result[keys.TRAJECTORIES])
        store.extend(result[keys.TRAJECTORIES], policy_uid=m.team_uids(teams).unsqueeze(1))
        m.tell(result[keys.PHI])
    cfg = IslandConfig(
        num_updates=args.updates,
        es_steps=args.es_steps,
        es=ESConfig(num_perturbations=args.perturbations, rank_normalize=True, antithetic=args.perturbations % 2 == 0),
    )
    island = Island(0, cfg, actor=m.pools[0].cfg, env_config=algo.env.config, replay=buffers[0], episodes=store,
                    lineage=m.lineage)
    parts = ("time_projection", "time_es", "time_ddpg", "time_archive")
    rows = []
    for _ in range(args.iterations):
        start = time.perf_counter()
        out = island.step(EliteContext(m.elites, m.pools))
        rows.append((time.perf_counter() - start, out))
    total, out = min(rows, key=lambda r: r[0])
    print(f"# island of class 0, CIM c=3: N={args.updates} DDPG minibatches, {args.es_steps} ES steps x "
          f"Z={args.perturbations}, {len(store[0])} episodes in the store, {args.threads} threads")
    print(f"{'part':<22} | {'seconds':>8} | {'share':>6}")
    print(f"{'-' * 22}-|-{'-' * 8}-|-{'-' * 6}")
    labels = {"time_projection": "behavior fit + reproject", "time_es": "ES (rollouts + novelty)",
              "time_ddpg": "DDPG minibatches", "time_archive": "evaluate + archive"}
    for p in parts:
        print(f"{labels[p]:<22} | {out[p]:8.2f} | {out[p] / total:6.1%}")
    print(f"{'island iteration':<22} | {total:8.2f} | {1:6.1%}")
    print(f"frames used by the island: {int(out['frames'])}")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
