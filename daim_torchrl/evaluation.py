"""Scoring a run's teams on fresh episodes, apart from training: the evaluation protocol of every method.

A team's single-episode phi depends on that episode's spawns and observation radii: the best of many episodes
is a lucky draw, not what the team scores. :func:`evaluate_elites` plays each of a run's elite teams
(``Algorithm.elite_teams()``, best first: the top of the method's own latest ranking) for ``episodes`` fresh
episodes on the run's map, in an env of its own seeded by ``seed``: the run's training envs, generators and frame
count are not touched, and the same ``seed`` gives every method the same spawns. :class:`ChampionEval` does it
during a run, every ``every`` frames and at the end; its ``eval/phi`` (the champion's mean phi, the first elite's)
is the headline metric of the comparisons.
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
    phis = []
    for start in range(0, teams.num_teams, per_call):
        chunk = teams[start : start + per_call]
        env = fresh_env(algorithm, chunk.num_teams * episodes, seed=seed + start, device=pools[0].device)
        phis.append(evaluate_teams(env, pools, chunk, episodes_per_team=episodes)[keys.PHI].cpu())
    return torch.cat(phis)


def fresh_env(algorithm, num_envs: int, *, seed: int = EVAL_SEED, device=None) -> MiningEnv:
    """A ``num_envs``-row env of the run's problem on the run's map (``algorithm.env.layout``), seeded ``seed``:
    the evaluation's episodes, drawn apart from every training env."""
    env = MiningEnv(dataclasses.replace(algorithm.env_config), num_envs=num_envs,
                    device=device if device is not None else algorithm.env.device, seed=seed)
    env.set_layout(algorithm.env.layout)
    return env


class ChampionEval:
    """Evaluates a run's elite teams on fresh episodes (:func:`evaluate_elites`) when its frames reach the next
    multiple of ``every``, checked at iteration ends.

    Args:
        every: frames between evaluations (an evaluation is due at the first iteration end at or past each
            multiple); 0: only when called directly.
        episodes: fresh episodes per elite team (64: a standard error of at most 0.5 / 8 = 0.0625 for a phi in
            [0, 1], about 0.02-0.04 for the observed spreads).
        seed: the evaluation env's seed.
        start: the run's frames when the evaluator is made (a resumed run: its evaluations up to there are done).

    Attributes:
        latest: the last evaluation's ``eval/phi``, or None.
    """

    def __init__(self, every: int = 0, *, episodes: int = 64, seed: int = EVAL_SEED, start: int = 0) -> None:
        if isinstance(every, bool) or not isinstance(every, int) or every < 0:
            raise ValueError(f"every must be an integer >= 0, got {every!r}")
        self.every, self.episodes, self.seed = every, episodes, seed
        self.latest: float | None = None
        #: Frames of the last evaluation, or None; ``start`` (a resumed run's frames) counts as evaluated.
        self.last_frames: int | None = None
        self._start = int(start)

    def due(self, algorithm) -> bool:
        """Whether ``algorithm.frames`` reached a multiple of ``every`` (above ``start``) not evaluated yet."""
        if self.every == 0:
            return False
        done = self._start if self.last_frames is None else self.last_frames
        return algorithm.frames // self.every > done // self.every

    def state_dict(self) -> dict:
        """Where the schedule stands (the last evaluation's frames and phi), for a checkpoint: a resumed run then
        evaluates at the iteration ends the uninterrupted run does, a milestone crossed before the checkpoint
        included."""
        return {"start": self._start, "last_frames": self.last_frames, "latest": self.latest}

    def load_state_dict(self, state: dict) -> None:
        """Continue the schedule of :meth:`state_dict`."""
        self._start, self.last_frames, self.latest = int(state["start"]), state["last_frames"], state["latest"]

    def __call__(self, algorithm) -> dict[str, float]:
        """``{"eval/phi", "eval/elite_mean", "eval/elite_best", "eval/episodes"}`` of the run's elite teams now
        (empty before its first generation)."""
        phi = evaluate_elites(algorithm, episodes=self.episodes, seed=self.seed)
        self.last_frames = int(algorithm.frames)
        if phi.numel() == 0:
            return {}
        self.latest = float(phi[0])
        return {"eval/phi": self.latest, "eval/elite_mean": float(phi.mean()), "eval/elite_best": float(phi.max()),
                "eval/episodes": float(self.episodes)}


__all__ = ["EVAL_SEED", "ChampionEval", "evaluate_elites"]
