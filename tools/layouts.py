"""The ore map each run seed draws: kinds, values and positions, and the pairs of seeds whose maps nearly match.

    python tools/layouts.py --problems cim_c3,cm_c3 --seeds 10-14

A run's map is drawn by its env from the run seed's "env" child seed (``seeding.split_seeds``: the first component
of DA-IM, CCEA, MERL, MRL and the learners' team, so they play one map on one seed; IM's CCEA splits its own
"mainland" seed again, so IM's map differs) and does not depend on the coupling. Prints one
line per problem and seed (each ore as ``kind:value@(x,y)``, and how far from the world centre, where the agents
spawn, the farthest ore of the highest value lies), then the pairs of seeds with the same kind at every ore index whose ore positions differ
by at most ``--near`` world units (``world_size`` is 100 in both problems).
"""

from __future__ import annotations

import argparse
import itertools
import sys

import torch

from daim_torchrl.compare.plan import parse_problem, parse_seeds
from daim_torchrl.config import ConfigError
from daim_torchrl.envs.registry import EnvConfig
from daim_torchrl.seeding import split_seeds


def layout(problem: str, seed: int) -> dict[str, torch.Tensor]:
    """The map of run seed ``seed`` on ``problem`` (``cim_c3``): ``position`` (K, 2), ``kind`` (K,), ``value`` (K,)
    and ``distance`` (K,), each ore's distance from the world centre (agents spawn within ``spawn_radius`` of it)."""
    found = parse_problem(problem)
    env = EnvConfig(name=found.env_name, coupling=found.coupling).make(1, device="cpu",
                                                                        seed=split_seeds(seed, ("env",))["env"])
    out = {k: v.squeeze(0) for k, v in env.layout.items()}
    out["distance"] = (out["position"] - env.config.world_size / 2).norm(dim=-1)
    return out


def near_pairs(maps: dict[int, dict[str, torch.Tensor]], near: float) -> list[tuple[int, int, float]]:
    """(seed a, seed b, largest ore distance) of the pairs with equal kinds whose ores lie within ``near``."""
    out = []
    for a, b in itertools.combinations(sorted(maps), 2):
        if torch.equal(maps[a]["kind"], maps[b]["kind"]):
            gap = float((maps[a]["position"] - maps[b]["position"]).norm(dim=-1).max())
            if gap <= near:
                out.append((a, b, gap))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", default="cim_c3", help="comma-separated, as compare.py's problems=")
    parser.add_argument("--seeds", type=parse_seeds, default=list(range(10, 15)))
    parser.add_argument("--near", type=float, default=3.0, help="world units (default 3)")
    args = parser.parse_args(argv)
    try:
        problems = [p for p in args.problems.split(",") if p]
        for problem in problems:
            maps = {seed: layout(problem, seed) for seed in args.seeds}
            for seed, m in maps.items():
                ores = " ".join(f"{int(k)}:{v:g}@({x:.1f},{y:.1f})" for k, v, (x, y) in
                                zip(m["kind"].tolist(), m["value"].tolist(), m["position"].tolist(), strict=True))
                top = m["value"] == m["value"].max()
                print(f"{problem} seed {seed}: {ores}; farthest value-{float(m['value'].max()):g} ore "
                      f"{float(m['distance'][top].max()):.1f} from the centre")
            for a, b, gap in near_pairs(maps, args.near):
                print(f"{problem}: seeds {a} and {b} draw nearly the same map (same kinds, ores within {gap:.2f})")
    except ConfigError as err:
        parser.error(str(err))
    return 0


if __name__ == "__main__":
    sys.exit(main())
