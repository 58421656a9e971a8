"""Probe: DA-IM (``daim_fixes``) with a fixed observation normalisation in front of every policy (issue 11).

    python experiments/obs_norm_daim.py --problem cim --seed 0 --frames 1M --mutation-std 0.05 --out runs/obsnorm

Every observation every rollout returns (mainland, ES candidates, theta^pg's episodes, product evaluations) becomes
``(obs - mean) / std``, the per-feature statistics of one rollout of a random initial population (as
``experiments/mainland_probe.py --obs-norm std``), so R_i, the behavior spaces and every policy see the normalised
observation. The env's rules are unchanged. Done by wrapping ``MiningEnv.reset`` and ``MiningEnv.step_tensors``
for this process only (a probe, not a library option). The statistics' rollout (50 teams x 50 steps = 2,500
frames) is not in the run's frame count. Prints the run directory's best phi (running max) as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mainland_probe import PROBLEMS, frames_arg, observation_stats

from daim_torchrl import keys
from daim_torchrl.algorithms import PRESETS
from daim_torchrl.config import merge
from daim_torchrl.envs import MiningEnv, make_env
from daim_torchrl.logging import METRICS_CSV, read_metrics
from daim_torchrl.mainland import Mainland, MainlandConfig
from daim_torchrl.policies import ActorConfig
from daim_torchrl.recipe import run_recipe
from daim_torchrl.seeding import split_seeds


def random_population_stats(problem: str, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-feature mean and std (floored at 0.01) of one rollout of 50 random teams (one policy per class)."""
    seeds = split_seeds(seed, ("env", "mainland", "stats"))
    env = make_env(PROBLEMS[problem], num_envs=50, seed=seeds["env"], coupling=3)
    mainland = Mainland.random(MainlandConfig(population_size=50, num_elites=5), ActorConfig(obs_dim=env.config.obs_dim),
                               [s % 3 for s in range(env.team_size)], shared_init=True,
                               generator=torch.Generator().manual_seed(seeds["stats"]))
    loc, scale, _ = observation_stats(env, mainland.pools, mainland.population)
    return loc, scale


def normalise_observations(loc: torch.Tensor, scale: torch.Tensor) -> None:
    """Wrap ``MiningEnv.reset`` and ``step_tensors`` (this process) so every observation is normalised."""
    reset, step = MiningEnv.reset, MiningEnv.step_tensors

    def normalised_reset(self, *args, **kwargs):
        td = reset(self, *args, **kwargs)
        td.set(keys.OBSERVATION, (td.get(keys.OBSERVATION) - loc.to(td.device)) / scale.to(td.device))
        return td

    def normalised_step(self, action):
        out = step(self, action)
        return out._replace(observation=(out.observation - loc.to(action.device)) / scale.to(action.device))

    MiningEnv.reset, MiningEnv.step_tensors = normalised_reset, normalised_step


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", choices=sorted(PROBLEMS), default="cim")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=frames_arg, default=1_000_000)
    parser.add_argument("--mutation-std", type=float, default=0.02)
    parser.add_argument("--out", default="runs/obs_norm_daim")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    normalise_observations(*random_population_stats(args.problem, args.seed))
    data = merge(PRESETS["daim_fixes"], {
        "env": {"name": PROBLEMS[args.problem]}, "mainland": {"mutation_std": args.mutation_std},
        "seed": args.seed, "max_frames": args.frames, "threads": 1, "progress": False, "plots": False,
        "out_dir": args.out, "name": f"{args.problem}_std{args.mutation_std:g}", "resume": "auto",
    })
    run_dir = run_recipe("daim", data)
    rows = [r for r in read_metrics(run_dir / METRICS_CSV) if r.get("mainland/best_phi_so_far") not in (None, "")]
    report = {"problem": args.problem, "seed": args.seed, "mutation_std": args.mutation_std, "run": str(run_dir),
              "frames": float(rows[-1]["frames"]), "best_phi": max(float(r["mainland/best_phi_so_far"]) for r in rows)}
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
