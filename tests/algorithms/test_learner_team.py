"""The islands' learners credited by their class's ore transitions (``RewardConfig.transition_bonus``), and every
island on the mainland's ore map."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.algorithms import DAIM
from daim_torchrl.envs import make_env
from daim_torchrl.envs.heuristics import HeuristicTeam
from daim_torchrl.learner_reward import RewardConfig
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.recipe import parse
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch

pytestmark = pytest.mark.usefixtures("one_thread")


def tiny(**over):
    island = {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
              "product_episodes": 1, "explore": {"rollouts": 2}, "reward": {"transition_bonus": 5.0}}
    data = {"mainland": {"population_size": 6, "num_elites": 2, "mutation_unit": "team_policy",
                         "crossover": "class_blocks"},
            "generations": 2, "island": island, "eav_states": 0,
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
    algo = DAIM(tiny(island={"reward": {"transition_bonus": 2.5}, "fire": "learned", "num_updates": 2, "es_steps": 1,
                             "es": {"num_perturbations": 2}, "behavior": {"epochs": 1}, "product_episodes": 1}))
    island = algo.islands[0]
    n = 8
    reward = torch.rand(n, 1)
    trans = torch.tensor([0, 1, 0, 2, 0, 0, 1, 0], dtype=torch.float32).unsqueeze(-1)
    batch = TensorDict({keys.NEXT_AGENT_REWARD: reward, keys.NEXT_TRANSITIONS: trans,
                        keys.OBSERVATION: torch.zeros(n, 24), keys.ACTION: torch.zeros(n, 3)}, batch_size=[n])
    assert torch.equal(island.shaped_reward(batch), reward + 2.5 * trans)


@pytest.mark.parametrize(("field", "value"), [("transition_bonus", -1.0), ("fire_bonus", float("nan"))])
def test_reward_options_are_validated_by_name(field, value):
    with pytest.raises(ValueError, match=rf"^RewardConfig\.{field}: must be a finite number >= 0, got "):
        RewardConfig(**{field: value})


def test_every_island_plays_on_the_mainland_s_map():
    """Every island's env holds the mainland env's ore map (the paper's one problem instance), not the map its own
    seed would draw; the map survives a checkpoint."""
    algo = DAIM(tiny())
    own = make_env("common_interest_mining", num_envs=1, seed=123)
    assert not torch.equal(own.layout["position"], algo.env.layout["position"])
    for island in algo.islands:
        for k, v in algo.env.layout.items():
            assert torch.equal(island.es_env.layout[k], v)
    algo.step()
    fresh = DAIM(tiny(seed=5))
    fresh.load_state_dict(algo.state_dict())
    assert torch.equal(fresh.islands[2].es_env.layout["position"], algo.env.layout["position"])


def test_set_layout_refuses_a_map_of_another_problem():
    cim = make_env("common_interest_mining", num_envs=2, seed=0)
    cm = make_env("cooperative_mining", num_envs=2, seed=0)
    with pytest.raises(ValueError, match="set_layout"):
        cim.set_layout(cm.layout)
    other = make_env("common_interest_mining", num_envs=4, seed=3)
    other.set_layout(cim.layout)
    td = other.reset()
    assert torch.equal(td.get(keys.ORE_POSITION)[0], cim.layout["position"][0])
