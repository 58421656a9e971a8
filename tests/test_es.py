"""OpenAI-ES (Algorithm 1): the update rule, its expectation, improvement on known objectives, the protocol.

Margins are derived, not tuned:

* Plain ES on the sphere ``F = -||theta - t||^2``: with ``d = theta - t``, ``D = ||d||^2``, ``q = ||eps||^2``,
  the estimator ``g = 1/(Z sigma) sum F_i eps_i`` has ``E[g] = -2 d`` and
  ``E[F^2 q] = D^2 P + 4 sigma^2 D (P+2) + 2 D sigma^2 P (P+2) + sigma^4 P (P+2) (P+4)``, so one step gives
  exactly ``E[D'] = D - 4 lr D + lr^2 (4 D + (E[F^2 q] / sigma^2 - 4 D) / Z)``. Iterating that map predicts
  the improvement after N steps.
* Rank-normalised antithetic ES: when sigma is small against ||d||, the ranks are those of ``-/+ d.eps_j``;
  over M = Z/2 pairs the step along ``-d/||d||`` has mean ``2 c_M / (Z sigma)`` with
  ``c_M = M (sqrt(2/pi) + 2 (M-1)/sqrt(pi)) / (2 (2M-1))`` (order statistics of half-normals), and the
  perpendicular part has ``E||.||^2 = 4 (P-1) S_w / (Z sigma)^2`` with ``S_w = M (2M+1) / (12 (2M-1))``.
* The linear objective ``F = w . theta`` gives ``E[g] = w`` with per-coordinate variance
  ``(c^2 + ||w||^2 + w_k^2) / Z``, ``c = w . theta / sigma`` (antithetic: ``(||w||^2 + w_k^2) / (Z/2)``).
"""

from __future__ import annotations

import io
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from daim_torchrl.es import ESConfig, OpenAIES, centered_ranks

DT = torch.float64


def sphere(target: torch.Tensor, offset: float = 0.0):
    """F(x) = offset - ||x - target||^2, (Z, P) -> (Z,)."""
    return lambda x: offset - ((x - target) ** 2).sum(-1)


def predicted_plain(D: float, P: int, Z: int, sigma: float, lr: float, steps: int) -> float:
    """E[||theta_N - t||^2] for plain ES on the sphere, iterating the exact one-step map (module docstring)."""
    s2 = sigma**2
    for _ in range(steps):
        ef2q = D * D * P + 4 * s2 * D * (P + 2) + 2 * D * s2 * P * (P + 2) + s2 * s2 * P * (P + 2) * (P + 4)
        eg2 = 4 * D + (ef2q / s2 - 4 * D) / Z
        D = D - 4 * lr * D + lr * lr * eg2
    return D


def predicted_rank_antithetic(D: float, P: int, Z: int, sigma: float, lr: float, steps: int) -> float:
    """Predicted ||theta_N - t||^2 for rank-normalised antithetic ES on the sphere (module docstring)."""
    M = Z // 2
    c_m = M * (math.sqrt(2 / math.pi) + 2 * (M - 1) / math.sqrt(math.pi)) / (2 * (2 * M - 1))
    s_w = M * (2 * M + 1) / (12 * (2 * M - 1))
    along = 2 * c_m / (Z * sigma)
    perp2 = 4 * (P - 1) * s_w / (Z * sigma) ** 2
    for _ in range(steps):
        D = D - 2 * lr * along * math.sqrt(D) + lr * lr * (along**2 + perp2)
    return D


# ---------------------------------------------------------------------------------------------- improvement
def test_plain_es_improves_sphere_as_predicted():
    """Algorithm 1 as is (no shaping, independent eps) in P = 100 dims: the distance to the optimum falls as
    the estimator's exact expectation predicts. Over seeds 0..19 the ratio observed/predicted improvement
    lies in [0.89, 1.09] (sd about 0.05); the assertion allows [0.8, 1.2]."""
    P, Z, sigma, lr, N = 100, 64, 0.1, 0.001, 300
    g = torch.Generator().manual_seed(0)
    target = 0.1 * torch.randn(P, generator=g, dtype=DT)
    es = OpenAIES(torch.zeros(P, dtype=DT), ESConfig(num_perturbations=Z, sigma=sigma, lr=lr), generator=g)
    F = sphere(target)
    before = -float(F(es.theta[None]))
    for _ in range(N):
        es.step(F)
    after = -float(F(es.theta[None]))
    predicted = before - predicted_plain(before, P, Z, sigma, lr, N)
    assert predicted > 0.5 * before  # the prediction itself is a clear improvement (about 63%)
    assert 0.8 * predicted <= before - after <= 1.2 * predicted


def test_rank_antithetic_es_improves_shifted_sphere_as_predicted():
    """Shifted sphere (optimum at t ~ N(0, I), offset 1000 that only the ranks ignore) in P = 200 dims with
    rank normalisation and antithetic pairs, at the default sigma. Over seeds 0..19 the ratio
    observed/predicted improvement lies in [0.96, 1.05]; the assertion allows [0.85, 1.15]."""
    P, Z, sigma, lr, N = 200, 32, 0.02, 0.005, 50
    g = torch.Generator().manual_seed(1)
    target = torch.randn(P, generator=g, dtype=DT)
    cfg = ESConfig(num_perturbations=Z, sigma=sigma, lr=lr, antithetic=True, rank_normalize=True)
    es = OpenAIES(torch.zeros(P, dtype=DT), cfg, generator=g)
    F = sphere(target, offset=1000.0)
    before = float(((es.theta - target) ** 2).sum())
    for _ in range(N):
        es.step(F)
    after = float(((es.theta - target) ** 2).sum())
    predicted = before - predicted_rank_antithetic(before, P, Z, sigma, lr, N)
    assert predicted > 0.3 * before
    assert 0.85 * predicted <= before - after <= 1.15 * predicted


# ---------------------------------------------------------------------------------------------- exact update
def _tiny_objective(x: torch.Tensor) -> torch.Tensor:
    return torch.sin(3 * x[:, 0]) - x[:, 1] ** 2 + 0.5


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"weight_decay": 0.3},
        {"rank_normalize": True},
    ],
    ids=["plain", "weight_decay", "rank"],
)
def test_update_matches_hand_computed_reference(kwargs):
    """Z=3, P=2: re-seed, redraw eps, and recompute theta_1 with a Python loop (Algorithm 1 line 4)."""
    Z, sigma, lr, seed = 3, 0.1, 0.05, 7
    cfg = ESConfig(num_perturbations=Z, sigma=sigma, lr=lr, **kwargs)
    theta0 = torch.tensor([0.3, -0.2], dtype=DT)
    es = OpenAIES(theta0, cfg, generator=torch.Generator().manual_seed(seed))
    candidates = es.ask()
    eps = torch.randn((Z, 2), generator=torch.Generator().manual_seed(seed), dtype=DT)
    assert torch.equal(candidates, theta0 + sigma * eps)
    F = _tiny_objective(candidates)
    es.tell(F)

    f = [float(v) for v in F]
    if cfg.rank_normalize:  # distinct values: ranks 0, 1, 2 -> -0.5, 0, 0.5
        order = sorted(range(Z), key=lambda i: f[i])
        f = [0.0] * Z
        for rank, i in enumerate(order):
            f[i] = rank / (Z - 1) - 0.5
    expected = []
    for k in range(2):
        g_k = sum(f[i] * float(eps[i, k]) for i in range(Z)) / (Z * sigma)
        expected.append(float(theta0[k]) + lr * (g_k - cfg.weight_decay * float(theta0[k])))
    torch.testing.assert_close(es.theta, torch.tensor(expected, dtype=DT), rtol=0, atol=1e-15)


def test_antithetic_update_matches_hand_computed_reference():
    """Z=4 antithetic: eps = [e; -e] from one (2, P) draw; g = 1/(Z sigma) sum_j (F_j+ - F_j-) e_j."""
    Z, sigma, lr, seed = 4, 0.1, 0.05, 3
    theta0 = torch.tensor([0.3, -0.2], dtype=DT)
    es = OpenAIES(theta0, ESConfig(num_perturbations=Z, sigma=sigma, lr=lr, antithetic=True),
                  generator=torch.Generator().manual_seed(seed))
    candidates = es.ask()
    e = torch.randn((2, 2), generator=torch.Generator().manual_seed(seed), dtype=DT)
    assert torch.equal(candidates, theta0 + sigma * torch.cat([e, -e]))
    F = _tiny_objective(candidates)
    es.tell(F)
    expected = [
        float(theta0[k]) + lr * sum((float(F[j]) - float(F[j + 2])) * float(e[j, k]) for j in range(2)) / (Z * sigma)
        for k in range(2)
    ]
    torch.testing.assert_close(es.theta, torch.tensor(expected, dtype=DT), rtol=0, atol=1e-15)


def test_adam_matches_reference_recursion():
    """Two Adam steps against the recursion of the Salimans et al. reference code (ascent form)."""
    Z, sigma, lr, seed = 3, 0.1, 0.05, 11
    b1, b2, ae = 0.9, 0.999, 1e-8
    theta0 = torch.tensor([0.3, -0.2], dtype=DT)
    es = OpenAIES(theta0, ESConfig(num_perturbations=Z, sigma=sigma, lr=lr, optimizer="adam"),
                  generator=torch.Generator().manual_seed(seed))
    ref = torch.Generator().manual_seed(seed)
    theta, m, v = [0.3, -0.2], [0.0, 0.0], [0.0, 0.0]
    for t in (1, 2):
        eps = torch.randn((Z, 2), generator=ref, dtype=DT)
        F = _tiny_objective(torch.tensor(theta, dtype=DT) + sigma * eps)
        es.tell(_tiny_objective(es.ask()))
        a = lr * math.sqrt(1 - b2**t) / (1 - b1**t)
        for k in range(2):
            g_k = sum(float(F[i]) * float(eps[i, k]) for i in range(Z)) / (Z * sigma)
            m[k] = b1 * m[k] + (1 - b1) * g_k
            v[k] = b2 * v[k] + (1 - b2) * g_k * g_k
            theta[k] += a * m[k] / (math.sqrt(v[k]) + ae)
    torch.testing.assert_close(es.theta, torch.tensor(theta, dtype=DT), rtol=0, atol=1e-14)


# ---------------------------------------------------------------------------------------------- expectation
@pytest.mark.parametrize("antithetic", [False, True], ids=["independent", "antithetic"])
def test_linear_objective_expected_update_is_lr_times_w(antithetic):
    """F = w . theta: E[theta_1 - theta_0] = lr * w. R independent steps from the same theta_0; the mean of
    (theta_1 - theta_0) / lr must be within 4.5 standard errors of w in every coordinate (standard error from
    the estimator's variance, module docstring), and the empirical variance must match that formula (ratio in
    [0.7, 1.4]; the sample variance of R = 400 draws has relative sd sqrt(2/R) = 0.07 if Gaussian, and over
    seeds 0..29 the 6 ratios stay in [0.83, 1.24], max |z| 2.9)."""
    P, Z, sigma, lr, R = 6, 50, 0.02, 0.1, 400
    g = torch.Generator().manual_seed(5)
    w = torch.randn(P, generator=g, dtype=DT)
    theta0 = 0.01 * torch.randn(P, generator=g, dtype=DT)
    es = OpenAIES(theta0, ESConfig(num_perturbations=Z, sigma=sigma, lr=lr, antithetic=antithetic), generator=g)
    steps = torch.empty(R, P, dtype=DT)
    for r in range(R):
        es.reset(theta0)
        es.step(lambda x: x @ w)
        steps[r] = (es.theta - theta0) / lr
    if antithetic:
        var = (w.pow(2).sum() + w.pow(2)) / (Z // 2)
    else:
        c = float(w @ theta0) / sigma
        var = (c**2 + w.pow(2).sum() + w.pow(2)) / Z
    z_scores = (steps.mean(0) - w) / (var / R).sqrt()
    assert z_scores.abs().max() < 4.5, z_scores
    ratio = steps.var(0) / var
    assert bool(((ratio > 0.7) & (ratio < 1.4)).all()), ratio


# ---------------------------------------------------------------------------------------------- options
def test_antithetic_pairs_are_exact_negatives():
    es = OpenAIES(torch.zeros(7, dtype=DT), ESConfig(num_perturbations=10, sigma=0.5, antithetic=True),
                  generator=torch.Generator().manual_seed(0))
    cand = es.ask()  # theta = 0, so the candidates are sigma * eps exactly
    assert torch.equal(cand[5:], -cand[:5])
    assert not torch.equal(cand[0], cand[1])


def test_antithetic_cancels_a_constant_objective():
    es = OpenAIES(torch.ones(5, dtype=DT), ESConfig(num_perturbations=8, antithetic=True),
                  generator=torch.Generator().manual_seed(0))
    es.ask()
    info = es.tell(torch.full((8,), 123.0))
    assert info["grad_norm"] < 1e-9


def _brute_force_ranks(f: list[float]) -> list[float]:
    n = len(f)
    return [(sum(b < a for b in f) + (sum(b == a for b in f) - 1) / 2) / (n - 1) - 0.5 for a in f]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=2, max_size=40))
def test_centered_ranks_match_brute_force(values):
    f = torch.tensor(values, dtype=DT)
    r = centered_ranks(f)
    torch.testing.assert_close(r, torch.tensor(_brute_force_ranks(values), dtype=DT), rtol=0, atol=1e-12)
    assert float(r.min()) >= -0.5 and float(r.max()) <= 0.5
    assert abs(float(r.sum())) < 1e-9
    if len(set(values)) == len(values):
        assert float(r.min()) == -0.5 and float(r.max()) == 0.5


def test_rank_normalised_step_is_invariant_to_monotone_fitness_transforms():
    cfg = ESConfig(num_perturbations=12, rank_normalize=True)
    thetas = []
    for transform in (lambda f: f, lambda f: 1e6 * f - 3.0, lambda f: torch.exp(f / 10)):
        es = OpenAIES(torch.zeros(9, dtype=DT), cfg, generator=torch.Generator().manual_seed(4))
        for _ in range(5):
            es.step(lambda x, t=transform: t(-(x - 1.0).pow(2).sum(-1)))
        thetas.append(es.theta)
    assert torch.equal(thetas[0], thetas[1]) and torch.equal(thetas[0], thetas[2])


def test_rank_normalised_all_equal_fitness_does_not_move_theta():
    """Ties share their mean rank, so equal fitness gives a zero step, not a drift along eps_Z - eps_1."""
    es = OpenAIES(torch.ones(4, dtype=DT), ESConfig(num_perturbations=6, rank_normalize=True),
                  generator=torch.Generator().manual_seed(0))
    es.ask()
    es.tell(torch.zeros(6))
    assert torch.equal(es.theta, torch.ones(4, dtype=DT))


def test_step_calls_objective_once_on_the_whole_batch():
    calls = []

    def objective(x):
        calls.append(tuple(x.shape))
        return x.sum(-1)

    es = OpenAIES(torch.zeros(5), ESConfig(num_perturbations=8), generator=torch.Generator().manual_seed(0))
    es.step(objective)
    assert calls == [(8, 5)]


def test_candidates_follow_theta_dtype_and_theta_is_a_copy():
    theta0 = torch.zeros(3, dtype=torch.float32)
    es = OpenAIES(theta0, generator=torch.Generator().manual_seed(0))
    cand = es.ask()
    assert cand.shape == (ESConfig().num_perturbations, 3) and cand.dtype == torch.float32
    es.tell(cand.sum(-1))
    assert torch.equal(theta0, torch.zeros(3))  # the caller's tensor is never written
    t = es.theta
    t += 1.0
    assert not torch.equal(t, es.theta)


# ---------------------------------------------------------------------------------------------- protocol
def _es(**kwargs) -> OpenAIES:
    return OpenAIES(torch.zeros(4, dtype=DT), ESConfig(num_perturbations=6, **kwargs),
                    generator=torch.Generator().manual_seed(0))


def test_ask_twice_raises():
    es = _es()
    es.ask()
    with pytest.raises(RuntimeError, match="ask"):
        es.ask()


def test_tell_without_ask_raises():
    es = _es()
    with pytest.raises(RuntimeError, match="without ask"):
        es.tell(torch.zeros(6))
    es.ask()
    es.tell(torch.zeros(6))
    with pytest.raises(RuntimeError, match="without ask"):
        es.tell(torch.zeros(6))


@pytest.mark.parametrize("bad", [torch.zeros(5), torch.zeros(7), torch.zeros(6, 1), torch.tensor(1.0)])
def test_tell_with_wrong_length_names_fitness_and_keeps_the_ask(bad):
    es = _es()
    es.ask()
    with pytest.raises(ValueError, match="fitness"):
        es.tell(bad)
    assert es.pending
    es.tell(torch.arange(6.0))  # a corrected fitness is accepted
    assert not es.pending and es.iteration == 1


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_tell_with_non_finite_fitness_raises(value):
    es = _es()
    es.ask()
    f = torch.zeros(6)
    f[2] = value
    with pytest.raises(ValueError, match=r"iteration 0.*non-finite.*\[2\]"):
        es.tell(f)
    assert torch.equal(es.theta, torch.zeros(4, dtype=DT))


def test_step_drops_the_ask_when_the_objective_fails():
    es = _es()

    def broken(x):
        raise KeyError("rollout failed")

    with pytest.raises(KeyError):
        es.step(broken)
    with pytest.raises(ValueError, match="non-finite"):
        es.step(lambda x: torch.full((6,), float("nan")))
    assert not es.pending and torch.equal(es.theta, torch.zeros(4, dtype=DT))
    es.step(lambda x: x.sum(-1))
    assert es.iteration == 1


def test_tell_accepts_a_list():
    es = _es()
    es.ask()
    es.tell([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    assert es.iteration == 1


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("num_perturbations", 0),
        ("num_perturbations", 2.0),
        ("num_perturbations", True),
        ("sigma", 0.0),
        ("sigma", float("nan")),
        ("lr", -0.1),
        ("lr", float("inf")),
        ("antithetic", 1),
        ("rank_normalize", "yes"),
        ("weight_decay", -1e-3),
        ("optimizer", "rmsprop"),
        ("adam_betas", (0.9, 1.0)),
        ("adam_betas", (0.9,)),
        ("adam_eps", 0.0),
    ],
)
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=rf"ESConfig\.{field}"):
        ESConfig(**{field: value})


def test_config_cross_field_validation():
    with pytest.raises(ValueError, match=r"ESConfig\.num_perturbations.*even"):
        ESConfig(num_perturbations=5, antithetic=True)
    with pytest.raises(ValueError, match=r"ESConfig\.num_perturbations.*rank"):
        ESConfig(num_perturbations=1, rank_normalize=True)
    assert ESConfig(num_perturbations=1).num_perturbations == 1


@pytest.mark.parametrize(
    "theta",
    [torch.zeros(2, 3), torch.zeros(0), torch.zeros(3, dtype=torch.long), torch.tensor([0.0, float("nan")])],
    ids=["2d", "empty", "integer", "nan"],
)
def test_bad_theta_raises(theta):
    with pytest.raises(ValueError, match="theta"):
        OpenAIES(theta)


def test_config_must_be_an_esconfig():
    with pytest.raises(TypeError, match="ESConfig"):
        OpenAIES(torch.zeros(3), {"sigma": 0.1})


# ---------------------------------------------------------------------------------------------- reproducibility
def _trajectory(seed: int, steps: int = 5) -> torch.Tensor:
    es = OpenAIES(torch.zeros(10, dtype=DT), ESConfig(num_perturbations=8, rank_normalize=True),
                  generator=torch.Generator().manual_seed(seed))
    for _ in range(steps):
        es.step(sphere(torch.ones(10, dtype=DT)))
    return es.theta


def test_same_seed_same_run_other_seed_other_run():
    assert torch.equal(_trajectory(0), _trajectory(0))
    assert not torch.equal(_trajectory(0), _trajectory(1))


def test_default_generator_follows_the_global_seed():
    runs = []
    for _ in range(2):
        torch.manual_seed(123)
        es = OpenAIES(torch.zeros(3))
        runs.append(es.ask())
    assert torch.equal(runs[0], runs[1])


@pytest.mark.parametrize("optimizer", ["sgd", "adam"])
def test_state_dict_round_trip_mid_protocol(optimizer):
    cfg = ESConfig(num_perturbations=6, optimizer=optimizer, antithetic=True)
    F = sphere(torch.ones(4, dtype=DT))
    a = OpenAIES(torch.zeros(4, dtype=DT), cfg, generator=torch.Generator().manual_seed(0))
    for _ in range(3):
        a.step(F)
    cand = a.ask()
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b = OpenAIES(torch.full((4,), 9.0, dtype=DT), cfg, generator=torch.Generator().manual_seed(99))
    b.load_state_dict(torch.load(buffer))
    assert b.pending and b.iteration == 3
    a.tell(F(cand))
    b.tell(F(cand))
    assert torch.equal(a.theta, b.theta)
    assert torch.equal(a.ask(), b.ask())


def test_load_state_dict_checks_shapes():
    a = OpenAIES(torch.zeros(4, dtype=DT), ESConfig(num_perturbations=6), generator=torch.Generator())
    a.ask()
    state = a.state_dict()
    other_p = OpenAIES(torch.zeros(5, dtype=DT), ESConfig(num_perturbations=6), generator=torch.Generator())
    with pytest.raises(ValueError, match="theta"):
        other_p.load_state_dict(state)
    other_z = OpenAIES(torch.zeros(4, dtype=DT), ESConfig(num_perturbations=8), generator=torch.Generator())
    with pytest.raises(ValueError, match="pending_eps"):
        other_z.load_state_dict(state)


def test_reset_restarts_from_a_new_mean():
    es = _es(optimizer="adam")
    es.step(lambda x: x.sum(-1))
    es.ask()
    es.reset(torch.full((4,), 2.0))
    assert not es.pending and es.iteration == 0 and torch.equal(es.theta, torch.full((4,), 2.0, dtype=DT))
    with pytest.raises(ValueError, match="theta"):
        es.reset(torch.zeros(3))


@pytest.mark.gpu
def test_cuda_theta_with_cpu_generator():
    theta = torch.zeros(16, device="cuda")
    es = OpenAIES(theta, ESConfig(num_perturbations=8), generator=torch.Generator().manual_seed(0))
    cand = es.ask()
    assert cand.device.type == "cuda"
    cpu = OpenAIES(torch.zeros(16), ESConfig(num_perturbations=8), generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(cand.cpu(), cpu.ask())
    es.tell(cand.sum(-1))
    assert es.theta.device.type == "cuda"
    es_default = OpenAIES(theta, ESConfig(num_perturbations=8))
    assert es_default.ask().device.type == "cuda"
