"""``DAIMConfig.learners_team`` (``algorithms.daim_team.GenerationTeam``): MERL's structure inside DA-IM. After every
mainland generation the islands' learners play as one team, train on R_i, and that team becomes the next
population's last team."""

from __future__ import annotations

import io

import pytest
import torch

from daim_torchrl.algorithms import DAIM
from daim_torchrl.algorithms.base import StopRequested
from daim_torchrl.recipe import parse

pytestmark = pytest.mark.usefixtures("one_thread")
R = 3


def tiny(**over) -> DAIM:
    island = {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
              "product_episodes": 1, "reward": {"transition_bonus": 5.0}}
    data = {"mainland": {"population_size": 6, "num_elites": 2, "mutation_unit": "team_policy",
                         "crossover": "class_blocks"},
            "generations": 3, "island": island, "eav_states": 0,
            "learners_team": {"episodes": R, "updates": 2},
            "replay": {"capacity": 2000, "episode_capacity": 64}, "threads": 1, **over}
    return DAIM(parse("daim", data)[1])


def test_every_generation_migrates_the_learners_team_they_played():
    algo = tiny()
    played, checked = [], []
    original = algo.generation_hooks[0]
    assert original is algo.learners_team  # the first generation hook

    def capture(a, metrics):  # the learners as they enter this generation's learner phase (before its updates)
        played.append([i.learner.actor_flat() for i in algo.islands])
        original(a, metrics)

    algo.generation_hooks[0] = capture

    def hook(a, _metrics):
        last = a.mainland.population[a.config.mainland.population_size - 1 :]
        assert torch.equal(last.classes[0], a.mainland.elites.classes[0])  # the generation's best composition
        for c, flat in enumerate(played[-1]):
            ids = last.policy_ids[0][last.classes[0] == c]
            assert torch.equal(a.mainland.pools[c].get_flat(ids), flat.expand(ids.numel(), -1))
        checked.append(True)

    algo.on_generation(hook)
    algo.step()
    algo.step()
    assert len(checked) == 6 and len(played) == 6
    assert not torch.equal(played[-1][0], played[0][0])  # the learners trained in between
    assert len(algo.lineage.uids_of("learner")) > 0
    metrics = algo.step()
    assert 0.0 <= metrics["diag/generation_learners/phi"] <= 1.0
    assert 0.0 <= metrics["diag/generation_learners/migrant_rank"] <= 5.0
    for name in algo.env.config.class_names:
        if f"diag/migration/{name}/elite_policies" in metrics:
            assert 0 <= metrics[f"diag/migration/{name}/from_learner"] <= metrics[f"diag/migration/{name}/elite_policies"]


def test_the_learners_frames_count(rollout_frames):
    algo, off = tiny(), tiny(learners_team={"episodes": 0})
    algo.step()
    off.step()
    assert algo.frames - off.frames >= 3 * R  # at least one step per learner episode and generation
    assert algo.frames + off.frames == sum(rollout_frames)


def test_resume_inside_an_iteration_is_exact():
    """A checkpoint after the second of three generations resumes to the uninterrupted run's metrics."""
    whole = tiny()
    expected = [whole.step() for _ in range(2)]
    cut = tiny()
    cut.step()
    calls = {"n": 0}

    def stop():
        calls["n"] += 1
        return calls["n"] == 2  # after the second generation of the second iteration

    cut.should_stop = stop
    with pytest.raises(StopRequested):
        cut.step()
    buffer = io.BytesIO()
    torch.save({"state": cut.state_dict(), "frames": cut.frames, "iteration": cut.iteration}, buffer)
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=False)
    resumed = tiny()
    resumed.load_state_dict(saved["state"])
    resumed.frames, resumed.iteration = saved["frames"], saved["iteration"]
    got = resumed.step()

    def steady(m):
        return {k: v for k, v in m.items() if not k.startswith("time/")}

    assert steady(got) == steady(expected[1])


def test_off_by_default_and_checked():
    from daim_torchrl.algorithms import DAIMConfig
    from daim_torchrl.algorithms.daim_team import GenerationTeamConfig
    from daim_torchrl.config import ConfigError, apply_overrides

    assert DAIMConfig().learners_team.episodes == 0 and DAIM(DAIMConfig.daim_paper()).learners_team is None
    with pytest.raises(ConfigError, match=r"^GenerationTeamConfig\.noise: must be a finite number >= 0, got -1\.0$"):
        GenerationTeamConfig(noise=-1.0)
    with pytest.raises(ConfigError, match=r"^GenerationTeamConfig\.episodes: must be an integer >= 0, got -2$"):
        GenerationTeamConfig(episodes=-2)
    with pytest.raises(ConfigError, match=r"^learners_team\.noise: must be a finite number >= 0"):
        apply_overrides(DAIMConfig(), {"learners_team": {"noise": -1.0}})


def test_several_episodes_per_mainland_team_count_their_frames_and_feed_every_episode():
    """episodes_per_team=3: each generation's mainland plays every team 3 times (3x its frames), every episode
    goes to the episode store, and each team's phi is the mean over its episodes (in [0, 1])."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_contract import TINY

    from daim_torchrl import keys
    from daim_torchrl.algorithms import DAIM, DAIMConfig
    from daim_torchrl.config import apply_overrides, merge

    runs = {}
    for E in (1, 3):
        algo = DAIM(apply_overrides(DAIMConfig(), merge(TINY["daim"], {"episodes_per_team": E,
                                                                 "replay": {"episode_capacity": 1000}})))
        algo._mainland(1)
        result = algo._last.result
        runs[E] = (algo.frames, sum(len(algo.episodes[c]) for c in range(3)), result)
    (f1, e1, _), (f3, e3, r3) = runs[1], runs[3]
    assert f3 == 3 * f1 and e3 == 3 * e1
    phi, trajectories = r3[keys.PHI], r3[keys.TRAJECTORIES]
    assert trajectories.shape[:2] == (6, 3) and bool(((phi >= 0) & (phi <= 1)).all())
