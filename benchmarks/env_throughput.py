"""Agent-steps per second of ``MiningEnv.step`` (TorchRL overhead included) vs the pure-Python reference.

    python benchmarks/env_throughput.py                       # CIM, team_size 12, num_envs 1/64/1024/4096
    python benchmarks/env_throughput.py --env cooperative_mining --threads 2 --steps 200
    python benchmarks/env_throughput.py --compile-rules       # MiningEnv(compile_rules=True): torch.compile'd rules

A random policy: uniform actions, drawn for every step before the timed loop, for the env as for the reference.
The reference (``tests/reference_mining.py``, one agent and one ore at a time) runs one team in the same process;
like the env, it is timed as the best of ``--repeats`` passes, once before and once after the env, and the ratios
use the faster of the two.
Issue 2 target on 2 CPU cores at num_envs=1024: >= 2,000,000 agent-steps/s and >= 100x the reference.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from daim_torchrl import keys
from daim_torchrl.envs import make_env

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference_mining import Agent, Ore, ReferenceMining, State


def env_rate(
    name: str, num_envs: int, team_size: int, steps: int, device: str, repeats: int, compile_rules: bool = False
) -> tuple[float, float]:
    """(agent-steps/s, seconds of the first step, which includes any compilation)."""
    env = make_env(name, num_envs=num_envs, device=device, seed=0, team_size=team_size, compile_rules=compile_rules)
    generator = torch.Generator(device=device).manual_seed(0)
    td = env.reset()
    start = time.perf_counter()
    action = torch.rand(num_envs, team_size, 3, generator=generator, device=device) * 2 - 1
    td = env.step(td.set(keys.ACTION, action))[keys.NEXT]
    first = time.perf_counter() - start
    # The random policy's actions are drawn before the timed loop, as for the reference: torch's CPU generator
    # is serial (~0.12 ms for the 36,864 values of one step at 1024 teams) and is not the env's cost.
    actions = torch.rand(steps, num_envs, team_size, 3, generator=generator, device=device) * 2 - 1
    best = float("inf")
    for rep in range(repeats + 1):  # the first pass warms up
        start = time.perf_counter()
        for t in range(steps):
            out = env.step(td.set(keys.ACTION, actions[t]))
            td = env.maybe_reset(out.get(keys.NEXT)) if bool(out[keys.NEXT, keys.DONE].any()) else out[keys.NEXT]
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if rep:
            best = min(best, time.perf_counter() - start)
    return num_envs * team_size * steps / best, first


def reference_rate(name: str, team_size: int, steps: int, repeats: int) -> float:
    env = make_env(name, num_envs=1, seed=0, team_size=team_size)
    td = env.reset()
    agents = [
        Agent(int(c), float(p[0]), float(p[1]), float(r))
        for c, p, r in zip(td[keys.AGENT_CLASS][0], td[keys.AGENT_POSITION][0], td[keys.OBSERVATION_RADIUS][0], strict=True)
    ]
    ores = [
        Ore(float(p[0]), float(p[1]), int(k), int(s), float(v))
        for p, k, s, v in zip(td[keys.ORE_POSITION][0], td[keys.ORE_KIND][0], td[keys.ORE_STAGE][0], td[keys.ORE_VALUE][0], strict=True)
    ]
    ref = ReferenceMining(env.config)
    actions = (torch.rand(steps, team_size, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1).tolist()
    best = float("inf")
    for _ in range(repeats):
        state = State(agents, ores)
        start = time.perf_counter()
        for t in range(steps):
            state = ref.step(state, actions[t]).state
        best = min(best, time.perf_counter() - start)
    return team_size * steps / best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="common_interest_mining", choices=["cooperative_mining", "common_interest_mining"])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--team-size", type=int, default=12)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--compile-rules", action="store_true", help="MiningEnv(compile_rules=True)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    ref_steps = max(20, args.steps // 2)
    mode = "compile_rules=True" if args.compile_rules else "eager"
    print(
        f"# {args.env}, team_size={args.team_size}, {args.threads} threads, device={args.device}, {mode}, "
        f"torch {torch.__version__}"
    )
    # The reference is timed before and after the env; ratios use the faster of the two (the conservative choice:
    # this machine's speed drifts by up to 2x over minutes, and a slow phase must not flatter the env).
    ref_before = reference_rate(args.env, args.team_size, ref_steps, args.repeats)
    rows = []
    for n in args.num_envs:
        rate, first = env_rate(args.env, n, args.team_size, args.steps, args.device, args.repeats, args.compile_rules)
        rows.append((n, rate, first))
    ref_after = reference_rate(args.env, args.team_size, ref_steps, args.repeats)
    ref = max(ref_before, ref_after)
    print(f"{'num_envs':>8} | {'agent-steps/s':>14} | {'ms/step':>8} | {'x reference':>11} | {'first step s':>12}")
    print(f"{'-' * 8}-|-{'-' * 14}-|-{'-' * 8}-|-{'-' * 11}-|-{'-' * 12}")
    print(f"{'ref (1)':>8} | {ref:14,.0f} | {1e3 * args.team_size / ref:8.3f} | {1.0:11.1f} | {'':>12}")
    for n, rate, first in rows:
        print(f"{n:>8} | {rate:14,.0f} | {1e3 * n * args.team_size / rate:8.3f} | {rate / ref:11.1f} | {first:12.2f}")
    print(f"reference agent-steps/s before / after the env: {ref_before:,.0f} / {ref_after:,.0f} (ratios use the faster)")

if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
