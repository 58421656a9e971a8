"""Ask/tell islands: the ES of several islands in one env call per step (``island.run_searches``) is
the island's own search on the same episodes, every candidate plays with its own island's team-mates, and DA-IM's
``island_batching`` counts its frames and resumes exactly."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl.algorithms import DAIM, DAIMConfig, load_checkpoint, save_checkpoint
from daim_torchrl.config import apply_overrides
from daim_torchrl.envs import MiningEnv
from daim_torchrl.island import EliteContext, Island, run_searches
from daim_torchrl.island import search as search_module
from tests.test_island import setup

pytestmark = pytest.mark.usefixtures("one_thread")


def fitted(seed=0, Z=4, es_steps=3):
    m, island = setup(seed, Z=Z, es_steps=es_steps)
    island.behavior.fit(island.episode_store.episodes(0))
    return m, island


def test_one_search_run_batched_is_the_islands_own_search():
    """With one island and an env in the state of the island's own ES env, run_searches gives theta^n and the
    novelty of Island.diversity_search bit for bit (the merged pools and teams are the island's)."""
    m, a = fitted()
    _, b = fitted()
    context = EliteContext(m.elites, m.pools)
    theta = a.learner.actor_flat()
    expected, metrics = a.diversity_search(theta, context)
    env = MiningEnv(b.es_env.config, num_envs=b.config.es.num_perturbations, seed=123)
    env.set_layout(b.es_env.layout)
    env.set_rng_state(b.es_env.get_rng_state())
    search = b.start_search(theta, context)
    run_searches([search], env)
    got, got_metrics = search.result()
    assert torch.equal(got, expected) and got_metrics == metrics and a.frames == b.frames > 0


def test_every_candidate_plays_with_its_own_islands_team_mates(monkeypatch):
    m, first = fitted()
    islands = [first] + [Island(cls, first.config, actor=first.actor, env_config=first.es_env.config,
                                replay=first.replay, episodes=first.episode_store, lineage=m.lineage, seed=cls)
                         for cls in (1, 2)]
    for island in islands[1:]:
        island.behavior.fit(island.episode_store.episodes(island.class_index))
    context = EliteContext(m.elites, m.pools)
    searches = [i.start_search(i.learner.actor_flat(), context) for i in islands]
    calls = []
    original = search_module.evaluate_teams

    def spy(env, pools, teams, **kwargs):
        calls.append((pools, teams))
        return original(env, pools, teams, **kwargs)

    monkeypatch.setattr(search_module, "evaluate_teams", spy)
    env = MiningEnv(first.es_env.config, num_envs=12, seed=0)
    run_searches(searches, env)
    assert len(calls) == first.config.num_es_steps
    pools, teams = calls[-1]  # the last ES step: every search's last asked candidates in their own teams
    row = 0
    for search in searches:
        for t in range(search.teams.num_teams):
            for s in range(search.teams.team_size):
                c = int(search.teams.classes[t, s])
                assert int(teams.classes[row, s]) == c
                merged = pools[c].get_flat(teams.policy_ids[row, s].reshape(1))
                assert torch.equal(merged, search.pools[c].get_flat(search.teams.policy_ids[t, s].reshape(1)))
            row += 1
    assert row == teams.num_teams == 12
    for search in searches:
        assert search.done and search.island.frames > 0


TINY = {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 1,
        "island_batching": True, "eav_states": 16, "replay": {"capacity": 2000, "episode_capacity": 64},
        "island": {"num_updates": 2, "es_steps": 2, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
                   "product_episodes": 1}}


def test_daim_island_batching_counts_its_frames_and_resumes_exactly(tmp_path, rollout_frames):
    whole = DAIM(apply_overrides(DAIMConfig(), TINY))
    metrics = [whole.step() for _ in range(2)]
    assert whole.frames == sum(rollout_frames)
    assert "time/islands/es" in metrics[-1] and "island/refiner/es_novelty" in metrics[-1]
    first = DAIM(apply_overrides(DAIMConfig(), TINY))
    first.step()
    save_checkpoint(tmp_path / "checkpoint.pt", first)
    second = DAIM(apply_overrides(DAIMConfig(), TINY))
    load_checkpoint(tmp_path / "checkpoint.pt", second)

    def steady(m):
        return {k: v for k, v in m.items() if not k.startswith("time/")}

    assert steady(second.step()) == steady(metrics[1])
