"""Table 1 and Figure 6 helpers (daim_torchrl.compare.diversity) against direct, slow computations."""

from __future__ import annotations

import math

import pytest
import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import CCEA, CCEAConfig
from daim_torchrl.behavior import BehaviorConfig, BehaviorSpace
from daim_torchrl.buffers import EpisodeStore
from daim_torchrl.compare.diversity import (
    class_policies,
    elite_rollout,
    method_eav,
    projected_policies,
    shared_states,
    write_eav_table,
)
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.metrics import expected_action_variance


@pytest.fixture(scope="module")
def rollout():
    algo = CCEA(CCEAConfig(mainland=MainlandConfig(population_size=8, num_elites=4, mutation_unit="slot"), seed=3))
    for _ in range(3):
        algo.step()
    return elite_rollout("ccea", algo, episodes=2, seed=0)


def test_class_policies_are_the_distinct_ids_in_first_seen_order(rollout):
    teams = rollout.teams
    for c in range(3):
        expected = []
        for t in range(teams.num_teams):
            for s in range(teams.team_size):
                pid = int(teams.policy_ids[t, s])
                if int(teams.classes[t, s]) == c and pid not in expected:
                    expected.append(pid)
        assert class_policies(rollout, c).tolist() == expected


def test_method_eav_is_the_eav_of_each_class_distinct_elite_policies(rollout):
    g = torch.Generator().manual_seed(0)
    states = shared_states([rollout], 3, 64, g)
    got = method_eav(rollout, states, torch.Generator().manual_seed(1))
    reference = torch.Generator().manual_seed(1)
    for c in range(3):
        ids = class_policies(rollout, c)
        pool = rollout.pools[c]
        if ids.numel() < 2:
            assert math.isnan(float(got[c]))
        else:
            assert float(got[c]) == expected_action_variance(pool.get_flat(ids), pool.cfg, states[c], generator=reference)
    one = method_eav(rollout, [states[0][:0], states[1], states[2]], torch.Generator().manual_seed(1))
    assert math.isnan(float(one[0]))  # no state: undefined


def test_projected_policies_encode_each_policys_first_episode_and_average_its_teams_phi(rollout):
    traj = rollout.result[keys.TRAJECTORIES]
    behavior = BehaviorSpace(traj.get(keys.OBSERVATION).shape[-1], 3, traj.shape[-1], BehaviorConfig(epochs=1), seed=0)
    cls = 0
    episodes = traj[:, 0][rollout.teams.classes == cls].select(*EpisodeStore.EPISODE_KEYS)
    behavior.fit(episodes)
    descriptors, fitness = projected_policies(behavior, rollout, cls)
    teams, phi = rollout.teams, rollout.result[keys.PHI]
    for k, pid in enumerate(class_policies(rollout, cls).tolist()):
        where = [(t, s) for t in range(teams.num_teams) for s in range(teams.team_size)
                 if int(teams.classes[t, s]) == cls and int(teams.policy_ids[t, s]) == pid]
        t, s = where[0]
        expected = behavior.encode(traj[t : t + 1, 0, s].select(*EpisodeStore.EPISODE_KEYS))
        torch.testing.assert_close(descriptors[k : k + 1], expected)
        in_teams = sorted({t for t, _ in where})
        assert float(fitness[k]) == pytest.approx(float(phi[in_teams].mean()))


def test_eav_table_cells_are_the_bootstrap_mean_over_seeds_inside_the_values(tmp_path):
    """A cell is the mean over seeds with rliable's bootstrap 95% interval of it: with two seeds the interval is
    the range of their resampled means, so it stays inside [min, max] (and EAV's [0, 1]), unlike a t-interval."""
    values = {("cim_c3", "a"): {0: torch.tensor([0.2, 0.4, math.nan], dtype=torch.float64),
                                1: torch.tensor([0.3, 0.5, 0.1], dtype=torch.float64)}}
    text = write_eav_table(tmp_path / "eav.md", values, {"cim_c3": ("x", "y", "z")}, num_states=8, episodes=2).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| a |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:3] == ["a", "2", "0.250 [0.200, 0.300]"]  # resampled means of {0.2, 0.3}: 0.2, 0.25, 0.3
    assert cells[3] == "0.450 [0.400, 0.500]"
    assert cells[4] == "0.100 (n=1)"
