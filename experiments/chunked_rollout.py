"""Experiment (not a library path): does running the population in sequential chunks, so that each chunk's policy
weights stay in the L3 cache for its whole episode, make a mainland episode faster?

    python experiments/chunked_rollout.py               # CIM c=3, 100 teams of a seeded CCEA population, 2 threads
    python experiments/chunked_rollout.py --repeats 12

One env reset of all 100 teams, then each chunk of 100 / k teams runs its 50 steps on its rows of that state (the
env's pure step function on a row slice, so every variant plays the same episodes): eager (``GatheredPolicies``,
then the rules) with k = 1, 2, 4, and compiled (policy and rules in one graph, as ``MiningEnv.act_and_step``) with
k = 1, 2. Policy inference and env steps only (no bookkeeping); alternating repeats; min and median ms per episode.
Uses private ``MiningEnv`` methods on purpose: the library does not chunk (docs/performance.md says why).
"""

from __future__ import annotations

import argparse
import time

import torch

from daim_torchrl.algorithms import CCEA, CCEAConfig
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.policies import gather_slots
from daim_torchrl.rollout import _class_override, evaluate_teams


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=8)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = CCEAConfig(mainland=MainlandConfig(population_size=100, num_elites=10))
    algo = CCEA(cfg)
    for _ in range(3):  # a population with the duplicates and lineage of a running CCEA
        teams = algo.mainland.ask()
        algo.mainland.tell(evaluate_teams(algo.env, algo.mainland.pools, teams, record_trajectories=False)["phi"])
    teams, pools = algo.mainland.ask(), algo.mainland.pools
    env = cfg.env.make(100, device="cpu", seed=1)
    sub_eager = {k: cfg.env.make(100 // k, device="cpu", seed=1) for k in (1, 2, 4)}
    sub_compiled = {k: cfg.env.make(100 // k, device="cpu", seed=1, compile_rules=True) for k in (1, 2)}

    def chunks(k: int):
        n = 100 // k
        env.reset(_class_override(env, teams.classes))
        state, obs = env._state, env._obs
        for c in range(k):
            rows = slice(c * n, (c + 1) * n)
            part = teams[c * n : (c + 1) * n]
            yield gather_slots(pools, part.classes, part.policy_ids), {a: v[rows] for a, v in state.items()}, obs[rows]

    def eager(k: int) -> None:
        for policies, st, obs in chunks(k):
            for _ in range(50):
                _, st, obs, *_ = sub_eager[k]._advance_eager(st, policies(obs))

    def compiled(k: int) -> None:
        for policies, st, obs in chunks(k):
            fn, tensors = policies.functional()
            for _ in range(50):
                _, _, st, obs, *_ = sub_compiled[k]._act_advance(st, obs, fn, *tensors)

    variants = [("eager", 1), ("eager", 2), ("eager", 4), ("compiled", 1), ("compiled", 2)]
    run = {"eager": eager, "compiled": compiled}
    for name, k in variants:  # warm-up and compilation
        run[name](k)
    times: dict = {v: [] for v in variants}
    for _ in range(args.repeats):
        for name, k in variants:
            t0 = time.perf_counter()
            run[name](k)
            times[(name, k)].append(time.perf_counter() - t0)
    print(f"# 100 teams x 12 agents x 50 steps in k sequential chunks, {args.threads} threads, {args.repeats} repeats")
    print(f"{'variant':>12} | {'min ms':>7} | {'median ms':>9}")
    for (name, k), xs in times.items():
        xs.sort()
        print(f"{f'{name}, k={k}':>12} | {xs[0] * 1e3:7.1f} | {xs[len(xs) // 2] * 1e3:9.1f}")


if __name__ == "__main__":
    main()
