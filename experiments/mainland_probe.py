"""What the mainland alone finds, and what its best team does (issue 11's diagnosis).

    python experiments/mainland_probe.py --problem cm --seed 0 --frames 1M
    python experiments/mainland_probe.py --problem cim --seed 0 --frames 1M --obs-norm std --init-scale 2

Runs the mainland alone (CCEA at the ``ccea_fixes`` settings: population 50, 5 elites, class-block crossover, one
policy per class and team, ties broken by ore transitions; slot s of class s % 3, one thread) for a frame budget,
then replays its best team on 50 episodes and prints one JSON line: the best phi (running max), the replayed
mean phi, the agents' speed (mean of max(|dx|, |dy|)), the share of steps they fire, f_i per class, and how much
their movement depends on the ore features against the teammates' features (mean |change| of (dx, dy) when that
block of the observation is replaced by its mean over the episodes).

``--obs-norm std`` puts a fixed per-feature normalisation in front of the policies, ``(obs - mean) / std`` of the
initial population's states (the statistics TorchRL's ``ObservationNorm.init_stats`` takes; the env and its rules
are unchanged, and the first rollout's frames count). An algorithm probe, not a library option.
"""

from __future__ import annotations

import argparse
import json

import torch

from daim_torchrl import keys
from daim_torchrl.envs import make_env
from daim_torchrl.mainland import Mainland, MainlandConfig
from daim_torchrl.operators import tie_break_keys
from daim_torchrl.policies import ActorConfig, gather_slots
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.seeding import split_seeds
from daim_torchrl.teams import TeamBatch

PROBLEMS = {"cim": "common_interest_mining", "cm": "cooperative_mining"}
POPULATION = 50


class NormalizedObservations:
    """The env as ``evaluate_teams`` uses it, with ``(obs - loc) / scale`` on every observation it returns."""

    def __init__(self, env, loc: torch.Tensor, scale: torch.Tensor) -> None:
        self._env, self._loc, self._scale = env, loc, scale

    def __getattr__(self, name):
        return getattr(self._env, name)

    def reset(self, *args, **kwargs):
        td = self._env.reset(*args, **kwargs)
        td.set(keys.OBSERVATION, (td.get(keys.OBSERVATION) - self._loc) / self._scale)
        return td

    def step_tensors(self, action):
        out = self._env.step_tensors(action)
        return out._replace(observation=(out.observation - self._loc) / self._scale)


def observation_stats(env, pools, teams) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Per-feature mean and std (floored at 0.01) of the valid states of one rollout of ``teams``, and its frames."""
    first = evaluate_teams(env, pools, teams)
    traj = first[keys.TRAJECTORIES]
    states = traj[keys.OBSERVATION][traj[keys.VALID]]
    return states.mean(0), states.std(0).clamp(min=1e-2), int(first[keys.FRAMES].sum())


def frames_arg(text: str) -> int:
    text = text.strip().lower()
    scale = {"k": 1_000, "m": 1_000_000}.get(text[-1:], 1)
    return int(float(text[:-1] if scale > 1 else text) * scale)


def best_team_report(env, mainland: Mainland) -> dict:
    """Replay the best elite team on ``POPULATION`` episodes: phi, speed, firing, f_i, feature dependence."""
    best = mainland.elites[:1]
    teams = TeamBatch(best.classes.expand(POPULATION, -1).clone(), best.policy_ids.expand(POPULATION, -1).clone())
    result = evaluate_teams(env, mainland.pools, teams)
    traj = result[keys.TRAJECTORIES]
    valid, action = traj[keys.VALID], traj[keys.ACTION]
    policies = gather_slots(mainland.pools, teams.classes, teams.policy_ids)
    obs = traj[keys.OBSERVATION][:, 0].permute(2, 0, 1, 3)  # (T, teams, S, obs_dim)
    steps = valid[:, 0].permute(2, 0, 1)
    base = policies(obs)

    def dependence(block: slice) -> float:
        probe = obs.clone()
        probe[..., block] = obs[..., block].mean((0, 1, 2), keepdim=True)
        return float((policies(probe) - base)[..., :2].abs().mean(-1)[steps].mean())

    return {
        "replayed_phi_mean": float(result[keys.PHI].mean()),
        "speed": float(action[..., :2].abs().amax(-1)[valid].mean()),
        "fire": float((action[..., 2] > 0).float()[valid].mean()),
        "class_fitness": [round(float(c), 2) for c in result[keys.CLASS_FITNESS].mean(0)],
        "move_change_ore_features": dependence(slice(12, None)),
        "move_change_agent_features": dependence(slice(0, 12)),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", choices=sorted(PROBLEMS), default="cm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=frames_arg, default=1_000_000)
    parser.add_argument("--obs-norm", choices=("none", "std"), default="none")
    parser.add_argument("--init-scale", type=float, default=1.0)
    parser.add_argument("--mutation-std", type=float, default=0.02)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    seeds = split_seeds(args.seed, ("env", "mainland", "stats"))
    env = make_env(PROBLEMS[args.problem], num_envs=POPULATION, seed=seeds["env"], coupling=3)
    cfg = MainlandConfig(population_size=POPULATION, num_elites=5, crossover="class_blocks",
                         mutation_unit="team_policy", init_scale=args.init_scale, mutation_std=args.mutation_std)
    mainland = Mainland.random(cfg, ActorConfig(obs_dim=env.config.obs_dim), [s % 3 for s in range(env.team_size)],
                               shared_init=True, generator=torch.Generator().manual_seed(seeds["mainland"]))
    frames = 0
    if args.obs_norm == "std":
        loc, scale, frames = observation_stats(env, mainland.pools, mainland.population)
        env = NormalizedObservations(env, loc, scale)
    best = 0.0
    while frames < args.frames:
        result = evaluate_teams(env, mainland.pools, mainland.ask(), record_trajectories=False)
        told = mainland.tell(result[keys.PHI], tie_break=tie_break_keys(result, "transitions"))
        frames += int(result[keys.FRAMES].sum())
        best = max(best, told.best_phi)
    report = {"problem": args.problem, "seed": args.seed, "frames": frames, "obs_norm": args.obs_norm,
              "init_scale": args.init_scale, "mutation_std": args.mutation_std, "best_phi": best,
              **best_team_report(env, mainland)}
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
