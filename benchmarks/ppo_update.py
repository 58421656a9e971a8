"""Time of one PPO update (IM's and MRL's learner, ``PPOLearner.update``) on CPU, per minibatch size.

Default: 2,000 transitions as 40 episodes of 50 steps (one MRL species' share of an iteration), observation size
24 (common interest mining), actor and critic 3 x 64, 4 epochs; minibatches of 64 (TorchRL's recipe), 256 and 512
(ours). Prints seconds per update and per minibatch step; asserts nothing.

    python benchmarks/ppo_update.py [--threads 1 --episodes 40 --sizes 64 256 512]
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.learners import PPOConfig, PPOLearner
from daim_torchrl.policies import ActorConfig


def episodes(B: int, T: int, obs_dim: int) -> TensorDict:
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[:, -1] = True
    return TensorDict({
        keys.OBSERVATION: torch.randn(B, T, obs_dim), keys.ACTION: torch.randn(B, T, 3),
        keys.NEXT_OBSERVATION: torch.randn(B, T, obs_dim), keys.NEXT_AGENT_REWARD: torch.rand(B, T, 1),
        keys.NEXT_DONE: done, keys.NEXT_TERMINATED: torch.zeros(B, T, 1, dtype=torch.bool),
        keys.VALID: torch.ones(B, T, dtype=torch.bool)}, batch_size=[B, T])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 512])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = episodes(args.episodes, 50, 24)
    print(f"# PPOLearner.update on {args.episodes * 50:,} transitions, 4 epochs, {args.threads} thread(s)")
    print("| minibatch | steps | s per update | ms per step |")
    print("|---|---|---|---|")
    for size in args.sizes:
        learner = PPOLearner(ActorConfig(obs_dim=24), PPOConfig(minibatch_size=size), seed=0)
        learner.update(data)  # warm-up
        start = time.perf_counter()
        for _ in range(args.repeats):
            stats = learner.update(data)
        seconds = (time.perf_counter() - start) / args.repeats
        print(f"| {size} | {stats['num_steps']} | {seconds:.3f} | {1000 * seconds / stats['num_steps']:.1f} |")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
