"""MRL's defining mechanisms (issue 13): each island draws its teams from its own species shares; a species' share
on an island moves with its fitness there (the update against a loop over islands, classes and species); each
species learns from its own individuals on every island; bad configs are named."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl.algorithms import MRL, MRLConfig
from daim_torchrl.alignment import composition_gradient
from daim_torchrl.config import ConfigError
from daim_torchrl.learners import PPOConfig

K, E, N = 2, 3, 3


def tiny(**overrides) -> MRL:
    base = dict(islands=K, episodes_per_island=E, species_per_class=N, ppo=PPOConfig(epochs=1, minibatch_size=128))
    return MRL(MRLConfig(**{**base, **overrides}))


def test_each_island_draws_from_its_own_shares():
    algo = tiny()
    algo.w[0, :, 1] = 1e3  # island 0: species 1 of every class; island 1: species 2
    algo.w[1, :, 2] = 1e3
    teams = algo.draw_teams()
    assert bool((teams.policy_ids[:E] == 1).all()) and bool((teams.policy_ids[E:] == 2).all())
    assert torch.equal(teams.classes, algo._composition.expand(K * E, -1))


def test_species_shares_move_with_fitness():
    """f[k, c, n] is the mean return of species n's slots on island k (a loop here); the step is alpha times
    composition_gradient of it, so on each island and class the fittest present species gains share."""
    algo = tiny(alpha=0.1, nu=0.0)
    teams = algo.draw_teams()
    g = torch.Generator().manual_seed(0)
    returns = torch.rand(teams.classes.shape, generator=g) + teams.policy_ids.float()  # higher species, higher return
    before = algo.w.clone()
    fitness = algo.update_shares(teams, returns)
    C = len(algo.learners)
    for k in range(K):
        for c in range(C):
            if not bool((algo._composition == c).any()):
                continue
            rows = slice(k * E, (k + 1) * E)
            cls, ids, ret = teams.classes[rows], teams.policy_ids[rows], returns[rows]
            present = [n for n in range(N) if bool(((cls == c) & (ids == n)).any())]
            for n in present:
                mine = (cls == c) & (ids == n)
                assert float(fitness[k, c, n]) == pytest.approx(float(ret[mine].double().mean()), rel=1e-9)
            expected = before[k, c] + 0.1 * composition_gradient(before[k, c], fitness[k, c], 0.0)
            torch.testing.assert_close(algo.w[k, c], expected)
            best = max(present, key=lambda n: float(fitness[k, c, n]))
            assert float(algo.w[k, c, best] - before[k, c, best]) > 0


def test_each_species_learns_from_its_individuals_on_every_island(monkeypatch):
    algo = tiny()
    seen = {}
    where = {id(learner): (c, n) for c, species in enumerate(algo.learners) for n, learner in enumerate(species)}
    group_update = algo.learner_group.update

    def spy(learners, episodes, *args, **kwargs):  # every species' update goes through the learner group
        for learner, data in zip(learners, episodes, strict=True):
            seen[where[id(learner)]] = data.clone()
        return group_update(learners, episodes, *args, **kwargs)

    monkeypatch.setattr(algo.learner_group, "update", spy)
    teams_box = {}
    draw = algo.draw_teams
    monkeypatch.setattr(algo, "draw_teams", lambda: teams_box.setdefault("t", draw()))
    algo.step()
    teams = teams_box["t"]
    for (c, n), episodes in seen.items():
        assert episodes.batch_size[0] == int(((teams.classes == c) & (teams.policy_ids == n)).sum())
    drawn = {(c, n) for c, n in zip(teams.classes.flatten().tolist(), teams.policy_ids.flatten().tolist(), strict=True)}
    assert set(seen) == drawn


def test_bad_configs_are_named():
    with pytest.raises(ConfigError, match="team_weight"):
        MRLConfig(team_weight=1.5)
    with pytest.raises(ConfigError, match="islands"):
        MRLConfig(islands=0)
