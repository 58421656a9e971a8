"""What one ``Mainland.tell`` costs, and the mutation's random draws behind it (docs/performance.md).

    python benchmarks/mainland_tell.py            # CIM c=3, 100 teams, hidden 64, 2 threads
    python benchmarks/mainland_tell.py --threads 1

Builds the CCEA of ``benchmarks/mainland_generation.py``, runs 4 generations (so the pools hold a running
population's duplicates), then times ``tell`` on the same fitness from the same saved state, and the hit sampling
of that generation's size (about 650 mutated policies of 10,115 parameters at m_p = 0.6, m_f = 0.15) two ways: one
uniform per parameter and ``nonzero`` (the plain Bernoulli mask), and geometric skipping
(``operators._hit_positions``, what ``tell`` uses); plus the ~1 M normal draws of the noise. Min and median ms.
"""

from __future__ import annotations

import argparse
import copy

import torch
from _timing import timeit  # benchmarks/_timing.py (scripts run from benchmarks/)

from daim_torchrl.algorithms import CCEA, CCEAConfig
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.operators import _hit_positions
from daim_torchrl.rollout import evaluate_teams


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    algo = CCEA(CCEAConfig(mainland=MainlandConfig(population_size=100, num_elites=10)))
    mainland = algo.mainland
    for _ in range(4):
        teams = mainland.ask()
        phi = evaluate_teams(algo.env, mainland.pools, teams, record_trajectories=False)["phi"]
        mainland.tell(phi)
    mainland.ask()
    saved = copy.deepcopy(mainland.state_dict())

    def tell() -> None:
        mainland.load_state_dict(copy.deepcopy(saved))
        mainland._asked = True  # the saved state is between ask and tell
        mainland.tell(phi)

    def restore_only() -> None:
        mainland.load_state_dict(copy.deepcopy(saved))

    cfg = mainland.config
    k = round(cfg.mutation_prob * (cfg.population_size - cfg.num_elites) * teams.team_size)
    P = mainland.pools[0].num_params
    g = torch.Generator().manual_seed(0)
    cpu = torch.device("cpu")
    m = round(k * P * cfg.mutation_frac)
    rows = {
        "tell (minus restoring the state)": None,
        f"hits, one uniform per parameter + nonzero ({k} x {P})": lambda: (
            torch.rand(k * P, generator=g) < cfg.mutation_frac
        ).nonzero(),
        f"hits, geometric skipping ({k} x {P})": lambda: _hit_positions(k * P, cfg.mutation_frac, g, cpu),
        f"noise, {m:,} normal draws": lambda: torch.randn(m, generator=g),
    }
    t_min, t_med = timeit(tell, args.repeats)
    r_min, r_med = timeit(restore_only, args.repeats)
    print(f"# {cfg.population_size} teams x {teams.team_size} slots, {args.threads} threads, torch {torch.__version__}")
    print(f"{'':>58} | {'min ms':>7} | {'median ms':>9}")
    for name, fn in rows.items():
        lo, mid = (t_min - r_min, t_med - r_med) if fn is None else timeit(fn, args.repeats)
        print(f"{name:>58} | {lo:7.1f} | {mid:9.1f}")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
