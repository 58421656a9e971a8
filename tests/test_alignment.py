"""Tests of daim_torchrl.alignment: the composition update (Algorithm 2 line 13) and team sampling (lines 6, 14).

Statistical checks use fixed seeds; their tolerance is a two-sided normal quantile chosen so that a correct
implementation would fail, over a random seed, with probability at most ``FALSE_FAILURE`` per test function
(Bonferroni over the checks made in it).
"""

from __future__ import annotations

import itertools
import math
import warnings
from statistics import NormalDist

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from daim_torchrl.alignment import (
    AlignmentConfig,
    SampledTeams,
    TeamComposition,
    composition_gradient,
    repair_compositions,
    required_classes,
)
from daim_torchrl.archives import EliteArchive
from daim_torchrl.config import ConfigError
from daim_torchrl.envs.config import MiningConfig

FALSE_FAILURE = 1e-6


def z_for(num_checks: int) -> float:
    """Two-sided normal quantile so that ``num_checks`` checks fail together with probability FALSE_FAILURE."""
    return NormalDist().inv_cdf(1 - FALSE_FAILURE / (2 * num_checks))


def counts_of(classes: torch.Tensor, num_classes: int = 3) -> torch.Tensor:
    """(n, team_size) classes -> (n, num_classes) counts."""
    return torch.nn.functional.one_hot(classes, num_classes).sum(1)


def surrogate(w: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """sum_i mu_i(w) a_i with a = f - nu log mu held fixed (the paper's bracket, integrated)."""
    return (torch.softmax(w, 0) * a).sum()


def regularized(w: torch.Tensor, f: torch.Tensor, nu: float) -> torch.Tensor:
    """sum_i mu_i f_i + nu H(mu), with log mu differentiated too."""
    log_mu = torch.log_softmax(w, 0)
    return (log_mu.exp() * (f - nu * log_mu)).sum()


def central_difference(fn, w: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    grad = torch.empty_like(w)
    for k in range(w.numel()):
        e = torch.zeros_like(w)
        e[k] = h
        grad[k] = (fn(w + e) - fn(w - e)) / (2 * h)
    return grad


def make_archive(phi: list[float], *, num_params: int = 4, uid_offset: int = 0) -> EliteArchive:
    """An elite archive whose entry j holds the flat vector full(j) and uid uid_offset + j."""
    n = len(phi)
    archive = EliteArchive(num_params=num_params, latent_dim=2, capacity=max(1, n))
    if n:
        flat = torch.arange(n, dtype=torch.float32)[:, None].expand(n, num_params).clone()
        episodes = TensorDict({"x": torch.zeros(n, 3, 1)}, batch_size=[n, 3])
        archive.add(flat, torch.tensor(phi), torch.zeros(n, 2), episodes=episodes, uids=torch.arange(n) + uid_offset)
    return archive


def composition(team_size=12, *, seed=0, **config) -> TeamComposition:
    cfg = AlignmentConfig(**{"init": "uniform", "min_per_class": 0, **config})
    return TeamComposition(3, team_size, cfg, generator=torch.Generator().manual_seed(seed))


# ---------------------------------------------------------------------- config and construction
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("alpha", -1e-5),
        ("alpha", float("nan")),
        ("nu", -0.1),
        ("init", "zeros"),
        ("init_std", -1.0),
        ("min_per_class", -1),
        ("min_per_class", 1.5),
        ("repair", "drop"),
        ("max_resamples", -1),
    ],
)
def test_config_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"^AlignmentConfig\.{field}: must be .*, got "):
        AlignmentConfig(**{field: value})


def test_config_defaults_are_the_papers():
    cfg = AlignmentConfig()
    assert (cfg.alpha, cfg.nu) == (1e-5, 0.01)
    assert cfg.init == "random" and cfg.min_per_class is None and cfg.repair == "repair"


def test_min_per_class_defaults_to_coupling_and_team_size_is_checked():
    comp = TeamComposition(3, 12, coupling=3, generator=torch.Generator().manual_seed(0))
    assert comp.min_per_class == 3 and comp.minimum.tolist() == [3, 3, 3]
    free = TeamComposition(4, 5, generator=torch.Generator().manual_seed(0))  # no coupling: any task, no minimum
    assert free.min_per_class == 0 and free.sample_compositions(100).shape == (100, 5)
    assert (torch.nn.functional.one_hot(free.sample_compositions(2000), 4).sum(1) == 0).any()  # a class may be absent
    with pytest.raises(ValueError, match="team_size=8 cannot hold min_per_class=3"):
        TeamComposition(3, 8, coupling=3)
    # Only the required classes count: 2 required classes x 3 agents fit in 8 slots.
    comp = TeamComposition(3, 8, coupling=3, required_classes=torch.tensor([True, False, True]))
    assert comp.minimum.tolist() == [3, 0, 3]
    with pytest.raises(ValueError, match="team_size must be"):
        TeamComposition(3, None, coupling=3)
    with pytest.raises(ValueError, match="required_classes must be"):
        TeamComposition(3, 12, coupling=3, required_classes=[1, 1, 1])


@pytest.mark.parametrize("problem", ["cooperative_mining", "common_interest_mining"])
def test_from_mining_takes_coupling_team_size_and_required_classes(problem):
    mining = MiningConfig.from_name(problem, coupling=2)
    assert required_classes(problem).tolist() == [True, True, True]
    comp = TeamComposition.from_mining(mining, generator=torch.Generator().manual_seed(0))
    assert comp.team_size == 8 and comp.minimum.tolist() == [2, 2, 2]


def test_random_init_is_small_and_seeded_uniform_init_is_zero():
    def make(seed, init):
        return TeamComposition(
            3, 12, AlignmentConfig(init=init), coupling=3, generator=torch.Generator().manual_seed(seed)
        )

    assert torch.equal(make(1, "random").w, make(1, "random").w)
    assert not torch.equal(make(1, "random").w, make(2, "random").w)
    assert float(make(1, "random").w.abs().max()) < 0.1  # std 0.01: 10 sigma
    assert torch.equal(make(1, "uniform").w, torch.zeros(3, dtype=torch.float64))


# ---------------------------------------------------------------------- the update (Algorithm 2 line 13)
@settings(max_examples=60, deadline=None)
@given(
    w=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    f=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
    nu=st.sampled_from([0.0, 0.01, 0.5]),
)
def test_gradient_matches_jacobian_formula_and_finite_differences(w, f, nu):
    w, f = torch.tensor(w, dtype=torch.float64), torch.tensor(f, dtype=torch.float64)
    grad = composition_gradient(w, f, nu)
    mu = torch.softmax(w, 0)
    a = f - nu * torch.log(mu)
    jacobian = torch.diag(mu) - torch.outer(mu, mu)
    torch.testing.assert_close(grad, jacobian.T @ a, rtol=1e-12, atol=1e-12)
    # Surrogate with f and log mu held fixed, as the paper writes it.
    torch.testing.assert_close(grad, central_difference(lambda v: surrogate(v, a), w), rtol=1e-6, atol=1e-6)
    # The true gradient of sum mu f + nu H(mu) is the same: the extra -nu sum_i grad mu_i term is 0.
    torch.testing.assert_close(
        grad, central_difference(lambda v: regularized(v, f, nu), w), rtol=1e-6, atol=1e-6
    )
    assert abs(float(grad.sum())) < 1e-9


def test_update_is_w_plus_alpha_grad_and_reduces_teams_by_mean():
    gen = torch.Generator().manual_seed(3)
    f_teams = torch.rand(5, 3, generator=gen, dtype=torch.float64) * 20
    a = TeamComposition(3, 12, AlignmentConfig(), coupling=3, generator=torch.Generator().manual_seed(0))
    b = TeamComposition(3, 12, AlignmentConfig(), coupling=3, generator=torch.Generator().manual_seed(0))
    w0 = a.w
    info = a.update(f_teams)
    b.update(f_teams.mean(0))
    expected = w0 + 1e-5 * composition_gradient(w0, f_teams.mean(0), 0.01)
    torch.testing.assert_close(a.w, expected, rtol=0, atol=1e-15)
    torch.testing.assert_close(a.w, b.w, rtol=0, atol=0)
    torch.testing.assert_close(info["f"], f_teams.mean(0))
    torch.testing.assert_close(info["mu"], torch.softmax(expected, 0))
    assert info["step_norm"] == pytest.approx(1e-5 * info["grad_norm"])
    assert a.num_updates == 1


@pytest.mark.parametrize("alpha", [1e-5, 1e-2])
def test_f_favouring_class_1_raises_mu_1_monotonically(alpha):
    comp = composition(alpha=alpha)
    f = torch.tensor([2.0, 30.0, 1.0])
    previous = float(comp.mu[1])
    for _ in range(200):
        comp.update(f)
        current = float(comp.mu[1])
        assert current > previous
        previous = current
    assert float(comp.mu[0]) > float(comp.mu[2])  # class 0 has the higher f of the other two


def test_equal_f_moves_towards_uniform():
    comp = composition(alpha=1e-2)
    comp.load_state_dict({**comp.state_dict(), "w": torch.tensor([1.5, -0.5, 0.2], dtype=torch.float64)})
    log_mu = torch.log_softmax(comp.w, 0)
    mean_log_mu = float((log_mu.exp() * log_mu).sum())
    entropy, mu_min, mu_max = comp.entropy(), float(comp.mu.min()), float(comp.mu.max())
    info = comp.update(torch.zeros(3))
    # g_k = -nu mu_k (log mu_k - sum_j mu_j log mu_j): positive exactly where log mu_k is below its mu-mean.
    assert torch.equal(torch.sign(info["grad"]), torch.sign(mean_log_mu - log_mu))
    assert info["entropy"] > entropy
    assert float(comp.mu.min()) > mu_min and float(comp.mu.max()) < mu_max
    # A constant added to f changes nothing (J_mu 1 = 0).
    torch.testing.assert_close(
        composition_gradient(comp.w, torch.full((3,), 7.0), 0.01),
        composition_gradient(comp.w, torch.zeros(3), 0.01),
    )


def test_nu_keeps_mu_away_from_zero_at_softmax_f_over_nu():
    # The stationary point of sum mu f + nu H(mu) is mu = softmax(f / nu): bounded away from 0 for nu > 0.
    f = torch.tensor([0.0, 0.03, 0.0], dtype=torch.float64)
    regularized_comp = composition(alpha=200.0, nu=0.01)
    unregularized = composition(alpha=200.0, nu=0.0)
    for _ in range(3000):
        regularized_comp.update(f)
        unregularized.update(f)
    torch.testing.assert_close(regularized_comp.mu, torch.softmax(f / 0.01, 0), rtol=1e-6, atol=1e-9)
    assert float(regularized_comp.mu.min()) > 0.04
    assert float(unregularized.mu.min()) < float(regularized_comp.mu.min()) / 2


@pytest.mark.parametrize(
    "f", [torch.zeros(2), torch.zeros(0, 3), torch.zeros(2, 2, 3), torch.tensor([1.0, float("nan"), 0.0])]
)
def test_update_rejects_bad_f_and_leaves_w_alone(f):
    comp = composition()
    with pytest.raises(ValueError, match="f "):
        comp.update(f)
    assert torch.equal(comp.w, torch.zeros(3, dtype=torch.float64)) and comp.num_updates == 0


# ---------------------------------------------------------------------- compositions (lines 6, 14)
@pytest.mark.parametrize("w", [[0.0, 0.0, 0.0], [1.0, -0.5, 0.3], [2.5, 0.0, -2.0]])
def test_class_frequencies_match_mu_without_repair(w):
    comp = composition(team_size=10, seed=11)
    comp.load_state_dict({**comp.state_dict(), "w": torch.tensor(w, dtype=torch.float64)})
    n = 2000
    classes = comp.sample_compositions(n)
    total = n * comp.team_size
    counts = counts_of(classes).sum(0).double()
    mu = comp.mu
    sd = torch.sqrt(total * mu * (1 - mu))
    z = z_for(3)  # 3 classes per parameter set (about 5.1)
    assert bool(((counts - total * mu).abs() <= z * sd).all()), (counts / total, mu)
    assert torch.equal(classes, classes.sort(1).values)  # slots sorted by class


def test_resample_draws_from_the_conditional_distribution():
    # team_size 4, >= 1 agent of each class: valid count vectors are the 3 permutations of (2, 1, 1), with
    # probabilities proportional to the multinomial pmf 4! / (2! 1! 1!) mu^counts.
    cfg = AlignmentConfig(init="uniform", min_per_class=1, repair="resample", max_resamples=200)
    comp = TeamComposition(3, 4, cfg, generator=torch.Generator().manual_seed(5))
    comp.load_state_dict({**comp.state_dict(), "w": torch.tensor([0.8, 0.0, -0.4], dtype=torch.float64)})
    mu = comp.mu
    patterns = torch.tensor([[2, 1, 1], [1, 2, 1], [1, 1, 2]])
    weight = (mu ** patterns.double()).prod(1)
    p = weight / weight.sum()
    n = 6000
    counts = counts_of(comp.sample_compositions(n))
    observed = (counts[:, None, :] == patterns[None]).all(-1).sum(0).double()
    assert int(observed.sum()) == n
    sd = torch.sqrt(n * p * (1 - p))
    assert bool(((observed - n * p).abs() <= z_for(3) * sd).all()), (observed / n, p)


@settings(max_examples=80, deadline=None)
@given(
    w=st.lists(st.floats(-4, 4), min_size=3, max_size=3),
    team_size=st.integers(1, 16),
    min_per_class=st.integers(0, 5),
    required=st.lists(st.booleans(), min_size=3, max_size=3),
    repair=st.sampled_from(["repair", "resample"]),
    seed=st.integers(0, 2**31),
)
def test_every_sampled_team_meets_the_minimum(w, team_size, min_per_class, required, repair, seed):
    required_t = torch.tensor(required)
    if min_per_class * int(required_t.sum()) > team_size:
        with pytest.raises(ValueError, match="cannot hold"):
            TeamComposition(
                3, team_size, AlignmentConfig(min_per_class=min_per_class), required_classes=required_t
            )
        return
    cfg = AlignmentConfig(init="uniform", min_per_class=min_per_class, repair=repair, max_resamples=3)
    comp = TeamComposition(
        3, team_size, cfg, required_classes=required_t, generator=torch.Generator().manual_seed(seed)
    )
    comp.load_state_dict({**comp.state_dict(), "w": torch.tensor(w, dtype=torch.float64)})
    classes = comp.sample_compositions(25)
    assert classes.shape == (25, team_size) and classes.dtype == torch.long
    assert bool((counts_of(classes) >= comp.minimum).all())


def minimal_changes_brute_force(team: tuple[int, ...], minimum: tuple[int, ...]) -> int:
    best = math.inf
    for candidate in itertools.product(range(3), repeat=len(team)):
        if all(candidate.count(k) >= m for k, m in enumerate(minimum)):
            best = min(best, sum(a != b for a, b in zip(candidate, team, strict=True)))
    return int(best)


@settings(max_examples=120, deadline=None)
@given(
    data=st.data(),
    team_size=st.integers(1, 6),
    seed=st.integers(0, 2**31),
)
def test_repair_changes_the_fewest_slots(data, team_size, seed):
    minimum = tuple(data.draw(st.lists(st.integers(0, 3), min_size=3, max_size=3)))
    if sum(minimum) > team_size:
        with pytest.raises(ValueError, match="more than team_size"):
            repair_compositions(torch.zeros(1, team_size, dtype=torch.long), torch.tensor(minimum))
        return
    teams = data.draw(st.lists(st.tuples(*[st.integers(0, 2)] * team_size), min_size=1, max_size=4))
    classes = torch.tensor(teams, dtype=torch.long)
    fixed = repair_compositions(classes, torch.tensor(minimum), torch.Generator().manual_seed(seed))
    assert bool((counts_of(fixed) >= torch.tensor(minimum)).all())
    changed = (fixed != classes).sum(1).tolist()
    assert changed == [minimal_changes_brute_force(t, minimum) for t in teams]


def test_repair_is_deterministic_given_the_generator_and_keeps_valid_teams():
    classes = torch.randint(0, 3, (200, 9), generator=torch.Generator().manual_seed(0))
    minimum = torch.tensor([3, 3, 2])
    a = repair_compositions(classes, minimum, torch.Generator().manual_seed(4))
    b = repair_compositions(classes, minimum, torch.Generator().manual_seed(4))
    assert torch.equal(a, b)
    valid = (counts_of(classes) >= minimum).all(1)
    assert bool(valid.any()) and bool((~valid).any())
    assert torch.equal(a[valid], classes[valid])


def test_sample_compositions_is_seeded():
    a, b, c = (composition(seed=s, min_per_class=3) for s in (9, 9, 10))
    first = a.sample_compositions(50)
    assert torch.equal(first, b.sample_compositions(50))
    assert not torch.equal(first, c.sample_compositions(50))


# ---------------------------------------------------------------------- teams from the elite archives
def test_sample_teams_draws_policies_in_proportion_to_phi():
    phi = [[0.1, 0.3, 0.6, 0.0], [1.0, 0.5], [0.0, 0.0, 0.0]]  # class 2: all Phi 0, uniform
    archives = [make_archive(p, num_params=3 + c, uid_offset=100 * c) for c, p in enumerate(phi)]
    comp = TeamComposition(
        3, 12, AlignmentConfig(init="uniform"), coupling=3, generator=torch.Generator().manual_seed(2)
    )
    sampled = comp.sample_teams(600, archives)
    assert isinstance(sampled, SampledTeams) and sampled.classes.shape == (600, 12)
    assert bool((counts_of(sampled.classes) >= 3).all())
    checks = [(c, j) for c, p in enumerate(phi) for j in range(len(p))]
    z = z_for(len(checks))
    for c, (draw, archive) in enumerate(zip(sampled.draws, archives, strict=True)):
        assert torch.equal(draw.mask, sampled.classes == c)
        m = int(draw.mask.sum())
        assert draw.flat.shape == (m, 3 + c) and len(draw) == m
        torch.testing.assert_close(draw.flat, archive.flat[draw.archive_indices])
        assert torch.equal(draw.uids, archive.uids[draw.archive_indices])
        weights = torch.tensor(phi[c], dtype=torch.float64)
        p = (
            weights / weights.sum()
            if float(weights.sum()) > 0
            else torch.full_like(weights, 1 / len(weights))
        )
        observed = torch.bincount(draw.archive_indices, minlength=len(phi[c])).double()
        sd = torch.sqrt(m * p * (1 - p))
        assert bool(((observed - m * p).abs() <= z * sd).all()), (c, observed / m, p)
        assert bool((observed[p == 0] == 0).all())


def test_sample_teams_is_deterministic_with_a_seed():
    archives = [make_archive([0.2, 0.7, 0.1], uid_offset=10 * c) for c in range(3)]

    def draw(seed):
        comp = TeamComposition(3, 9, coupling=2, generator=torch.Generator().manual_seed(seed))
        return comp.sample_teams(20, archives)

    a, b, c = draw(7), draw(7), draw(8)
    assert torch.equal(a.classes, b.classes)
    for x, y in zip(a.draws, b.draws, strict=True):
        assert torch.equal(x.archive_indices, y.archive_indices) and torch.equal(x.flat, y.flat)
    assert not torch.equal(a.classes, c.classes)  # another seed, other teams


def test_team_batch_places_pool_ids_on_the_slots_of_each_class():
    archives = [make_archive([0.5, 0.5]) for _ in range(3)]
    comp = TeamComposition(3, 6, coupling=1, generator=torch.Generator().manual_seed(0))
    sampled = comp.sample_teams(5, archives)
    ids = [torch.arange(len(d)) + 1000 * c for c, d in enumerate(sampled.draws)]
    teams = sampled.team_batch(ids)
    assert torch.equal(teams.classes, sampled.classes)
    for c, draw in enumerate(sampled.draws):
        assert torch.equal(teams.policy_ids[draw.mask], ids[c])
    assert bool((teams.policy_ids >= 0).all())
    with pytest.raises(ValueError, match=r"policy_ids\[0\] must be"):
        sampled.team_batch([torch.arange(len(sampled.draws[0]) + 1), ids[1], ids[2]])


def test_empty_archive_of_a_needed_class_is_an_error_naming_the_class():
    archives = [make_archive([0.5]), make_archive([]), make_archive([0.5])]
    comp = TeamComposition(3, 6, coupling=1, generator=torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="elite archive of class 1 is empty"):
        comp.sample_teams(3, archives)
    with pytest.raises(ValueError, match="one archive per class"):
        comp.sample_teams(3, archives[:2])


def test_empty_archive_of_an_unused_class_is_fine():
    # Class 2 is not required and has mu_2 = 0 (w_2 = -1e4): no slot needs its (empty) archive.
    cfg = AlignmentConfig(init="uniform", min_per_class=2)
    comp = TeamComposition(
        3,
        6,
        cfg,
        required_classes=torch.tensor([True, True, False]),
        generator=torch.Generator().manual_seed(0),
    )
    comp.load_state_dict({**comp.state_dict(), "w": torch.tensor([0.0, 0.0, -1e4], dtype=torch.float64)})
    sampled = comp.sample_teams(4, [make_archive([0.5]), make_archive([0.5]), make_archive([], num_params=7)])
    assert len(sampled.draws[2]) == 0 and sampled.draws[2].flat.shape == (0, 7)
    assert not bool((sampled.classes == 2).any())


# ---------------------------------------------------------------------- checkpointing
def test_state_dict_round_trip_continues_the_same_stream():
    a = TeamComposition(3, 12, coupling=3, generator=torch.Generator().manual_seed(1))
    a.update(torch.tensor([1.0, 5.0, 2.0]))
    a.sample_compositions(3)
    state = a.state_dict()
    b = TeamComposition(3, 12, coupling=3, generator=torch.Generator().manual_seed(99))
    b.load_state_dict(state)
    assert torch.equal(a.w, b.w) and b.num_updates == 1
    assert torch.equal(a.sample_compositions(40), b.sample_compositions(40))
    a.update(torch.tensor([0.0, 1.0, 0.0]))
    b.update(torch.tensor([0.0, 1.0, 0.0]))
    assert torch.equal(a.w, b.w)
    with pytest.raises(ValueError, match="num_classes"):
        TeamComposition(2, 12, coupling=3).load_state_dict(state)
    with pytest.raises(ValueError, match="w must be"):
        b.load_state_dict({**state, "w": torch.tensor([0.0, float("inf"), 0.0])})


# ---------------------------------------------------------------------- cumulative f_i (issue 11)
def test_cumulative_f_step_is_the_closed_form_and_moves_mu_where_the_elite_mean_does_not():
    """f_i as DA-IM's class_fitness="cumulative" feeds it: the (3,) sum over every team of N generations. One step
    is w + alpha * J_mu^T (f - nu log mu) exactly; at the paper's alpha = 1e-5 it moves mu by percents, while the
    mean over a generation's elite teams leaves mu within 1e-4 of where it was."""
    gen = torch.Generator().manual_seed(7)
    rates = torch.tensor([0.5, 2.0, 1.0], dtype=torch.float64)  # ores per team and episode; class 1 does the most
    per_team = torch.poisson(rates.expand(100 * 50, 3), generator=gen)  # 100 teams x 50 generations
    cumulative = per_team.sum(0)
    for f, moves in ((cumulative, True), (per_team[:10], False)):
        comp = TeamComposition(3, 12, AlignmentConfig(), coupling=3, generator=torch.Generator().manual_seed(0))
        w0, mu0 = comp.w, comp.mu
        info = comp.update(f)
        f_fed = f if f.dim() == 1 else f.mean(0)
        torch.testing.assert_close(info["f"], f_fed, rtol=0, atol=0)
        torch.testing.assert_close(comp.w, w0 + 1e-5 * composition_gradient(w0, f_fed, 0.01), rtol=0, atol=1e-15)
        gain = float(comp.mu[1] - mu0[1])
        assert gain > 0  # the class with the largest f_i gains weight
        assert float(comp.mu[0] - mu0[0]) < 0  # the smallest loses it
        assert (gain > 1e-3) if moves else (gain < 1e-4), gain


def test_sample_teams_per_team_gives_every_slot_of_a_class_its_team_s_one_draw():
    """per_team=True: one draw per (team, class), repeated over the team's slots of that class, and the draws
    still follow Phi / sum Phi (z-tolerance over 400 teams' draws, as above)."""
    phi = [[0.1, 0.3, 0.6], [1.0, 0.5], [0.2, 0.8]]
    archives = [make_archive(p, num_params=3, uid_offset=100 * c) for c, p in enumerate(phi)]
    comp = TeamComposition(3, 12, AlignmentConfig(init="uniform"), coupling=3, generator=torch.Generator().manual_seed(4))
    sampled = comp.sample_teams(400, archives, per_team=True)
    z = z_for(sum(len(p) for p in phi))
    for c, draw in enumerate(sampled.draws):
        assert torch.equal(draw.mask, sampled.classes == c)
        per_slot = torch.full(draw.mask.shape, -1, dtype=torch.long)
        per_slot[draw.mask] = draw.uids
        team_draws = []
        for t in range(400):
            mine = per_slot[t][draw.mask[t]]
            assert mine.unique().numel() == 1  # the class's slots of a team share one policy
            team_draws.append(int(mine[0]) - 100 * c)
            torch.testing.assert_close(draw.flat[draw.mask[: t + 1].sum() - 1], archives[c].flat[team_draws[-1]])
        p = torch.tensor(phi[c], dtype=torch.float64)
        p = p / p.sum()
        observed = torch.bincount(torch.tensor(team_draws), minlength=len(phi[c])).double()
        assert bool(((observed - 400 * p).abs() <= z * torch.sqrt(400 * p * (1 - p))).all()), (c, observed, p)


def test_sample_teams_takes_any_elite_source():
    """Issue 12: not only the library's archives: anything with device, len, flat, uids and sample (EliteSource)."""

    class Best:
        """Draws its best entry every time."""

        def __init__(self, flat, uids):
            self.flat, self.uids, self.device = flat, uids, flat.device

        def __len__(self):
            return self.flat.shape[0]

        def sample(self, n, generator=None):
            idx = torch.full((n,), self.flat.shape[0] - 1, dtype=torch.long)
            return idx, self.flat[idx]

    comp = TeamComposition(2, 4, generator=torch.Generator().manual_seed(0))
    sources = [Best(torch.full((3, 5), float(c)), torch.arange(3) + 10 * c) for c in range(2)]
    new = comp.sample_teams(6, sources)
    for c in range(2):
        draw = new.draws[c]
        assert torch.equal(draw.uids, torch.full_like(draw.uids, 10 * c + 2))
        assert bool((draw.flat == float(c)).all()) and draw.flat.shape[0] == int((new.classes == c).sum())


# ---------------------------------------------------------------------- selection weighting (issue 28)
NEGATIVE_COSTS = [[-3.0, -1.0, -1.0, 0.5], [-10.0, -2.0], [2.0, 0.0, -4.0]]


def todays_sample_teams(comp: TeamComposition, n: int, archives: list, per_team: bool) -> tuple:
    """``sample_teams`` as it was before the weightings, with its draw copied verbatim: (classes, indices per
    class)."""
    classes = comp.sample_compositions(n)
    indices = []
    for c, archive in enumerate(archives):
        mask = classes == c
        m = int(mask.sum())
        if m == 0:
            indices.append(torch.empty(0, dtype=torch.long))
            continue
        weights = archive.phi.clamp(min=0.0)
        if not bool((weights > 0).any()):
            weights = torch.ones_like(weights)
        if per_team:
            has = mask.any(1)
            drawn = torch.multinomial(weights, int(has.sum()), replacement=True, generator=comp.generator)
            team_draw = torch.cumsum(has.long(), 0) - 1
            drawn = drawn[team_draw.unsqueeze(1).expand_as(mask)[mask]]
        else:
            drawn = torch.multinomial(weights, m, replacement=True, generator=comp.generator)
        indices.append(drawn)
    return classes, indices


def hand_probabilities(name: str, phi: list[float]) -> list[float]:
    """Exact probabilities of a weighting, one entry at a time (rank: 1 for the lowest, ties share the mean)."""
    if name == "rank":
        weights = [sum(y < x for y in phi) + (sum(y == x for y in phi) + 1) / 2 for x in phi]
    else:  # "shifted"
        weights = [x - min(phi) + 1e-6 for x in phi]
    return [w / sum(weights) for w in weights]


@pytest.mark.parametrize("per_team", [False, True])
def test_default_sample_teams_is_todays_draw_bit_for_bit(per_team):
    archives = [make_archive(p, uid_offset=10 * c) for c, p in enumerate([[0.1, 0.6, 0.0], [0.3], [0.0, 0.0]])]
    ours, theirs = (TeamComposition(3, 12, coupling=3, generator=torch.Generator().manual_seed(4)) for _ in "ab")
    for _ in range(3):  # successive calls keep consuming the generator identically
        new = ours.sample_teams(50, archives, per_team=per_team)
        classes, indices = todays_sample_teams(theirs, 50, archives, per_team)
        assert torch.equal(new.classes, classes)
        for draw, drawn in zip(new.draws, indices, strict=True):
            assert torch.equal(draw.archive_indices, drawn)
        assert torch.equal(ours.generator.get_state(), theirs.generator.get_state())


@pytest.mark.parametrize("name", ["rank", "shifted"])
def test_sample_teams_weighting_draws_the_reference_probabilities(name):
    archives = [make_archive(p, uid_offset=10 * c) for c, p in enumerate(NEGATIVE_COSTS)]
    comp = TeamComposition(3, 12, AlignmentConfig(init="uniform", min_per_class=0), weighting=name,
                           generator=torch.Generator().manual_seed(9))
    sampled = comp.sample_teams(4000, archives)  # about 16000 slots per class
    z = z_for(sum(len(p) for p in NEGATIVE_COSTS))
    for c, draw in enumerate(sampled.draws):
        m = len(draw)
        p = torch.tensor(hand_probabilities(name, NEGATIVE_COSTS[c]), dtype=torch.float64)
        observed = torch.bincount(draw.archive_indices, minlength=len(p)).double()
        assert bool(((observed - m * p).abs() <= z * torch.sqrt(m * p * (1 - p))).all()), (c, observed / m, p)
    # The same tolerance tells it from the default, which draws no entry below 0 while another is above 0.
    default = TeamComposition(3, 12, AlignmentConfig(init="uniform", min_per_class=0),
                              generator=torch.Generator().manual_seed(9))
    with pytest.warns(UserWarning, match="weighting='rank'"):
        plain = default.sample_teams(4000, archives)
    assert bool((plain.draws[2].archive_indices == 0).all())  # Phi 2.0 is the only positive one
    assert int((sampled.draws[2].archive_indices != 0).sum()) > 1000


def test_sample_teams_warns_on_negative_phi_only_with_the_default():
    negative = [make_archive(p, uid_offset=10 * c) for c, p in enumerate(NEGATIVE_COSTS)]
    fine = [make_archive([0.0, 0.4, 1.0], uid_offset=10 * c) for c in range(3)]
    comp = TeamComposition(3, 6, coupling=1, generator=torch.Generator().manual_seed(0))
    with pytest.warns(UserWarning, match=r"negative.*TeamComposition\(\.\.\., weighting=\.\.\.\)"):
        comp.sample_teams(10, negative)
    ranked = TeamComposition(3, 6, coupling=1, weighting="rank", generator=torch.Generator().manual_seed(0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails
        comp.sample_teams(10, fine)
        ranked.sample_teams(10, negative)
        ranked.sample_teams(10, negative, per_team=True)


def test_bad_weighting_is_refused_at_construction():
    with pytest.raises(ValueError, match=r"weighting must be one of \['proportional', 'rank', 'shifted'\]"):
        TeamComposition(3, 6, weighting="best")
    with pytest.raises(TypeError, match="weighting must be"):
        TeamComposition(3, 6, weighting=0.5)


def test_the_step_is_set_by_alpha_times_the_credit_spread():
    """TeamComposition's docstring: only alpha * F matters (from uniform mu, where the entropy term is 0);
    1e-4 leaves mu at 1/3 over 100 updates, 10 collapses it in one."""

    def mu_after(alpha: float, credit: float, updates: int = 1) -> torch.Tensor:
        comp = composition(alpha=alpha)
        for _ in range(updates):
            comp.update(torch.tensor([0.0, credit, 0.0]))
        return comp.mu

    torch.testing.assert_close(mu_after(1e-5, 1e4), mu_after(1e-2, 10.0))
    torch.testing.assert_close(mu_after(1e-3, 1.0), mu_after(1e-5, 100.0))
    assert float((mu_after(1e-5, 10.0, updates=100) - 1 / 3).abs().max()) < 1e-3
    assert float(mu_after(1.0, 10.0)[1]) > 0.9
