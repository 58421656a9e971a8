"""Does an island's DDPG learn its dense reward r_d? Probe a DA-IM checkpoint (issue 11).

    python experiments/ddpg_probe.py runs/<name>/seed0 --cls 0
    python experiments/ddpg_probe.py runs/<name>/seed0 --cls 0 --fresh --rounds 30 --gamma 0.9

Prints, for class ``--cls``: the mean |action| of the rows in R_i and of theta^pg on the same states (a saturated
actor has |a| near 1 on every state); the mean r_d of that class's slots in the elite teams as they are and with
every class slot playing theta^pg (50 elite teams, drawn with replacement). With ``--fresh``, a new DDPG learner
(seed 123, the run's DDPG settings, ``--gamma`` if given, ``--shaped``: the island's learner reward, ``IslandConfig.reward``) then trains for ``--rounds`` rounds of 16 noisy episodes
of its own actor (action noise 0.3, in elite teams, into R_i) and 100 minibatches, reporting r_d every 5 rounds.
The checkpoint is only read.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings
from pathlib import Path

import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import load_run
from daim_torchrl.buffers import TRANSITION_KEYS
from daim_torchrl.learners import DDPGLearner
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a DA-IM run directory (config.json and checkpoint.pt)")
    parser.add_argument("--cls", dest="class_index", type=int, default=0, help="class id (0, 1, 2)")
    parser.add_argument("--fresh", action="store_true", help="train a fresh learner on its own noisy rollouts")
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--gamma", type=float, default=None)
    parser.add_argument("--shaped", action="store_true", help="train on the island's learner reward (IslandConfig.reward)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message="Got conflicting batch_sizes")
    algo = load_run(args.run)
    c, m, island, env = args.class_index, algo.mainland, algo.islands[args.class_index], algo.env
    elites = m.population[: algo.config.mainland.num_elites]
    g = torch.Generator().manual_seed(0)

    def teams_with(flat: torch.Tensor | None, n: int):
        t = elites[torch.randint(elites.num_teams, (n,), generator=g)]
        pools = [p.subset(torch.arange(len(p))) for p in m.pools]
        mask = t.classes == c
        ids = t.policy_ids.clone()
        if flat is not None:
            pools[c].add(flat.unsqueeze(0))
            ids[mask] = len(pools[c]) - 1
        return TeamBatch(t.classes, ids), pools, mask

    def r_d(flat: torch.Tensor | None) -> tuple[float, float]:
        teams, pools, mask = teams_with(flat, 50)
        out = evaluate_teams(env, pools, teams)
        traj = out[keys.TRAJECTORIES][:, 0]
        steps = traj.get(keys.VALID) & mask.unsqueeze(-1)
        return float(traj.get(keys.NEXT_AGENT_REWARD).squeeze(-1)[steps].mean()), float(out[keys.PHI].mean())

    name = env.config.class_names[c]
    print(f"# {args.run}: {algo.frames:,} frames, class {c} ({name})")
    batch = island.replay.sample(4096)
    with torch.no_grad():
        pg = island.learner.actor(batch.clone())[keys.ACTION]
    print("mean |a| (dx, dy, fire): R_i rows", [round(float(x), 3) for x in batch[keys.ACTION].abs().mean(0)],
          "theta^pg on them", [round(float(x), 3) for x in pg.abs().mean(0)])
    (own_rd, own_phi), (pg_rd, pg_phi) = r_d(None), r_d(island.learner.actor_flat())
    print(f"r_d, phi of the class in elite teams: elites' own {own_rd:.3f}, {own_phi:.3f}; theta^pg {pg_rd:.3f}, {pg_phi:.3f}")
    if not args.fresh:
        return
    cfg = island.learner.cfg if args.gamma is None else dataclasses.replace(island.learner.cfg, gamma=args.gamma)
    learner = DDPGLearner(island.learner.actor_cfg, cfg, seed=123)
    t0 = time.perf_counter()
    for r in range(1, args.rounds + 1):
        teams, pools, mask = teams_with(learner.actor_flat(), 16)
        out = evaluate_teams(env, pools, teams, action_noise=0.3, noise_slots=mask, generator=g)
        traj = out[keys.TRAJECTORIES][:, 0]
        island.replay.extend(traj.select(*TRANSITION_KEYS)[traj.get(keys.VALID) & mask.unsqueeze(-1)])
        learner.update(island.replay, 100, reward_fn=island.shaped_reward if args.shaped else None)
        if r % 5 == 0:
            rd, phi = r_d(learner.actor_flat())
            print(f"fresh learner, round {r} ({100 * r} minibatches): r_d {rd:.3f}, phi {phi:.3f}  ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
