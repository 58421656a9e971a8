"""Does the island's ES on novelty (Algorithm 4 lines 4-5) move policies to new behaviors? Seeds x (plain, ranks).

    python experiments/es_novelty.py --seeds 0 1 2 3 4 5 --es-steps 20 --perturbations 8

For each seed: 8 mainland teams of CIM c=3 are evaluated once, the class-0 behavior space is fitted on their
episodes, the novelty archive holds their class-0 policies, and ES starts from one of them. Printed per seed:
psi(theta^n) - psi(theta_0) (equation 1, K = 10, each policy played in 4 teams) and the archive's mean pairwise
descriptor distance (a coverage statistic) after adding theta^n versus after adding theta_0 instead.
"""

from __future__ import annotations

import argparse
import copy

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import CCEA, CCEAConfig
from daim_torchrl.behavior import BehaviorConfig
from daim_torchrl.buffers import ClassReplayBuffers, EpisodeStore, ReplayConfig
from daim_torchrl.es import ESConfig
from daim_torchrl.island import EliteContext, Island, IslandConfig
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.metrics import mean_pairwise_distance
from daim_torchrl.rollout import evaluate_teams


def trial(seed: int, es: ESConfig, es_steps: int) -> tuple[float, float, float]:
    algo = CCEA(CCEAConfig(mainland=MainlandConfig(population_size=8, num_elites=2), seed=seed))
    m = algo.mainland
    buffers, store = ClassReplayBuffers(3, ReplayConfig(capacity=5000)), EpisodeStore(3)
    teams = m.ask()
    result = evaluate_teams(algo.env, m.pools, teams)
    buffers.extend(result[keys.TRAJECTORIES])
    store.extend(result[keys.TRAJECTORIES], policy_uid=m.team_uids(teams).unsqueeze(1))
    m.tell(result[keys.PHI])
    cfg = IslandConfig(num_updates=0, es_steps=es_steps, es=es, behavior=BehaviorConfig(epochs=2), product_episodes=4)
    island = Island(0, cfg, actor=m.pools[0].cfg, env_config=algo.env.config, replay=buffers[0], episodes=store,
                    lineage=m.lineage, seed=seed)
    island.behavior.fit(store.episodes(0))
    pop = m.population
    flat0 = m.pools[0].get_flat(pop.policy_ids[pop.classes == 0].unique())
    phi, episodes = island.evaluate_policies(flat0, pop, m.pools)
    island.novelty.add(flat0, phi, island.behavior.encode(episodes), episodes=episodes, uids=torch.arange(len(flat0)) + 10_000)
    theta0 = flat0[0]
    theta, _ = island.diversity_search(theta0, EliteContext(m.elites, m.pools))
    phi2, eps = island.evaluate_policies(torch.stack([theta0, theta]), pop, m.pools)
    desc = island.behavior.encode(eps)
    psi = island.novelty.novelty(desc, cfg.novelty_k)
    spread = []
    for i in range(2):
        archive = copy.deepcopy(island.novelty)
        archive.add(torch.stack([theta0, theta])[i : i + 1], phi2[i : i + 1], desc[i : i + 1], episodes=eps[i : i + 1], uids=torch.tensor([99_999]))
        spread.append(mean_pairwise_distance(archive.descriptors))
    return float(psi[1] - psi[0]), spread[0], spread[1]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    parser.add_argument("--es-steps", type=int, default=20)
    parser.add_argument("--perturbations", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    variants = {
        "Algorithm 1 (plain)": ESConfig(num_perturbations=args.perturbations),
        "ranks + antithetic (island default)": ESConfig(num_perturbations=args.perturbations, rank_normalize=True,
                                                        antithetic=True),
    }
    print(f"# ES on novelty, CIM c=3, class 0, {args.es_steps} steps x Z={args.perturbations}")
    print(f"{'variant':<36} | {'seed':>4} | {'psi gain':>8} | {'spread +theta_0':>15} | {'spread +theta^n':>15}")
    for label, es in variants.items():
        gains = []
        for seed in args.seeds:
            gain, s0, s1 = trial(seed, es, args.es_steps)
            gains.append(gain)
            print(f"{label:<36} | {seed:>4} | {gain:8.3f} | {s0:15.3f} | {s1:15.3f}")
        print(f"{label:<36} | positive psi gain for {sum(g > 0 for g in gains)} of {len(gains)} seeds")


if __name__ == "__main__":
    main()
