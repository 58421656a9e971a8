"""Time for one mainland generation: evaluate 100 teams of 12 agents for 50 steps, then tell (Algorithm 3).

    python benchmarks/mainland_generation.py                  # CIM c=3, 100 teams, hidden 64, 2 threads: eager, then compiled
    python benchmarks/mainland_generation.py --modes compile  # CCEAConfig(compile=True) only
    python benchmarks/mainland_generation.py --teams 200 --hidden 32 --threads 1 --modes eager

Prints, per mode, the time per generation split into rollout (env + policy inference) and tell (ranking,
crossover, mutation, pool compaction), agent-steps/s, and the process's peak resident memory so far. "compile" is
``CCEAConfig(compile=True)``: the env's rules and the policy forward traced into one ``torch.compile``'d graph per
step (``MiningEnv.act_and_step``); its first generation compiles (tens of seconds with a cold inductor cache).
Issue 3 target: <= 0.15 s per generation (400,000 agent-steps/s including policy inference) on 2 threads.
"""

from __future__ import annotations

import argparse
import resource
import time

import torch

from daim_torchrl.algorithms import CCEA, CCEAConfig, EnvConfig
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.rollout import evaluate_teams


def run(args: argparse.Namespace, compile: bool) -> None:
    cfg = CCEAConfig(
        env=EnvConfig(name=args.env, coupling=args.coupling),
        mainland=MainlandConfig(population_size=args.teams, num_elites=max(1, args.teams // 10)),
        hidden_dim=args.hidden,
        compile=compile,
    )
    algo = CCEA(cfg)
    workspace: dict = {}
    S = algo.env.team_size

    def generation() -> tuple[float, float, int]:
        t0 = time.perf_counter()
        teams = algo.mainland.ask()
        result = evaluate_teams(
            algo.env, algo.mainland.pools, teams, record_trajectories=False, workspace=workspace,
            compile_policies=compile,
        )
        t1 = time.perf_counter()
        algo.mainland.tell(result["phi"])
        t2 = time.perf_counter()
        return t1 - t0, t2 - t1, int(result["frames"].sum())

    warmup = [generation() for _ in range(2)]  # warm-up: allocations, first gathers, any compilation
    rows = [generation() for _ in range(args.generations)]
    roll = sorted(r[0] for r in rows)
    tell = sorted(r[1] for r in rows)
    total = sorted(r[0] + r[1] for r in rows)
    frames = rows[0][2]
    med = len(rows) // 2
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    mode = "compile=True" if compile else "eager"
    print(f"# {args.env} c={args.coupling}: {args.teams} teams x {S} agents x 50 steps, hidden {args.hidden}, "
          f"{args.threads} threads, {args.generations} generations, {mode}, torch {torch.__version__}")
    print(f"{'':>10} | {'min s':>7} | {'median s':>8}")
    print(f"{'-' * 10}-|-{'-' * 7}-|-{'-' * 8}")
    for name, xs in (("rollout", roll), ("tell", tell), ("generation", total)):
        print(f"{name:>10} | {xs[0]:7.3f} | {xs[med]:8.3f}")
    print(f"agent-steps/s (median generation, policy inference included): {frames * S / total[med]:,.0f}")
    print(f"peak resident memory of the process so far: {peak_mb:,.0f} MiB")
    print(f"warm-up generations (not in the table; compilation happens here): "
          f"{', '.join(f'{r[0] + r[1]:.2f} s' for r in warmup)}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="common_interest_mining")
    parser.add_argument("--coupling", type=int, default=3)
    parser.add_argument("--teams", type=int, default=100)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--generations", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--modes", nargs="+", choices=("eager", "compile"), default=["eager", "compile"],
                        help="eager: CCEAConfig(compile=False); compile: torch.compile'd env rules + policies")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    for i, mode in enumerate(args.modes):
        if i:
            print()
        run(args, compile=mode == "compile")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
