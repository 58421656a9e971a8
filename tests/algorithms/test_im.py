"""IM's defining mechanisms (issue 13): the islands learn from their own rollouts only, never from the mainland's
experience; their actors and mutations of them migrate into the mainland every iteration; a stop between
generations resumes exactly; bad configs are named."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import IM, IMConfig
from daim_torchrl.algorithms import im as im_module
from daim_torchrl.algorithms.base import StopRequested
from daim_torchrl.config import ConfigError
from daim_torchrl.learners import PPOConfig
from daim_torchrl.mainland import MainlandConfig

P, K, R = 6, 2, 3


def tiny(**overrides) -> IM:
    base = dict(mainland=MainlandConfig(population_size=P, num_elites=2), generations=2, island_rollouts=R,
                migrants=K, ppo=PPOConfig(epochs=1, minibatch_size=64))
    return IM(IMConfig(**{**base, **overrides}))


def test_the_islands_never_read_mainland_experience(monkeypatch):
    """Every PPO update gets exactly its class's slots of the islands' own rollouts (one call, on the island env),
    step for step: nothing of the mainland's episodes enters it."""
    algo = tiny()
    rollouts, updates = [], []
    original = im_module.evaluate_learners

    def spy(env, *args, **kwargs):
        result = original(env, *args, **kwargs)
        rollouts.append((env, result))
        return result

    monkeypatch.setattr(im_module, "evaluate_learners", spy)
    group_update = algo.learner_group.update

    def spy_update(learners, episodes, *args, **kwargs):
        updates.extend(ep.clone() for ep in episodes)
        return group_update(learners, episodes, *args, **kwargs)

    monkeypatch.setattr(algo.learner_group, "update", spy_update)
    algo.step()
    assert len(rollouts) == 1 and rollouts[0][0] is algo.island_env
    trajectories = rollouts[0][1][keys.TRAJECTORIES][:, 0]  # (R, S, T)
    composition = algo._composition
    assert len(updates) == int(torch.unique(composition).numel())
    for c, episodes in zip(torch.unique(composition).tolist(), updates, strict=True):
        expected = trajectories[:, composition == c].reshape(-1, trajectories.shape[-1])
        for key in (keys.OBSERVATION, keys.ACTION, keys.NEXT_AGENT_REWARD, keys.VALID):
            assert torch.equal(episodes.get(key), expected.get(key))


def test_island_actors_and_their_mutations_migrate_every_iteration():
    algo = tiny()
    classes = algo._composition
    for iteration in range(2):
        algo.step()
        actors = [learner.actor_flat() for learner in algo.learners]  # after this iteration's PPO update
        migrants = algo.mainland.population[P - K :]
        assert torch.equal(migrants.classes, classes.expand(K, -1))
        for c in torch.unique(classes).tolist():
            slots = classes == c
            first = algo.mainland.pools[c].get_flat(migrants.policy_ids[0][slots])
            assert torch.equal(first, actors[c].expand(int(slots.sum()), -1))
            mutant = algo.mainland.pools[c].get_flat(migrants.policy_ids[1][slots])
            assert not torch.equal(mutant[0], actors[c])
            assert (mutant[0] != actors[c]).float().mean() < 0.5  # a perturbation of a fraction of the weights
        lineage = algo.mainland.lineage
        n = int(torch.unique(classes).numel())
        assert len(lineage.uids_of("island_pg")) == n * (iteration + 1)
        assert len(lineage.uids_of("island_mutation")) == n * (K - 1) * (iteration + 1)
    metrics = algo.step()
    assert 0 <= metrics["diag/migrant_best_rank"] < P
    assert {"island/phi_mean", "island/refiner/rd_mean", "diag/migration/refiner/from_island"} <= set(metrics)


def test_a_stop_between_generations_resumes_exactly(tmp_path):
    from daim_torchrl.algorithms import load_checkpoint, save_checkpoint

    whole = tiny()
    expected = [whole.step() for _ in range(2)]
    cut = tiny()
    cut.step()
    calls = iter([True])
    cut.should_stop = lambda: next(calls, False)
    with pytest.raises(StopRequested):
        cut.step()
    assert cut.mid_iteration
    save_checkpoint(tmp_path / "checkpoint.pt", cut)
    resumed = tiny()
    load_checkpoint(tmp_path / "checkpoint.pt", resumed)
    assert resumed.step() == expected[1] and resumed.frames == whole.frames


def test_bad_configs_are_named():
    with pytest.raises(ConfigError, match="migrants"):
        IMConfig(mainland=MainlandConfig(population_size=6, num_elites=2), migrants=5)
    with pytest.raises(ConfigError, match="island_rollouts"):
        IMConfig(island_rollouts=0)
