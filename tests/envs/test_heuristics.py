"""The default maps are solvable by the scripted team and near zero for random teams (issue 2)."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl import keys
from daim_torchrl.envs import make_env
from daim_torchrl.envs.heuristics import HeuristicTeam, RandomTeam


def _final_phi(td):
    done = td["next", keys.DONE].squeeze(-1)
    first = done.float().argmax(1, keepdim=True)
    return td["next"][keys.TEAM_FITNESS].squeeze(-1).gather(1, first).squeeze(1)


@pytest.mark.parametrize("name", ["cooperative_mining", "common_interest_mining"])
@pytest.mark.parametrize("coupling", [3, 6])
def test_heuristic_refines_90_percent_on_default_maps(name, coupling):
    phis = []
    for seed in range(10):  # ten default maps, eight spawns each
        env = make_env(name, num_envs=8, seed=seed, coupling=coupling)
        phis.append(_final_phi(env.rollout(50, HeuristicTeam(env.config), break_when_any_done=False)))
    phi = torch.cat(phis)
    assert phi.mean() >= 0.9
    assert (phi >= 0.9).float().mean() >= 0.9


@pytest.mark.parametrize("name", ["cooperative_mining", "common_interest_mining"])
def test_random_team_scores_near_zero(name):
    env = make_env(name, num_envs=256, seed=1)
    td = env.rollout(50, RandomTeam(torch.Generator().manual_seed(0)), break_when_any_done=False)
    assert _final_phi(td).mean() < 0.05


def test_heuristic_scripts_only_the_requested_classes():
    env = make_env("cooperative_mining", num_envs=4, seed=0)
    td = env.reset()
    td.set(keys.ACTION, torch.full((4, env.team_size, 3), 0.25))
    HeuristicTeam(env.config, classes=(1, 2))(td)
    cls = td[keys.AGENT_CLASS]
    action = td[keys.ACTION]
    assert torch.all(action[cls == 0] == 0.25)
    assert torch.all(action[cls != 0][:, 2] == 1.0)
