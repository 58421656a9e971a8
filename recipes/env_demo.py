"""Environment demo: scripted heuristic teams against random teams on both mining problems.

    python recipes/env_demo.py                # both problems, coupling 3, 256 teams each
    python recipes/env_demo.py --coupling 6 --num-envs 64 --out runs/env_demo

Prints mean team fitness phi of each team type and writes a strip of rendered frames of one heuristic
episode per problem to ``<out>/<problem>_heuristic.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from daim_torchrl import keys
from daim_torchrl.envs import make_env
from daim_torchrl.envs.heuristics import HeuristicTeam, RandomTeam


def final_fitness(rollout) -> torch.Tensor:
    """phi at each row's first done step, (num_envs,)."""
    done = rollout["next", keys.DONE].squeeze(-1)  # (B, T)
    first = done.float().argmax(1, keepdim=True)
    return rollout["next"][keys.TEAM_FITNESS].squeeze(-1).gather(1, first).squeeze(1)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--coupling", type=int, default=3)
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/env_demo"))
    parser.add_argument("--no-render", action="store_true", help="skip the PNG frame strips")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    print(f"{'problem':<24} {'team':<10} {'mean phi':>9} {'min phi':>8}  agent-steps")
    for name in ("cooperative_mining", "common_interest_mining"):
        env = make_env(name, num_envs=args.num_envs, seed=args.seed, coupling=args.coupling)
        steps = env.config.max_steps
        generator = torch.Generator().manual_seed(args.seed)
        for label, team in (("heuristic", HeuristicTeam(env.config)), ("random", RandomTeam(generator))):
            rollout = env.rollout(steps, team, break_when_any_done=False)
            phi = final_fitness(rollout)
            print(f"{name:<24} {label:<10} {phi.mean():9.3f} {phi.min():8.3f}  {rollout.numel() * env.team_size}")
            if label == "heuristic" and not args.no_render:
                save_strip(env, rollout, args.out / f"{name}_heuristic.png")
    if not args.no_render:
        print(f"frames written to {args.out}/")


def save_strip(env, rollout, path: Path, frames: int = 6) -> None:
    """Save ``frames`` evenly spaced rendered frames of row 0 of ``rollout`` side by side as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from daim_torchrl.envs.rendering import render_rollout

    video = render_rollout(env, rollout, index=0)  # (T, H, W, 3)
    picks = torch.linspace(0, video.shape[0] - 1, frames).round().long().tolist()
    fig, axes = plt.subplots(1, frames, figsize=(2.2 * frames, 2.4))
    for ax, t in zip(axes, picks, strict=False):
        ax.imshow(video[t])
        ax.set_title(f"step {t}", fontsize=8)
        ax.axis("off")
    fig.suptitle(f"{env.config.problem}, coupling {env.config.coupling}: heuristic team", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
