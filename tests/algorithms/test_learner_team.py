"""Issue 11's third round: the islands' learners credited by their class's ore transitions, trained in a team of
learners, and that team migrated into the mainland (``IslandConfig.transition_bonus``, ``pg_teammates``,
``DAIMConfig.migrate_learners``)."""

from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.algorithms import DAIM
from daim_torchrl.algorithms.base import StopRequested
from daim_torchrl.envs import make_env
from daim_torchrl.envs.heuristics import HeuristicTeam
from daim_torchrl.island import EliteContext, IslandConfig
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.recipe import parse
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch

pytestmark = pytest.mark.usefixtures("one_thread")


def tiny(**over):
    island = {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
              "product_episodes": 1, "pg_rollouts": 2, "pg_teammates": "learners", "transition_bonus": 5.0}
    data = {"mainland": {"population_size": 6, "num_elites": 2, "mutation_unit": "team_policy",
                         "crossover": "class_blocks"},
            "generations": 2, "island": island, "migrate_learners": True, "eav_states": 0,
            "replay": {"capacity": 2000, "episode_capacity": 64}, "threads": 1, **over}
    return parse("daim", data)[1]


def test_rollout_transitions_sum_to_each_class_s_fitness():
    """``("next", "agents", "transitions")`` summed over an episode's valid steps is, for every slot, the final
    ``("team", "class_fitness")`` of the slot's class; heuristic teams (via the env's own step) make sure there
    are transitions, a random pool checks the rollout path itself."""
    env = make_env("cooperative_mining", num_envs=16, seed=0)
    td = env.reset()
    heuristic, totals = HeuristicTeam(env.config), torch.zeros(16, env.team_size)
    cls = td.get(keys.AGENT_CLASS)
    last = torch.zeros(16, 3)
    for _ in range(env.config.max_steps):  # the reference: f_i's increase per step, read off the env
        td = env.step(heuristic(td)).get(keys.NEXT)
        cf = td.get(keys.CLASS_FITNESS)
        totals += (cf - last).gather(1, cls)
        last = cf
    assert float(totals.sum()) > 0
    # the same quantity from evaluate_teams' trajectories, on teams of random policies (64 teams: some act)
    env = make_env("common_interest_mining", num_envs=64, seed=1)
    actor = ActorConfig(obs_dim=env.config.obs_dim)
    pools = [PolicyPool(actor, 4, generator=torch.Generator().manual_seed(c)) for c in range(3)]
    for pool in pools:
        pool.init_random(4)
    ids = torch.randint(4, (64, env.team_size), generator=torch.Generator().manual_seed(5))
    teams = TeamBatch.fixed(env.config.default_classes, ids)
    result = evaluate_teams(env, pools, teams)
    traj = result[keys.TRAJECTORIES][:, 0]
    per_slot = (traj.get(keys.NEXT_TRANSITIONS).squeeze(-1) * traj.get(keys.VALID)).sum(-1)  # (64, S)
    expected = result[keys.CLASS_FITNESS].gather(1, teams.classes)
    assert torch.equal(per_slot, expected)
    assert float(expected.sum()) > 0, "no random team made a transition: pick another seed"


def test_transition_bonus_adds_its_weight_per_transition_to_the_learner_s_reward():
    algo = DAIM(tiny(island={"transition_bonus": 2.5, "fire": "learned", "num_updates": 2, "es_steps": 1,
                             "es": {"num_perturbations": 2}, "behavior": {"epochs": 1}, "product_episodes": 1}))
    island = algo.islands[0]
    n = 8
    reward = torch.rand(n, 1)
    trans = torch.tensor([0, 1, 0, 2, 0, 0, 1, 0], dtype=torch.float32).unsqueeze(-1)
    batch = TensorDict({keys.NEXT_AGENT_REWARD: reward, keys.NEXT_TRANSITIONS: trans,
                        keys.OBSERVATION: torch.zeros(n, 24), keys.ACTION: torch.zeros(n, 3)}, batch_size=[n])
    assert torch.equal(island.shaped_reward(batch), reward + 2.5 * trans)


@pytest.mark.parametrize(("field", "value"), [("transition_bonus", -1.0), ("pg_teammates", "mainland")])
def test_island_options_are_validated_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        IslandConfig(**{field: value})


def test_learner_teams_play_every_class_by_its_island_s_learner():
    algo = DAIM(tiny())
    algo.mainland.ask()
    # one told generation so that the mainland has elites
    result = evaluate_teams(algo.env, algo.mainland.pools, algo.mainland.population)
    algo.mainland.tell(result[keys.PHI])
    learners = [torch.full_like(i.learner.actor_flat(), float(c + 1)) for c, i in enumerate(algo.islands)]
    island = algo.islands[1]
    teams, pools, played = island._learner_teams(5, EliteContext(algo.mainland.elites, algo.mainland.pools, 0, learners))
    assert teams.num_teams == 5 and bool((teams.policy_ids == 0).all())
    assert torch.equal(played, teams.classes == 1)
    for c, pool in enumerate(pools):
        want = island.learner.actor_flat() if c == 1 else learners[c]
        assert len(pool) == 1 and torch.equal(pool.get_flat(0)[0], want)
    with pytest.raises(ValueError, match="learners"):
        island._learner_teams(2, EliteContext(algo.mainland.elites, algo.mainland.pools, 0, None))


def test_migrate_learners_places_the_learner_team_first_in_t_prime_and_logs_its_phi():
    """After an iteration whose line 14 ran, team e of the population plays every class by that island's theta^pg
    (its archived uid); the next iteration logs that team's phi of its first generation."""
    algo = DAIM(tiny())
    algo.step()
    algo.step()  # the first step fits the behavior spaces; the archives are non-empty from here on
    e = algo.config.mainland.num_elites
    team = algo.mainland.population[e]
    for island in algo.islands:
        slots = team.classes == island.cls
        assert bool(slots.any())
        flats = algo.mainland.pools[island.cls].get_flat(team.policy_ids[slots])
        assert torch.equal(flats, island.learner.actor_flat().expand_as(flats))
        uids = algo.mainland.uids[island.cls][team.policy_ids[slots]]
        assert bool((uids == island.last_product_uids[0]).all())
    metrics = algo.step()
    assert 0.0 <= metrics["diag/learner_team_phi"] <= 1.0
    off = DAIM(tiny(migrate_learners=False))
    off.step()
    off_team = off.mainland.population[e]
    first = off.islands[0]
    flats = off.mainland.pools[0].get_flat(off_team.policy_ids[off_team.classes == 0])
    assert not torch.equal(flats, first.learner.actor_flat().expand_as(flats))


def test_a_cut_iteration_resumes_with_the_learner_team_s_phi():
    cfg = tiny(generations=3)
    whole = DAIM(cfg)
    whole.step()  # its line 14 migrates the first learners' team (the archives fill in the first iteration)
    expected = whole.step()
    cut = DAIM(cfg)
    cut.step()
    cut.should_stop = lambda: cut._generations_done == 2
    with pytest.raises(StopRequested):
        cut.step()
    buffer = io.BytesIO()
    torch.save(cut.state_dict(), buffer)
    buffer.seek(0)
    resumed = DAIM(cfg)
    resumed.load_state_dict(torch.load(buffer, weights_only=False))
    got = resumed.step()
    def kept(metrics):  # the run's counters (iteration, frames) are the recipe checkpoint's, not the algorithm's
        return {k: v for k, v in metrics.items() if not k.startswith("time/") and k not in ("iteration", "frames")}

    assert kept(got) == kept(expected)
    assert "diag/learner_team_phi" in got


def test_island_map_mainland_puts_every_island_on_the_mainland_s_map():
    """``island_map="mainland"``: every island's env holds the mainland env's ore map (the same problem instance);
    "own" (the default) leaves each island its own map, drawn from its seed. The map survives a checkpoint."""
    own = DAIM(tiny(island_map="own"))
    assert not torch.equal(own.islands[0].es_env.layout["position"], own.env.layout["position"])
    same = DAIM(tiny(island_map="mainland"))
    for island in same.islands:
        for k, v in same.env.layout.items():
            assert torch.equal(island.es_env.layout[k], v)
    same.step()
    state = same.state_dict()
    fresh = DAIM(tiny(island_map="own"))
    fresh.load_state_dict(state)
    assert torch.equal(fresh.islands[2].es_env.layout["position"], same.env.layout["position"])
    with pytest.raises(ValueError, match="island_map"):
        tiny(island_map="shared")


def test_set_layout_refuses_a_map_of_another_problem():
    cim = make_env("common_interest_mining", num_envs=2, seed=0)
    cm = make_env("cooperative_mining", num_envs=2, seed=0)
    with pytest.raises(ValueError, match="set_layout"):
        cim.set_layout(cm.layout)
    other = make_env("common_interest_mining", num_envs=4, seed=3)
    other.set_layout(cim.layout)
    td = other.reset()
    assert torch.equal(td.get(keys.ORE_POSITION)[0], cim.layout["position"][0])
