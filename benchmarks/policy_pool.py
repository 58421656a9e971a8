"""Time per forward of a whole team population, every slot running its own policy.

Default: 100 teams x 12 slots = 1200 slots, 1200 distinct policies spread over 3 class pools (400 each),
hidden width 64, common interest observation size 24, 2 CPU threads. Compares

* ``gather_slots`` once per episode, then one ``GatheredPolicies`` call per step (what a rollout does), with fresh
  buffers and with ``out=`` reusing the previous episode's buffers;
* ``forward_slots`` per step (gathering the weights at every step);
* the same policies in ``ModulePool``s (the any-``nn.Module`` path: one ``vmap`` of ``functional_call`` per class);
* a Python loop over slots, each slot's own ``nn.Sequential`` on its own observation (the baseline).

Prints a table; asserts nothing. Run: ``python benchmarks/policy_pool.py [--teams 100 --team-size 12 ...]``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import torch
from _timing import timeit  # benchmarks/_timing.py (scripts run from benchmarks/)

from daim_torchrl.policies import ActorConfig, ModulePool, PolicyPool, forward_slots, gather_slots, make_actor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teams", type=int, default=100)
    parser.add_argument("--team-size", type=int, default=12)
    parser.add_argument("--classes", type=int, default=3)
    parser.add_argument(
        "--policies-per-pool",
        type=int,
        default=None,
        help="default: teams * team_size / classes (one per slot)",
    )
    parser.add_argument("--obs-dim", type=int, default=24)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--steps", type=int, default=50, help="episode length the gather is amortised over")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--loop-repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    slots = args.teams * args.team_size
    per_pool = args.policies_per_pool or -(-slots // args.classes)
    cfg = ActorConfig(args.obs_dim, hidden_dim=args.hidden)
    gen = torch.Generator().manual_seed(0)
    pools = []
    for _ in range(args.classes):
        pool = PolicyPool(cfg, per_pool, device=args.device, generator=gen)
        pool.init_random(per_pool)
        pools.append(pool)

    # Every slot its own policy: slot j of the flattened batch is policy j // classes of class j % classes.
    flat_slots = torch.arange(slots)
    class_ids = (flat_slots % args.classes).reshape(args.teams, args.team_size).to(args.device)
    policy_ids = ((flat_slots // args.classes) % per_pool).reshape(args.teams, args.team_size).to(args.device)
    obs = torch.randn(args.teams, args.team_size, args.obs_dim, device=args.device)
    sync = torch.cuda.synchronize if obs.is_cuda else (lambda: None)

    def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
        return timeit(lambda: (fn(), sync()), repeats)

    gathered = gather_slots(pools, class_ids, policy_ids)
    rows: list[tuple[str, float, float, float]] = []
    g_min, g_med = timed(lambda: gather_slots(pools, class_ids, policy_ids), args.repeats)
    gr_min, gr_med = timed(lambda: gather_slots(pools, class_ids, policy_ids, out=gathered), args.repeats)
    s_min, s_med = timed(lambda: gathered(obs), args.repeats)
    rows.append(("gather_slots (fresh buffers), once per episode", g_min, g_med, float("nan")))
    rows.append(("gather_slots(out=...) (reused buffers), once per episode", gr_min, gr_med, float("nan")))
    rows.append(("GatheredPolicies(obs), per step", s_min, s_med, s_med))
    rows.append(
        (
            f"  gather(out=) + {args.steps} steps, per step",
            float("nan"),
            float("nan"),
            s_med + gr_med / args.steps,
        )
    )
    f_min, f_med = timed(lambda: forward_slots(pools, obs, class_ids, policy_ids), max(3, args.repeats // 3))
    rows.append(("forward_slots (gathers every step), per step", f_min, f_med, f_med))

    # The same policies in ModulePools (any nn.Module: one vmap of functional_call per class).
    generic = [ModulePool(make_actor(cfg).module, per_pool, device=args.device) for _ in range(args.classes)]
    for g, pool in zip(generic, pools, strict=True):
        g.add(pool.flat)
    grouped = gather_slots(generic, class_ids, policy_ids)
    torch.testing.assert_close(grouped(obs), gathered(obs), atol=1e-5, rtol=0)
    m_min, m_med = timed(lambda: gather_slots(generic, class_ids, policy_ids), args.repeats)
    ms_min, ms_med = timed(lambda: grouped(obs), args.repeats)
    rows.append(("ModulePool: gather_slots, once per episode", m_min, m_med, float("nan")))
    rows.append(("ModulePool: vmap(functional_call)(obs), per step", ms_min, ms_med, ms_med + m_med / args.steps))

    modules = [[pools[c].as_module(p).module for p in range(per_pool)] for c in range(args.classes)]
    cls_list, pid_list = class_ids.reshape(-1).tolist(), policy_ids.reshape(-1).tolist()
    flat_obs = obs.reshape(slots, args.obs_dim)

    def python_loop() -> torch.Tensor:
        with torch.no_grad():
            return torch.stack(
                [modules[c][p](o) for c, p, o in zip(cls_list, pid_list, flat_obs, strict=True)]
            ).reshape(args.teams, args.team_size, -1)

    torch.testing.assert_close(python_loop(), gathered(obs), atol=1e-5, rtol=0)
    l_min, l_med = timed(python_loop, args.loop_repeats)
    rows.append(("Python loop over slots (nn.Sequential each), per step", l_min, l_med, l_med))

    print(
        f"# {args.teams} teams x {args.team_size} slots = {slots} slots, {args.classes} pools x {per_pool} "
        f"policies, {args.obs_dim} -> {args.hidden} x 3 -> 3, {args.threads} threads, device {args.device}, "
        f"torch {torch.__version__}"
    )
    print(f"| method | min ms | median ms | ms per env step ({args.steps}-step episode) |")
    print("|---|---|---|---|")
    for name, lo, med, per_step in rows:
        cells = ["" if v != v else f"{v:.3f}" for v in (lo, med, per_step)]
        print(f"| {name} | {' | '.join(cells)} |")
    for label, step, gather, loop in (("min", s_min, gr_min, l_min), ("median", s_med, gr_med, l_med)):
        amortised = step + gather / args.steps
        print(
            f"{label}: gather-once (out=) + step = {amortised:.3f} ms per env step, {loop / amortised:.0f}x faster "
            f"than the Python loop, {slots / amortised * 1e3:,.0f} agent-steps/s of policy inference"
        )


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
