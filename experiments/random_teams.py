"""Random teams at several initial-weight scales: how fast their agents move, and how often they score.

    python experiments/random_teams.py common_interest_mining --scales 1 1.5 2 3

600 teams on the env's default map (seed 0), one random policy per class shared by the class's slots (as
``Mainland.random(shared_init=True)``), every weight and bias PyTorch's default draw times the scale
(``MainlandConfig.init_scale``). Prints the mean |dx|, |dy| (the top speed is 1), the firing share, phi's mean,
P(phi > 0), its max, and the share of teams with any ore transition.
"""

from __future__ import annotations

import argparse

import torch

from daim_torchrl import keys
from daim_torchrl.envs import make_env
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("problem", choices=("common_interest_mining", "cooperative_mining"))
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    parser.add_argument("--teams", type=int, default=600)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    n = args.teams
    env = make_env(args.problem, num_envs=n, seed=0)
    cfg = ActorConfig(obs_dim=env.config.obs_dim)
    S = env.config.team_size
    classes = torch.arange(S).remainder(3).expand(n, S).clone()
    ids = torch.arange(n).unsqueeze(1).expand(n, S).clone()
    for scale in args.scales:
        pools = []
        for c in range(3):
            pool = PolicyPool(cfg, n, generator=torch.Generator().manual_seed(c))
            every = pool.init_random(n)
            pool.set_flat(every, pool.get_flat(every) * scale)
            pools.append(pool)
        out = evaluate_teams(env, pools, TeamBatch(classes, ids))
        action = out[keys.TRAJECTORIES][:, 0][keys.ACTION]
        phi = out[keys.PHI]
        moved = (out[keys.CLASS_FITNESS].sum(-1) > 0).float().mean()
        print(f"scale {scale:g}: mean |dx|, |dy| {action[..., :2].abs().mean():.3f}, fires {(action[..., 2] > 0).float().mean():.2f}, "
              f"phi mean {phi.mean():.4f}, P(phi > 0) {(phi > 0).float().mean():.3f}, max {phi.max():.3f}, "
              f"any transition {moved:.3f}")


if __name__ == "__main__":
    main()
