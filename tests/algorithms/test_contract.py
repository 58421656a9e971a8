"""The contract every registered algorithm keeps (issue 13): two tiny iterations, an exact resume from a checkpoint,
every env step of every rollout counted as a frame, and the core metric names the harness reads."""

from __future__ import annotations

import pytest

from daim_torchrl.algorithms import ALGORITHMS, load_checkpoint, save_checkpoint
from daim_torchrl.config import apply_overrides

#: Tiny overrides per registered algorithm; a new algorithm without an entry fails test_every_algorithm_has_a_tiny_config.
TINY = {
    "ccea": {"mainland": {"population_size": 6, "num_elites": 2}},
    "daim": {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 1,
             "island": {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
                        "product_episodes": 1, "explore": {"rollouts": 2}},
             "eav_states": 16, "replay": {"capacity": 2000, "episode_capacity": 64}},
    "merl": {"mainland": {"population_size": 4, "num_elites": 2}, "episodes_per_team": 2, "learner_rollouts": 3,
             "burn_in": 64, "grad_steps_per_frame": 0.01, "replay": {"capacity": 5000, "batch_size": 32}},
    "im": {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 1, "island_rollouts": 2, "migrants": 2,
           "ppo": {"epochs": 1, "minibatch_size": 64}},
    "mrl": {"islands": 2, "episodes_per_island": 2, "species_per_class": 2, "ppo": {"epochs": 1, "minibatch_size": 64}},
    "learners_team": {"episodes": 2, "updates": 3, "random_frames": 100, "replay": {"capacity": 2000, "batch_size": 32}},
}
#: Metric names every algorithm's step returns (``recipes/compare.py`` and the plots read them).
CORE_METRICS = {"frames", "iteration", "mainland/best_phi", "mainland/best_phi_so_far"}


def make(name: str, seed: int = 0):
    algo_cls, config_cls = ALGORITHMS[name]
    return algo_cls(apply_overrides(config_cls(), {**TINY[name], "seed": seed}))


def test_every_algorithm_has_a_tiny_config():
    assert set(TINY) == set(ALGORITHMS)


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_two_iterations_resume_exactly(name, tmp_path):
    """4 steps in one go equal 2 steps, a checkpoint, a fresh instance loaded from it, and 2 more steps."""
    whole = make(name)
    metrics_whole = [whole.step() for _ in range(4)]
    first = make(name)
    for _ in range(2):
        first.step()
    save_checkpoint(tmp_path / "checkpoint.pt", first)
    second = make(name)
    load_checkpoint(tmp_path / "checkpoint.pt", second)
    metrics_resumed = [second.step() for _ in range(2)]

    def steady(m):  # wall-clock timings are not reproducible
        return {k: v for k, v in m.items() if not k.startswith("time/")}

    assert [steady(m) for m in metrics_resumed] == [steady(m) for m in metrics_whole[2:]]
    assert second.frames == whole.frames and second.best_phi == whole.best_phi
    assert CORE_METRICS <= set(metrics_whole[-1]), CORE_METRICS - set(metrics_whole[-1])


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_every_env_step_of_every_rollout_is_a_frame(name, rollout_frames):
    """``algorithm.frames`` equals the team-steps of every ``evaluate_teams`` call the algorithm made (mainland,
    islands, learners): no rollout goes uncounted."""
    algo = make(name)
    for _ in range(2):
        algo.step()
    assert rollout_frames and algo.frames == sum(rollout_frames)
