"""One episode of policy inference + env steps, compiled: separate calls against one fused graph per step.

    python benchmarks/fused_step.py                      # 100 teams x 12 agents, CIM c=3, hidden 64, 2 threads
    python benchmarks/fused_step.py --teams 400 --threads 1

Both variants run compiled code: "separate" calls ``GatheredPolicies(compile=True)`` and then the compiled env's
``step_tensors`` (two compiled calls per step), "fused" calls ``MiningEnv.act_and_step`` with
``GatheredPolicies.functional()`` (the policy traced into the step's graph; what ``evaluate_teams`` does with
``compile_policies=True`` in a ``compile_rules`` env). 1,200 distinct random policies, 50 steps, alternating
repeats; prints min and median ms per episode.
"""

from __future__ import annotations

import argparse
import time

import torch

from daim_torchrl.envs import make_env
from daim_torchrl.policies import ActorConfig, PolicyPool, gather_slots


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--teams", type=int, default=100)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    env = make_env("common_interest_mining", num_envs=args.teams, seed=0, compile_rules=True)
    classes = env.reset()["agents", "class"]
    g = torch.Generator().manual_seed(0)
    cfg = ActorConfig(obs_dim=env.config.obs_dim, hidden_dim=args.hidden)
    n = classes.numel()
    pools = [PolicyPool(cfg, n, generator=g) for _ in range(3)]
    for pool in pools:
        pool.init_random(n)
    ids = torch.arange(n).reshape(classes.shape)  # every slot its own policy
    policies = gather_slots(pools, classes, ids)
    policies.compile = True
    fn, tensors = policies.functional()

    def separate() -> None:
        obs = env.reset()["agents", "observation"]
        for _ in range(env.config.max_steps):
            obs = env.step_tensors(policies(obs)).observation

    def fused() -> None:
        env.reset()
        for _ in range(env.config.max_steps):
            env.act_and_step(fn, *tensors)

    times: dict[str, list[float]] = {"separate": [], "fused": []}
    for f in (separate, fused):  # compile both first
        f()
    for _ in range(args.repeats):
        for name, f in (("separate", separate), ("fused", fused)):
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    print(f"# {args.teams} teams x {env.team_size} agents x {env.config.max_steps} steps, hidden {args.hidden}, "
          f"{args.threads} threads, compiled, {args.repeats} alternating repeats, torch {torch.__version__}")
    print(f"{'':>9} | {'min ms':>7} | {'median ms':>9}")
    for name, xs in times.items():
        xs.sort()
        print(f"{name:>9} | {xs[0] * 1e3:7.1f} | {xs[len(xs) // 2] * 1e3:9.1f}")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
