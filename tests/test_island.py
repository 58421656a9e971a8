"""Island (Algorithm 4): composition of DDPG, behavior space, archives and ES on tiny settings."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import CCEA, CCEAConfig
from daim_torchrl.behavior import BehaviorConfig
from daim_torchrl.buffers import ClassReplayBuffers, EpisodeStore, ReplayConfig
from daim_torchrl.es import ESConfig
from daim_torchrl.island import EliteContext, Island, IslandConfig, IslandError
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def setup(seed=0, *, num_updates=5, es_steps=3, fill_replay=True, Z=4):
    algo = CCEA(CCEAConfig(mainland=MainlandConfig(population_size=8, num_elites=2), seed=seed))
    m = algo.mainland
    buffers = ClassReplayBuffers(3, ReplayConfig(capacity=5000, batch_size=32))
    store = EpisodeStore(3)
    teams = m.ask()
    result = evaluate_teams(algo.env, m.pools, teams)
    if fill_replay:
        buffers.extend(result[keys.TRAJECTORIES])
    store.extend(result[keys.TRAJECTORIES], policy_uid=m.team_uids(teams).unsqueeze(1))
    m.tell(result[keys.PHI])
    cfg = IslandConfig(
        num_updates=num_updates,
        es_steps=es_steps,
        es=ESConfig(num_perturbations=Z, rank_normalize=True, antithetic=True),
        behavior=BehaviorConfig(epochs=2),
        product_episodes=1,
    )
    island = Island(
        0, cfg, actor=m.pools[0].cfg, env_config=algo.env.config, replay=buffers[0], episodes=store,
        new_uids=m.new_uids, seed=seed,
    )
    return m, island


def test_step_adds_both_products_and_counts_frames():
    m, island = setup()
    out = island.step(EliteContext(m.elites, m.pools))
    assert len(island.elite) == len(island.novelty) == 2
    # ES: 3 steps x Z=4 teams x at most 50 steps; products: 2 policies x 1 team.
    assert 0 < out["frames"] <= 3 * 4 * 50 + 2 * 50
    assert island.frames == out["frames"]
    assert "ddpg_loss_actor" in out and "es_novelty" in out
    parents = island.elite.parent_uids
    assert int(parents[0]) == island.ddpg_uid
    island.step(EliteContext(m.elites, m.pools))
    assert len(island.elite) == 4


def test_diversity_search_increases_novelty():
    """ES on psi (equation 1) moves the policy to behaviors farther from the archive than where it started.

    Measured over 6 seeds with these settings: gains 0.40 to 1.64, all positive; the test asks for 3 of 4.
    """
    gains = []
    for seed in range(4):
        m, island = setup(seed, es_steps=20, Z=8)
        island.config.product_episodes = 4
        context = EliteContext(m.elites, m.pools)
        island.behavior.fit(island.episode_store.episodes(0))
        teams = m.population
        flat0 = m.pools[0].get_flat(teams.policy_ids[teams.classes == 0].unique())
        phi, episodes = island.evaluate_policies(flat0, teams, m.pools)
        island.novelty.add(flat0, episodes, island.behavior.encode(episodes), phi, torch.arange(len(flat0)) + 10_000)
        theta0 = flat0[0]
        theta, _ = island.diversity_search(theta0, context)
        _, eps = island.evaluate_policies(torch.stack([theta0, theta]), teams, m.pools)
        psi = island.novelty.novelty(island.behavior.encode(eps), island.config.novelty_k)
        gains.append(float(psi[1] - psi[0]))
    assert sum(g > 0 for g in gains) >= 3, gains
    assert sum(gains) > 0, gains


def test_no_slot_of_the_class_raises():
    m, island = setup()
    teams = TeamBatch(torch.ones_like(m.elites.classes), torch.zeros_like(m.elites.policy_ids))
    with pytest.raises(ValueError, match="no elite team has a slot of class 0"):
        island.step(EliteContext(teams, m.pools))


def test_empty_replay_skips_ddpg():
    m, island = setup(fill_replay=False)
    before = island.learner.actor_flat().clone()
    out = island.step(EliteContext(m.elites, m.pools))
    assert "ddpg_loss_actor" not in out
    assert torch.equal(island.learner.actor_flat(), before)


def test_non_finite_ddpg_raises_and_writes_nothing(monkeypatch):
    m, island = setup()

    def broken(buffer, num_steps):
        raise FloatingPointError("DDPG: non-finite loss at update 3")

    monkeypatch.setattr(island.learner, "update", broken)
    with pytest.raises(IslandError, match="island 0, iteration 0: DDPG"):
        island.step(EliteContext(m.elites, m.pools))
    assert len(island.elite) == 0 and len(island.novelty) == 0


def test_state_dict_round_trip():
    m, island = setup()
    island.step(EliteContext(m.elites, m.pools))
    _, other = setup(seed=7)
    other.load_state_dict(island.state_dict())
    assert torch.equal(other.elite.flat, island.elite.flat)
    assert torch.equal(other.learner.actor_flat(), island.learner.actor_flat())
    assert other.frames == island.frames


def test_candidate_teams_tolerate_a_class_missing_from_every_team():
    m, island = setup()
    teams = m.elites
    classes = teams.classes.clone()
    classes[classes == 2] = 1  # no refiner in any elite team; pool 2 may even be empty
    ids = teams.policy_ids.clone()
    ids[teams.classes == 2] = 0
    empty_refiners = [m.pools[0], m.pools[1], m.pools[2].subset(torch.empty(0, dtype=torch.long))]
    out = island.step(EliteContext(TeamBatch(classes, ids), empty_refiners))
    assert len(island.elite) == 2 and out["frames"] > 0


def test_products_are_reported_for_the_lineage():
    m, island = setup()
    island.step(EliteContext(m.elites, m.pools))
    uids, parents = island.last_products
    assert uids.numel() == 2 and int(parents[0]) == island.ddpg_uid
    assert torch.equal(island.elite.uids[island.elite.slots_of(uids) >= 0].sort().values, uids.sort().values)
