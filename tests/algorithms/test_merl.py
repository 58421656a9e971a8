"""MERL's defining mechanisms (issue 13): the learners read every rollout's experience, mainland's included; their
team is migrated into the population every generation; their rollouts' frames count; bad configs are named."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import MERL, MERLConfig
from daim_torchrl.config import ConfigError
from daim_torchrl.mainland import MainlandConfig

P, E, R = 4, 2, 3


def tiny(**overrides) -> MERL:
    base = dict(mainland=MainlandConfig(population_size=P, num_elites=2), episodes_per_team=E, learner_rollouts=R,
                burn_in=64, grad_steps_per_frame=0.01)
    return MERL(MERLConfig(**{**base, **overrides}))


def test_the_learners_team_is_migrated_every_generation():
    algo = tiny()
    classes = torch.as_tensor(algo.env.config.default_classes)
    first = [learner.actor_flat() for learner in algo.learners]
    for generation in range(3):
        played = [learner.actor_flat() for learner in algo.learners]  # the actors of this generation's pg rollouts
        algo.step()
        last = algo.mainland.population[P - 1 :]  # the next population's last team
        assert torch.equal(last.classes[0], classes)
        for c, flat in enumerate(played):
            ids = last.policy_ids[0][classes == c]
            assert torch.equal(algo.mainland.pools[c].get_flat(ids), flat.expand(ids.numel(), -1))
        assert len(algo.lineage.uids_of("learner")) == 3 * (generation + 1)  # one migrant per class and generation
    for learner, flat in zip(algo.learners, first, strict=True):  # ... and trained in between
        assert learner.num_updates >= 2 and not torch.equal(learner.actor_flat(), flat)


def test_the_learners_read_the_mainlands_experience_and_their_own():
    """After one generation each class's buffer holds one row per valid step of each class slot, of both the
    mainland's episodes and the learners' episodes; the mainland's rows are in it."""
    algo = tiny(burn_in=10**9)  # no update: the buffers as filled
    captured = {}
    original = algo.buffers.extend

    def extend(trajectories):
        captured.setdefault("all", []).append(trajectories.clone())
        return original(trajectories)

    algo.buffers.extend = extend
    algo.step()
    mainland, learners = captured["all"]
    for c in range(3):
        expected = sum(int((t.get(keys.VALID) & (t.get(keys.AGENT_CLASS) == c)).sum()) for t in (mainland, learners))
        assert len(algo.buffers[c]) == expected
        stored = algo.buffers[c].storage.get(torch.arange(len(algo.buffers[c])))[keys.OBSERVATION]
        mask = mainland.get(keys.VALID) & (mainland.get(keys.AGENT_CLASS) == c)
        mainland_rows = mainland.get(keys.OBSERVATION)[mask]
        assert mainland_rows.shape[0] > 0
        assert torch.equal(stored[: mainland_rows.shape[0]], mainland_rows)  # the mainland's come first


def test_frames_count_the_mainland_and_the_learners_rollouts():
    """Random teams never finish (phi < 1), so every episode lasts max_steps: (P E + R) x max_steps frames."""
    algo = tiny()
    metrics = algo.step()
    steps = algo.env.config.max_steps
    assert metrics["mainland/best_phi"] < 1.0
    assert algo.frames == (P * E + R) * steps


def test_td3_steps_follow_grad_steps_per_frame_after_burn_in():
    algo = tiny(grad_steps_per_frame=0.013, burn_in=1)
    algo.step()
    frames = algo.frames
    assert [learner.num_updates for learner in algo.learners] == [int(0.013 * frames)] * 3


def test_the_learners_play_the_mainlands_map():
    algo = tiny()
    mine, theirs = algo.learner_env.layout, algo.env.layout
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    other = MERL(MERLConfig(seed=1, mainland=MainlandConfig(population_size=P, num_elites=2), learner_rollouts=R))
    assert not torch.equal(other.env.layout["position"], theirs["position"])  # the map is the seed's: not vacuous


def test_bad_configs_name_the_field():
    with pytest.raises(ConfigError, match=r"mainland\.num_elites"):
        MERLConfig(mainland=MainlandConfig(population_size=4, num_elites=4))
    with pytest.raises(ConfigError, match="learner_rollouts"):
        MERLConfig(learner_rollouts=0)
    with pytest.raises(ConfigError, match="grad_steps_per_frame"):
        MERLConfig(grad_steps_per_frame=-1.0)
