"""Scoring a run's teams on fresh episodes, apart from training.

A team's single-episode phi depends on that episode's spawns and observation radii: the best of many episodes
is a lucky draw, not what the team scores. :func:`evaluate_elites` plays each of a run's final elite teams
(``Algorithm.elite_teams()``, best first) for ``episodes`` fresh episodes on the run's map, in an env of its own
seeded by ``seed``: the run's training envs, generators and frame count are not touched, and the same ``seed``
gives every method the same spawns.
"""

from __future__ import annotations

import dataclasses

import torch

from daim_torchrl import keys
from daim_torchrl.envs import MiningEnv
from daim_torchrl.rollout import evaluate_teams

#: The evaluation env's seed: one value for every method and run, apart from every training seed.
EVAL_SEED = 1_000_003


@torch.no_grad()
def evaluate_elites(algorithm, *, episodes: int = 64, seed: int = EVAL_SEED, max_envs: int = 4096) -> torch.Tensor:
    """``(n,)`` each final elite team's mean phi over ``episodes`` fresh episodes, in the elites' order (best
    first by the run's own ranking); empty before the run's first generation.

    Args:
        algorithm: a run (``Algorithm`` with ``elite_teams()``, ``env`` and ``env_config``).
        episodes: fresh episodes per team.
        seed: the evaluation env's seed.
        max_envs: at most this many episodes per batched env call (teams are split into chunks).

    Raises:
        ValueError: ``episodes < 1`` or ``max_envs < episodes``.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if max_envs < episodes:
        raise ValueError(f"max_envs={max_envs} must be >= episodes={episodes}")
    elite = algorithm.elite_teams()
    if elite is None:
        return torch.zeros(0)
    pools, teams = elite
    per_call = max(1, max_envs // episodes)
    config = dataclasses.replace(algorithm.env_config)
    phis = []
    for start in range(0, teams.num_teams, per_call):
        chunk = teams[start : start + per_call]
        env = MiningEnv(config, num_envs=chunk.num_teams * episodes, device=pools[0].device, seed=seed + start)
        env.set_layout(algorithm.env.layout)
        phis.append(evaluate_teams(env, pools, chunk, episodes_per_team=episodes)[keys.PHI].cpu())
    return torch.cat(phis)


__all__ = ["EVAL_SEED", "evaluate_elites"]
