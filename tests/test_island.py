"""Island (Algorithm 4): composition of DDPG, behavior space, archives and ES on tiny settings."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.behavior import BehaviorConfig
from daim_torchrl.buffers import (
    ClassReplayBuffers,
    EpisodeStore,
    ReplayConfig,
    buffer_state_dict,
    load_buffer_state_dict,
)
from daim_torchrl.diagnostics import actable_kinds, ore_in_reach
from daim_torchrl.envs import MiningConfig, MiningEnv, make_env
from daim_torchrl.es import ESConfig
from daim_torchrl.explorer import ExploreConfig
from daim_torchrl.island import EliteContext, Island, IslandConfig, IslandError
from daim_torchrl.learner_reward import RewardConfig
from daim_torchrl.mainland import Mainland, MainlandConfig
from daim_torchrl.policies import ActorConfig, flat_to_module, make_actor
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.seeding import split_seeds
from daim_torchrl.teams import TeamBatch

#: DDPG minibatches of the "shaped" test (see the test).
SHAPED_UPDATES = 300


pytestmark = pytest.mark.usefixtures("one_thread")


def setup(seed=0, *, num_updates=5, es_steps=3, fill_replay=True, Z=4, **island):
    """A mainland of 8 teams (2 elites) on common interest mining after one told generation, and island 0 on
    its experience (built from the mainland layer's parts, with the seeds a CCEA of this seed would use)."""
    seeds = split_seeds(seed, ("env", "mainland"))
    env = make_env("common_interest_mining", num_envs=8, seed=seeds["env"])
    m = Mainland.random(
        MainlandConfig(population_size=8, num_elites=2), ActorConfig(obs_dim=env.config.obs_dim),
        env.config.default_classes, shared_init=True, generator=torch.Generator().manual_seed(seeds["mainland"]),
    )
    buffers = ClassReplayBuffers(3, ReplayConfig(capacity=5000, batch_size=32))
    store = EpisodeStore(3)
    teams = m.ask()
    result = evaluate_teams(env, m.pools, teams)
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
        **island,
    )
    island = Island(
        0, cfg, actor=m.pools[0].cfg, env_config=env.config, replay=buffers[0], episodes=store,
        lineage=m.lineage, seed=seed,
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
        island.novelty.add(flat0, phi, island.behavior.encode(episodes), episodes=episodes, uids=torch.arange(len(flat0)) + 10_000)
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


def test_products_are_recorded_in_the_lineage():
    m, island = setup()
    before = len(m.lineage)
    island.step(EliteContext(m.elites, m.pools, generation=7))
    rows = slice(before, len(m.lineage))
    uids, parents = m.lineage["uid"][rows], m.lineage["parent_uid"][rows]
    assert uids.numel() == 2 and int(parents[0]) == island.ddpg_uid
    assert torch.equal(m.lineage.uids_of("island_pg"), uids[:1]) and torch.equal(m.lineage.uids_of("island_es"), uids[1:])
    assert m.lineage["generation"][rows].tolist() == [7, 7] and m.lineage["cls"][rows].tolist() == [0, 0]
    assert torch.equal(island.elite.uids[island.elite.slots_of(uids) >= 0].sort().values, uids.sort().values)


# ---------------------------------------------------------------------------------------------- issue 11: fire
def excavator_scene() -> torch.Tensor:
    """(1, 24) observation of a CIM excavator 1.5 units from a fresh iron ore, its own ore (within
    ``interaction_radius``), with the calcite and gold ores and every other agent out of view."""
    cfg = MiningConfig.common_interest(coupling=1, team_size=1, ore_counts=(1, 1, 1))
    env = MiningEnv(cfg, num_envs=1, seed=0)
    agents = TensorDict({"class": torch.tensor([[0]]), "position": torch.tensor([[[50.0, 50.0]]]),
                         "observation_radius": torch.full((1, 1), 10.0)}, batch_size=[1, 1])
    ores = TensorDict({"position": torch.tensor([[[51.5, 50.0], [10.0, 10.0], [90.0, 90.0]]]),
                       "kind": torch.tensor([[0, 1, 2]]), "stage": torch.zeros(1, 3, dtype=torch.long)}, batch_size=[1, 3])
    obs = env.reset(TensorDict({keys.AGENTS: agents, keys.ORES: ores}, batch_size=[1]))[keys.OBSERVATION][0]
    assert ore_in_reach(obs, 0, actable_kinds(env.rules)).all()
    return obs


@torch.no_grad()
def fire_output(flat: torch.Tensor, actor_cfg, obs: torch.Tensor) -> torch.Tensor:
    actor = flat_to_module(flat, make_actor(actor_cfg))
    return actor.module(obs)[..., 2]


def fire_layer(flat: torch.Tensor, actor_cfg) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight row, bias) of the fire output in the last layer of ``flat``."""
    last = flat_to_module(flat, make_actor(actor_cfg)).module[-2]
    return last.weight[2].detach(), last.bias[2].detach()


def reach_rows(island: Island) -> torch.Tensor:
    rows = island.replay[: len(island.replay)]
    obs = rows[keys.OBSERVATION]
    return obs[ore_in_reach(obs, island.class_index, island.actable)]


def test_config_rejects_unknown_fire_options():
    with pytest.raises(ValueError, match=r"IslandConfig\.fire: must be one of"):
        IslandConfig(fire="always")
    with pytest.raises(ValueError, match=r"IslandConfig\.fire: must be one of"):
        IslandConfig(fire="shaped")  # the firing term is the reward's: IslandConfig(reward=RewardConfig(fire_bonus=...))
    with pytest.raises(ValueError, match="fire_bonus"):
        RewardConfig(fire_bonus=-1.0)


def test_shaped_reward_adds_the_firing_term_where_an_actable_ore_is_in_view():
    _, island = setup()
    island.config.reward = RewardConfig(fire_bonus=0.25)
    batch = island.replay.sample()
    got = island.shaped_reward(batch)
    obs, act, r = batch[keys.OBSERVATION], batch[keys.ACTION], batch[keys.NEXT_AGENT_REWARD]
    for i in range(batch.shape[0]):  # excavators act on iron (kind 0) and gold (kind 2): ore slots 12-15, 20-23
        seen = bool((obs[i, 12:16] > 0).any() or (obs[i, 20:24] > 0).any())
        expected = float(r[i, 0]) + (0.25 * float(act[i, 2].clamp(-1, 1)) if seen else 0.0)
        assert abs(float(got[i, 0]) - expected) < 1e-6


@pytest.mark.parametrize("seed", [1, 3])
def test_shaped_product_fires_next_to_an_ore_its_class_can_act_on(seed):
    """With the firing term (``reward.fire_bonus``) theta^pg (DDPG from its random init, on the mainland's replay)
    fires in the scripted scene and on the replay's states with an actable ore in view.

    The seeds are two where ``fire="learned"`` fails (measured, same settings: its fire output in the scene is
    -0.92 and -0.59, and it fires on 0% of the within-reach replay states; on seeds 0 and 2 it happens to fire).
    """
    m, island = setup(seed, num_updates=SHAPED_UPDATES, es_steps=0)
    island.config.reward = RewardConfig(fire_bonus=2.0)
    island.step(EliteContext(m.elites, m.pools))
    pg = island.last_product_params[0]
    assert float(fire_output(pg, island.actor, excavator_scene())) > 0
    assert float((fire_output(pg, island.actor, reach_rows(island)) > 0).float().mean()) >= 0.9


def test_parent_product_keeps_its_elite_parent_s_fire_output():
    """``fire="parent"``: theta^pg starts from the elite drawn at line 3 (its uid is the product's parent), DDPG
    trains (dx, dy) only and the fire output is the parent's on every replay state, bit for bit; an always-firing
    parent gives a product that fires in the scripted scene."""
    m, island = setup()
    context = EliteContext(m.elites, m.pools)
    island.step(context)
    firing = island.elite.flat[0].clone()
    firing[-1] = 3.0  # the fire bias: this elite fires everywhere
    episodes = island.elite.episodes[:1]
    island.elite.add(firing[None], torch.ones(1), island.behavior.encode(episodes), episodes=episodes, uids=torch.tensor([10**6]))
    island.elite.phi[island.elite.uids != 10**6] = 0.0  # the only Phi > 0: line 3 draws it
    island.config.fire = "parent"
    before = len(island.lineage)
    island.step(context)
    parents = island.lineage["parent_uid"][before:]
    assert int(parents[0]) == 10**6
    pg = island.last_product_params[0]
    for a, b in zip(fire_layer(pg, island.actor), fire_layer(firing, island.actor), strict=True):
        assert torch.equal(a, b)
    assert not torch.equal(pg, firing)  # (dx, dy) trained
    states = island.replay[: len(island.replay)][keys.OBSERVATION]
    assert torch.equal(fire_output(pg, island.actor, states), fire_output(firing, island.actor, states))
    assert float(fire_output(pg, island.actor, excavator_scene())) > 0


def test_lineage_records_products_as_island_rows():
    """Each island step records theta^pg and theta^n as two lineage rows of the island's origins."""
    m, island = setup()
    island.step(EliteContext(m.elites, m.pools))
    island.step(EliteContext(m.elites, m.pools))
    assert m.lineage.uids_of("island_pg", "island_es").numel() == 4
    assert m.lineage.uids_of("island_pg").numel() == 2


@pytest.mark.parametrize("candidate_slots", ["one", "team_policy"])
def test_candidate_plays_in_the_slots_that_hold_the_chosen_slot_s_policy(candidate_slots):
    """Teams [a, a, b | class 1 | a] of class 0 (policies a, b): "one" puts candidate k in one class-0 slot;
    "team_policy" in every class-0 slot holding the policy of that slot (a: slots 0, 1, 4; b: slot 2)."""
    m, island = setup()
    island.config = IslandConfig(**{**island.config.__dict__, "candidate_slots": candidate_slots})
    assert len(m.pools[0]) >= 2 and len(m.pools[1]) >= 1
    classes = torch.tensor([[0, 0, 0, 1, 0]] * 3)
    ids = torch.tensor([[0, 0, 1, 0, 0]] * 3)
    teams, _, slot, first, played = island.candidate_teams(64, TeamBatch(classes, ids), m.pools)
    is_candidate = teams.policy_ids >= first  # class 0 candidates sit after the team-mates in the local pool
    is_candidate &= teams.classes == 0
    assert torch.equal(played, is_candidate)
    rows = torch.arange(64)
    assert bool(is_candidate[rows, slot].all())
    assert torch.equal(teams.policy_ids[rows, slot], first + rows)
    if candidate_slots == "one":
        assert torch.equal(is_candidate.sum(1), torch.ones(64, dtype=torch.long))
    else:
        expected = torch.where(slot == 2, 1, 3)
        assert torch.equal(is_candidate.sum(1), expected)
        assert set(slot.tolist()) == {0, 1, 2, 4}  # both cases drawn (uniform over 4 slots, 64 draws)


def test_config_rejects_unknown_candidate_slots():
    with pytest.raises(ValueError, match="candidate_slots"):
        IslandConfig(candidate_slots="all")


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_explore_adds_theta_pg_s_own_transitions_to_r_i_and_counts_their_frames(noise):
    """explore.rollouts=3: theta^pg's own buffer holds the valid steps of its slots in 3 elite teams (R_i is not
    touched), the island's frames grow by their team steps; with no noise the stored actions are theta^pg's own,
    with noise they are not."""
    m, island = setup(explore=ExploreConfig(rollouts=3, noise=noise))
    before, frames = len(island.replay), island.frames
    used = island.explorer.explore(island, EliteContext(m.elites, m.pools))
    assert used == island.frames - frames and 0 < used <= 3 * 50
    assert len(island.replay) == before
    added = len(island.explorer.replay)
    assert used <= added <= used * m.population.team_size  # 1 to S class slots per team step
    rows = island.explorer.replay.storage[:added]
    with torch.no_grad():
        own = island.learner.actor(rows.clone())[keys.ACTION]
    same = torch.allclose(own, rows[keys.ACTION], atol=1e-6)
    assert same == (noise == 0.0)


def test_config_rejects_bad_explore_settings():
    with pytest.raises(ValueError, match=r"^ExploreConfig\.rollouts: must be an integer >= 0, got -1$"):
        ExploreConfig(rollouts=-1)
    with pytest.raises(ValueError, match=r"^ExploreConfig\.noise: must be a finite number >= 0, got nan$"):
        ExploreConfig(noise=float("nan"))
    with pytest.raises(ValueError, match=r"^ExploreConfig\.own_share: must be a finite number in \(0, 1\], got 0\.0$"):
        ExploreConfig(own_share=0.0)


def test_explored_step_trains_on_both_buffers_and_resumes_exactly():
    """An island step with its own episodes (random actions first) runs DDPG on R_i + its own buffer; a copy restored
    from state_dict after one step makes the same second step (products, own buffer, frames)."""
    m, island = setup(explore=ExploreConfig(rollouts=2, random_frames=60))
    context = EliteContext(m.elites, m.pools)
    out = island.step(context)
    assert out["pg_rollout_frames"] > 0 and "ddpg_loss_actor" in out
    assert island.explorer.frames == out["pg_rollout_frames"]
    state, replay = island.state_dict(), buffer_state_dict(island.replay)  # R_i is the caller's (DA-IM saves it)
    _, other = setup(explore=ExploreConfig(rollouts=2, random_frames=60))
    other.load_state_dict(state)
    other.lineage.load_state_dict(island.lineage.state_dict())  # the lineage too is the caller's (DA-IM's)
    load_buffer_state_dict(other.replay, replay)
    for isl in (island, other):
        isl.step(context)
    assert torch.equal(island.last_product_params, other.last_product_params)
    assert len(island.explorer.replay) == len(other.explorer.replay) and other.explorer.frames == island.explorer.frames
