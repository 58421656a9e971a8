"""Time of DDPG minibatch updates (Algorithm 4 line 6) on CPU.

Default: batch 256 rows sampled from a 200k-row ``TensorDictReplayBuffer`` (the ``ReplayConfig`` capacity), actor
and critic 3 x 64 hidden units, observation size 24 (common interest mining), 2 CPU threads (and 1 for
comparison). Reports, per thread count:

* ``buffer.sample()`` alone (the replay share of an update);
* one ``DDPGLearner.update(buffer, 1)`` call (sample + critic and actor loss + backward + 2 Adam steps + soft
  update), min and median;
* ``DDPGLearner.update(buffer, N)`` for N = 1000 minibatches, the island's DDPG share of one iteration at paper
  scale, total seconds and per update.

Prints a table; asserts nothing. Run: ``python benchmarks/ddpg_update.py [--threads 2 1 --batch 256 ...]``.
"""

from __future__ import annotations

import argparse
import time

import torch
from _timing import timeit  # benchmarks/_timing.py (scripts run from benchmarks/)
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from daim_torchrl import keys
from daim_torchrl.learners import DDPGConfig, DDPGLearner
from daim_torchrl.policies import ActorConfig


def filled_buffer(rows: int, capacity: int, batch: int, obs_dim: int, seed: int) -> TensorDictReplayBuffer:
    """A replay buffer of ``rows`` random transitions in the ``ClassReplayBuffers`` row layout."""
    gen = torch.Generator().manual_seed(seed)
    data = TensorDict(
        {
            keys.OBSERVATION: torch.rand(rows, obs_dim, generator=gen),
            keys.ACTION: torch.rand(rows, 3, generator=gen) * 2 - 1,
            keys.NEXT_OBSERVATION: torch.rand(rows, obs_dim, generator=gen),
            keys.NEXT_AGENT_REWARD: torch.rand(rows, 1, generator=gen),
            keys.NEXT_DONE: torch.rand(rows, 1, generator=gen) < 0.02,
            keys.NEXT_TERMINATED: torch.zeros(rows, 1, dtype=torch.bool),
        },
        batch_size=[rows],
    )
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity), sampler=RandomSampler(), batch_size=batch
    )
    buffer.set_rng(torch.Generator().manual_seed(seed))
    buffer.extend(data)
    return buffer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--obs-dim", type=int, default=24)
    parser.add_argument("--rows", type=int, default=200_000, help="rows in the buffer (its capacity too)")
    parser.add_argument("--updates", type=int, default=1000, help="N, minibatches of one island step")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()

    buffer = filled_buffer(args.rows, args.rows, args.batch, args.obs_dim, seed=0)
    actor_cfg = ActorConfig(args.obs_dim, hidden_dim=args.hidden)
    cfg = DDPGConfig(critic_hidden_dim=args.hidden)
    print(
        f"DDPG update: batch {args.batch}, actor/critic 3 x {args.hidden}, obs {args.obs_dim}, "
        f"buffer {len(buffer)} rows, torch {torch.__version__}"
    )
    header = (
        f"| threads | sample (ms, min / median) | update(buffer, 1) (ms, min / median) "
        f"| update(buffer, {args.updates}) (s) | per update in it (ms) |"
    )
    print(header)
    print("|---|---|---|---|---|")
    for threads in args.threads:
        torch.set_num_threads(threads)
        learner = DDPGLearner(actor_cfg, cfg, seed=0)
        sample = timeit(buffer.sample, args.repeats)
        one = timeit(lambda learner=learner: learner.update(buffer, 1), args.repeats)
        start = time.perf_counter()
        learner.update(buffer, args.updates)
        total = time.perf_counter() - start
        print(
            f"| {threads} | {sample[0]:.2f} / {sample[1]:.2f} | {one[0]:.2f} / {one[1]:.2f} "
            f"| {total:.2f} | {1e3 * total / args.updates:.2f} |"
        )


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
