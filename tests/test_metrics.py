"""Reported metrics: EAV against a pure-Python oracle, bins by hand, TV properties, fitness and coverage."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from daim_torchrl import keys, metrics
from daim_torchrl.archives import EliteArchive
from daim_torchrl.envs import make_env
from daim_torchrl.metrics import (
    EAVConfig,
    action_distributions,
    bin_actions,
    coverage,
    eav_per_class,
    expected_action_variance,
    mean_pairwise_distance,
    mean_pairwise_tv,
    states_from_trajectories,
    tv_distance,
)
from daim_torchrl.policies import ActorConfig, PolicyPool, flat_to_module, make_actor, num_params
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch

ACTOR = ActorConfig(obs_dim=4, hidden_dim=8)
# Hypothesis runs are derandomized: an oracle comparison can only disagree when an action lies within float
# rounding (~1e-7) of a bin boundary, which a fixed example set either hits or not, reproducibly.
HYP = settings(max_examples=40, deadline=None, derandomize=True)


# ---------------------------------------------------------------- helpers and the pure-Python oracle
def random_policies(n: int, seed: int, scale: float = 3.0) -> torch.Tensor:
    """``(n, P)`` random policies; ``scale`` spreads their actions over all bins (default init stays near 0)."""
    pool = PolicyPool(ACTOR, n, generator=torch.Generator().manual_seed(seed))
    return pool.get_flat(pool.init_random(n)) * scale


def fixed_action_policies(actions: torch.Tensor) -> torch.Tensor:
    """Policies with zero weights whose output bias makes them always output ``actions (n, 3)``."""
    flat = torch.zeros(actions.shape[0], num_params(ACTOR))
    flat[:, -3:] = torch.atanh(actions)  # the output bias is the last action_dim entries of the flat layout
    return flat


def one_action_per_bin(cfg: EAVConfig) -> torch.Tensor:
    """``(num_bins, 3)`` actions, one at the centre of every bin, in bin order."""
    width = 2 * math.pi / cfg.sectors
    moves = [(0.0, 0.0)] + [
        (0.8 * math.cos(k * width), 0.8 * math.sin(k * width)) for k in range(cfg.sectors)
    ]
    return torch.tensor([[dx, dy, fire] for fire in (-0.5, 0.5) for dx, dy in moves])


def ref_bin(action, cfg: EAVConfig) -> int:
    """Bin of one action, written independently: clip, stay test, then the nearest sector centre; a tie (an
    angle on a boundary, common after clipping, e.g. to the diagonal (1, 1)) goes to the counterclockwise one."""
    dx, dy, fire = (min(1.0, max(-1.0, float(v))) for v in action)
    if math.hypot(dx, dy) < cfg.stay_threshold:
        move = 0
    else:
        angle, width = math.atan2(dy, dx), 2 * math.pi / cfg.sectors

        def signed(k: int) -> float:  # centre minus angle, wrapped to [-pi, pi)
            return (k * width - angle + math.pi) % (2 * math.pi) - math.pi

        nearest = min(abs(signed(k)) for k in range(cfg.sectors))
        ties = [k for k in range(cfg.sectors) if abs(signed(k)) <= nearest + 1e-12]
        move = 1 + max(ties, key=signed)
    return move + (cfg.sectors + 1) * int(fire > cfg.fire_threshold)


def ref_bins(flat: torch.Tensor, states: torch.Tensor, cfg: EAVConfig) -> list[list[int]]:
    """``bins[i][s]``: each policy loaded into its own ``make_actor`` module, run on one state at a time."""
    actor = make_actor(ACTOR)
    out = []
    for i in range(flat.shape[0]):
        flat_to_module(flat[i], actor)
        with torch.no_grad():
            out.append([ref_bin(actor.module(states[s]).tolist(), cfg) for s in range(states.shape[0])])
    return out


def ref_eav(flat: torch.Tensor, states: torch.Tensor, cfg: EAVConfig) -> float:
    """Mean over ordered pairs i != j and states of 1[bin_i(s) != bin_j(s)]: loops, no vectorization."""
    bins = ref_bins(flat, states, cfg)
    n, m = len(bins), len(bins[0])
    total = count = 0
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            for s in range(m):
                total += bins[i][s] != bins[j][s]
                count += 1
    return total / count


def dirichlet(shape: tuple[int, ...], seed: int, sparse: bool = False) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = -torch.rand(shape, generator=g, dtype=torch.float64).log()
    if sparse:  # exact zeros too, as one-hot and histogram distributions have
        x = x * (torch.rand(shape, generator=g) < 0.5)
        x[..., 0] += 1e-3
    return x / x.sum(-1, keepdim=True)


# ---------------------------------------------------------------- EAVConfig
def test_config_defaults_and_bins():
    cfg = EAVConfig()
    assert (cfg.sectors, cfg.stay_threshold, cfg.fire_threshold, cfg.noise_std) == (8, 0.1, 0.0, 0.0)
    assert cfg.num_bins == 18 and cfg.draws == 1
    assert EAVConfig(noise_std=0.1, noise_samples=7).draws == 7
    assert EAVConfig(sectors=4).num_bins == 10


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("sectors", 0),
        ("sectors", 2.0),
        ("noise_samples", 0),
        ("stay_threshold", -0.1),
        ("noise_std", -1.0),
        ("noise_std", math.nan),
        ("fire_threshold", math.inf),
    ],
)
def test_config_rejects(field, value):
    with pytest.raises(ValueError, match=rf"^EAVConfig\.{field}: must be .+, got "):
        EAVConfig(**{field: value})


# ---------------------------------------------------------------- bin_actions by hand
def actions64(*rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float64)


def test_bins_sector_centres_and_layout():
    cfg = EAVConfig()
    assert bin_actions(one_action_per_bin(cfg), cfg).tolist() == list(range(18))
    compass = actions64([1, 0, -1], [1, 1, -1], [0, 1, -1], [-1, 1, -1], [-1, 0, -1], [-1, -1, -1], [0, -1, -1],
                        [1, -1, -1])  # fmt: skip
    assert bin_actions(compass).tolist() == [1, 2, 3, 4, 5, 6, 7, 8]
    compass[:, 2] = 1.0
    assert bin_actions(compass).tolist() == [10, 11, 12, 13, 14, 15, 16, 17]


@pytest.mark.parametrize("sectors", [8, 4, 3])
def test_bins_every_sector_boundary(sectors):
    """Just clockwise of boundary k + 1/2 lies sector k, just counterclockwise sector k + 1 (mod sectors)."""
    cfg = EAVConfig(sectors=sectors)
    width = 2 * math.pi / sectors
    for k in range(sectors):
        boundary = (k + 0.5) * width
        for offset, expected in ((-1e-9, k), (1e-9, (k + 1) % sectors)):
            a = boundary + offset
            b = bin_actions(actions64([0.5 * math.cos(a), 0.5 * math.sin(a), -1.0]), cfg)
            assert int(b) == 1 + expected, (k, offset)


def test_bins_exact_boundaries_go_counterclockwise():
    """With 4 sectors the diagonals are boundaries, exactly representable: each goes to the next sector ccw."""
    cfg = EAVConfig(sectors=4)  # 0 = E, 1 = N, 2 = W, 3 = S
    diagonals = actions64([1, 1, -1], [-1, 1, -1], [-1, -1, -1], [1, -1, -1])
    assert bin_actions(diagonals, cfg).tolist() == [1 + 1, 1 + 2, 1 + 3, 1 + 0]


def test_bins_plus_and_minus_pi_are_west():
    assert bin_actions(actions64([-1.0, 0.0, -1.0], [-1.0, -0.0, -1.0])).tolist() == [5, 5]


def test_bins_stay_threshold():
    """Stay below |(dx, dy)| = 0.1, whatever the direction: 0.07 * sqrt(2) = 0.099 stays, 0.08 * sqrt(2) moves."""
    moves = actions64([0, 0, -1], [0.0999, 0, -1], [0.1001, 0, -1], [0, -0.0999, -1], [0.07, 0.07, -1],
                      [0.08, 0.08, -1])  # fmt: skip
    assert bin_actions(moves).tolist() == [0, 0, 1, 0, 0, 2]


def test_bins_stay_threshold_is_strict():
    cfg = EAVConfig(stay_threshold=0.5)
    moves = actions64([0.5, 0, -1], [0.4999, 0, -1], [0, 0.5, 1])
    assert bin_actions(moves, cfg).tolist() == [1, 0, 3 + 9]
    # threshold 0 disables the stay bin: (0, 0) has atan2 = 0, sector E
    assert bin_actions(actions64([0, 0, -1]), EAVConfig(stay_threshold=0.0)).tolist() == [1]


def test_bins_fire_threshold():
    fires = actions64([0, 0, 0.0], [0, 0, 1e-9], [0, 0, -1e-9], [0, 0, 1.0], [0, 0, -1.0])
    assert bin_actions(fires).tolist() == [0, 9, 0, 9, 0]
    cfg = EAVConfig(fire_threshold=0.5)
    assert bin_actions(actions64([0, 0, 0.5], [0, 0, 0.51]), cfg).tolist() == [0, 9]


def test_bins_clip_like_the_env():
    """(3, 1) is clipped to (1, 1), north-east, as the env executes it (unclipped it would point east)."""
    assert bin_actions(actions64([3.0, 1.0, 5.0], [1.0, 1.0, 1.0], [0.3, 0.1, -1.0])).tolist() == [11, 11, 1]


def test_bins_shape_dtype_range_and_errors():
    actions = torch.rand(2, 3, 5, 3) * 2 - 1
    bins = bin_actions(actions)
    assert bins.shape == (2, 3, 5) and bins.dtype == torch.int64
    assert int(bins.min()) >= 0 and int(bins.max()) < 18
    assert bin_actions(torch.zeros(3)).shape == ()
    with pytest.raises(ValueError, match="shape"):
        bin_actions(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="NaN"):
        bin_actions(torch.tensor([math.nan, 0.0, 0.0]))


@HYP
@given(seed=st.integers(0, 2**31 - 1), sectors=st.sampled_from([1, 2, 4, 5, 8]),
       stay=st.sampled_from([0.0, 0.1, 0.6]), fire=st.sampled_from([0.0, -0.3, 0.4]))  # fmt: skip
def test_bins_match_oracle_on_random_actions(seed, sectors, stay, fire):
    cfg = EAVConfig(sectors=sectors, stay_threshold=stay, fire_threshold=fire)
    actions = (
        torch.rand(30, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64) * 2.4
    ) - 1.2
    assert bin_actions(actions, cfg).tolist() == [ref_bin(a, cfg) for a in actions.tolist()]


# ---------------------------------------------------------------- tv_distance
@HYP
@given(seed=st.integers(0, 2**31 - 1), bins=st.integers(1, 20), sparse=st.booleans())
def test_tv_symmetry_range_triangle(seed, bins, sparse):
    p, q, r = dirichlet((3, 16, bins), seed, sparse)
    tv_pq, tv_qp = tv_distance(p, q), tv_distance(q, p)
    assert torch.equal(tv_pq, tv_qp)
    assert bool(((tv_pq >= 0) & (tv_pq <= 1 + 1e-12)).all())
    assert bool((tv_pq <= tv_distance(p, r) + tv_distance(r, q) + 1e-12).all())
    assert bool((tv_distance(p, p) == 0).all())


def test_tv_extremes_broadcast_and_errors():
    eye = torch.eye(4)
    assert torch.equal(tv_distance(eye[:, None], eye[None]), 1 - eye)  # (4, 4): disjoint supports give 1
    assert float(tv_distance(torch.tensor([0.5, 0.5]), torch.tensor([1.0, 0.0]))) == 0.5
    with pytest.raises(ValueError, match="sum to 1"):
        tv_distance(torch.tensor([0.5, 0.6]), torch.tensor([1.0, 0.0]))
    with pytest.raises(ValueError, match="non-negative"):
        tv_distance(torch.tensor([1.5, -0.5]), torch.tensor([1.0, 0.0]))
    with pytest.raises(ValueError, match="floating"):
        tv_distance(torch.tensor([1, 0]), torch.tensor([1.0, 0.0]))


@HYP
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 6), m=st.integers(1, 4), bins=st.integers(1, 6),
       sparse=st.booleans())  # fmt: skip
def test_mean_pairwise_tv_matches_pair_loop(seed, n, m, bins, sparse):
    """The sort identity for all pairs equals a plain loop over pairs and states of tv_distance."""
    p = dirichlet((n, m, bins), seed, sparse)
    loop = [
        float(tv_distance(p[i, s], p[j, s])) for i, j in itertools.combinations(range(n), 2) for s in range(m)
    ]
    expected = sum(loop) / len(loop)
    assert mean_pairwise_tv(p) == pytest.approx(expected, abs=1e-12)
    assert mean_pairwise_tv(p, num_pairs=n * (n - 1) // 2) == pytest.approx(expected, abs=1e-12)  # all pairs


def test_mean_pairwise_tv_errors():
    with pytest.raises(ValueError, match="n >= 2"):
        mean_pairwise_tv(torch.ones(1, 3, 1, dtype=torch.float64))
    with pytest.raises(ValueError, match="sum to 1"):
        mean_pairwise_tv(torch.ones(2, 3, 2))
    with pytest.raises(ValueError, match="num_pairs"):
        mean_pairwise_tv(torch.ones(3, 3, 1), num_pairs=0)


# ---------------------------------------------------------------- EAV: extremes
def test_eav_zero_for_copies_of_one_policy():
    flat = random_policies(1, seed=0).expand(7, -1)
    states = torch.randn(40, ACTOR.obs_dim)
    assert expected_action_variance(flat, ACTOR, states) == 0.0
    assert expected_action_variance(flat, ACTOR, states, num_pairs=5, generator=torch.Generator()) == 0.0
    noisy = EAVConfig(noise_std=0.3, noise_samples=16)  # common random numbers: copies stay identical
    assert expected_action_variance(flat, ACTOR, states, cfg=noisy, generator=torch.Generator()) == 0.0


@pytest.mark.parametrize("sectors", [8, 3])
def test_eav_exactly_one_for_policies_that_never_agree(sectors):
    cfg = EAVConfig(sectors=sectors)
    flat = fixed_action_policies(one_action_per_bin(cfg))  # one policy per bin, whatever the state
    states = torch.randn(30, ACTOR.obs_dim) * 5
    dists = action_distributions(flat, ACTOR, states, cfg=cfg)
    assert torch.equal(dists.argmax(-1), torch.arange(cfg.num_bins)[:, None].expand(-1, 30))
    assert expected_action_variance(flat, ACTOR, states, cfg=cfg) == 1.0
    g = torch.Generator().manual_seed(0)
    assert expected_action_variance(flat, ACTOR, states, cfg=cfg, num_pairs=100, generator=g) == 1.0


def test_eav_half_when_two_groups_disagree():
    """Two groups of 2 identical policies in different bins: 4 of the 6 unordered pairs disagree."""
    flat = fixed_action_policies(torch.tensor([[0.8, 0, 0.5]] * 2 + [[0, 0.8, 0.5]] * 2))
    assert expected_action_variance(flat, ACTOR, torch.randn(3, 4)) == pytest.approx(4 / 6, abs=1e-15)


# ---------------------------------------------------------------- EAV against the oracle
@HYP
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 5), m=st.integers(1, 6),
       scale=st.sampled_from([0.5, 2.0, 5.0]), sectors=st.sampled_from([2, 8]),
       stay=st.sampled_from([0.1, 0.5]), duplicate=st.booleans())  # fmt: skip
def test_eav_matches_oracle(seed, n, m, scale, sectors, stay, duplicate):
    cfg = EAVConfig(sectors=sectors, stay_threshold=stay)
    flat = random_policies(n, seed, scale)
    if duplicate:
        flat[-1] = flat[0]
    states = torch.randn(m, ACTOR.obs_dim, generator=torch.Generator().manual_seed(seed + 1)) * 2
    value = expected_action_variance(flat, ACTOR, states, cfg=cfg)
    assert 0.0 <= value <= 1.0
    assert value == pytest.approx(ref_eav(flat, states, cfg), abs=1e-12)
    dists = action_distributions(flat, ACTOR, states, cfg=cfg)
    assert dists.argmax(-1).tolist() == ref_bins(flat, states, cfg)


def test_action_distributions_are_one_hot_of_the_pool_actions():
    flat = random_policies(6, seed=3)
    states = torch.randn(9, ACTOR.obs_dim)
    pool = PolicyPool(ACTOR, 6)
    pool.add(flat)
    actions = pool(states[:, None].expand(-1, 6, -1), torch.arange(6))  # (m, n, 3)
    expected = torch.nn.functional.one_hot(bin_actions(actions).T, 18).double()
    assert torch.equal(action_distributions(flat, ACTOR, states), expected)


def test_eav_independent_of_chunking(monkeypatch):
    """Chunking over states is a memory bound only: a chunk of one state gives the same numbers."""
    flat, states = random_policies(6, seed=4), torch.randn(11, ACTOR.obs_dim)
    noisy = EAVConfig(noise_std=0.2, noise_samples=8)

    def run():
        return (
            expected_action_variance(flat, ACTOR, states),
            expected_action_variance(
                flat, ACTOR, states, num_pairs=7, generator=torch.Generator().manual_seed(1)
            ),
            expected_action_variance(
                flat, ACTOR, states, cfg=noisy, generator=torch.Generator().manual_seed(2)
            ),
            action_distributions(flat, ACTOR, states, cfg=noisy, generator=torch.Generator().manual_seed(2)),
        )

    whole = run()
    monkeypatch.setattr(metrics, "_CHUNK_ELEMENTS", 1)
    chunked = run()
    assert whole[:3] == chunked[:3]
    assert torch.equal(whole[3], chunked[3])


def test_sampled_pairs_within_derived_tolerance_of_all_pairs():
    """Sampled EAV is the mean of k i.i.d. per-pair values X in [0, 1] (uniform ordered pairs i != j).

    Its mean is the all-pairs EAV mu and its sd sigma / sqrt(k), sigma^2 = Var(X) computed exactly from every
    pair. Tolerances: 5 sd (CLT, two-sided failure probability 5.7e-7) and, distribution-free, Hoeffding's
    sqrt(ln(2 / delta) / (2 k)) with delta = 1e-6. Over ``seeds`` seeds the mean of the estimates has sd
    sigma / sqrt(seeds k): it must lie within 5 of those.
    """
    n, m, k, seeds = (
        40,
        10,
        300,
        40,
    )  # k below the 780 unordered pairs, else the exact all-pairs value is returned
    flat, states = random_policies(n, seed=5, scale=2.0), torch.randn(m, ACTOR.obs_dim) * 2
    mu = expected_action_variance(flat, ACTOR, states)
    bins = action_distributions(flat, ACTOR, states).argmax(-1)  # (n, m)
    per_pair = (bins[:, None] != bins[None]).double().mean(-1)  # (n, n), mean over states
    off_diagonal = per_pair[~torch.eye(n, dtype=torch.bool)]
    assert float(off_diagonal.mean()) == pytest.approx(mu, abs=1e-12)
    sigma = float(off_diagonal.std(unbiased=False))
    assert 0.05 < mu < 0.95 and sigma > 0.01  # a case where sampling matters
    clt, hoeffding = 5 * sigma / math.sqrt(k), math.sqrt(math.log(2 / 1e-6) / (2 * k))
    estimates = []
    for seed in range(seeds):
        g = torch.Generator().manual_seed(seed)
        estimate = expected_action_variance(flat, ACTOR, states, num_pairs=k, generator=g)
        assert abs(estimate - mu) <= min(clt, hoeffding), seed
        estimates.append(estimate)
    assert abs(sum(estimates) / seeds - mu) <= 5 * sigma / math.sqrt(seeds * k)
    assert len(set(estimates)) > seeds // 2  # the pairs really are resampled


def test_noise_matches_the_analytic_tv():
    """Gaussian noise on two policies that move east and fire at +c / -c: only the fire bit can differ, and
    TV = P(-c < eps <= c) = erf(c / (sigma sqrt 2)) (here c = sigma: 0.6827). The estimate is a binomial
    proportion over m * S draws; tolerance 5 sd."""
    c = sigma = 0.05
    m, draws = 64, 256
    flat = fixed_action_policies(torch.tensor([[0.9, 0.0, c], [0.9, 0.0, -c]]))
    cfg = EAVConfig(noise_std=sigma, noise_samples=draws)
    g = torch.Generator().manual_seed(0)
    value = expected_action_variance(flat, ACTOR, torch.randn(m, ACTOR.obs_dim), cfg=cfg, generator=g)
    p = math.erf(c / (sigma * math.sqrt(2)))
    assert abs(value - p) <= 5 * math.sqrt(p * (1 - p) / (m * draws))
    dists = action_distributions(flat, ACTOR, torch.randn(3, 4), cfg=cfg, generator=g)
    assert torch.allclose(dists.sum(-1), torch.ones(2, 3, dtype=torch.float64))


def test_eav_errors():
    states = torch.randn(3, 4)
    with pytest.raises(ValueError, match="n >= 2"):
        expected_action_variance(random_policies(1, 0), ACTOR, states)
    with pytest.raises(ValueError, match="m >= 1"):
        expected_action_variance(random_policies(2, 0), ACTOR, torch.zeros(0, 4))
    with pytest.raises(ValueError, match="states must have shape"):
        expected_action_variance(random_policies(2, 0), ACTOR, torch.zeros(3, 5))
    with pytest.raises(ValueError, match="num_pairs"):
        expected_action_variance(random_policies(2, 0), ACTOR, states, num_pairs=-1)
    with pytest.raises(ValueError, match="flat"):
        expected_action_variance(torch.zeros(2, 7), ACTOR, states)
    with pytest.raises(ValueError, match="action_dim must be 3"):
        expected_action_variance(torch.zeros(2, 7), ActorConfig(obs_dim=4, action_dim=2), states)


# ---------------------------------------------------------------- states and per-class EAV
def synthetic_trajectories(seed: int = 0) -> TensorDict:
    """(num_teams=3, E=2, team_size=4, T=5), observation = its own flat index, random validity."""
    g = torch.Generator().manual_seed(seed)
    batch = (3, 2, 4, 5)
    classes = torch.tensor([0, 0, 1, 2])[None, None, :, None].expand(batch)
    return TensorDict(
        {
            keys.OBSERVATION: torch.arange(math.prod(batch), dtype=torch.float32).reshape(*batch, 1),
            keys.VALID: torch.rand(batch, generator=g) < 0.6,
            keys.AGENT_CLASS: classes,
        },
        batch_size=batch,
    )


def test_states_from_trajectories_samples_valid_states_of_the_class():
    traj = synthetic_trajectories()
    for cls in (0, 1, 2, None):
        mask = traj[keys.VALID] & (True if cls is None else traj[keys.AGENT_CLASS] == cls)
        allowed = set(traj[keys.OBSERVATION][mask].flatten().tolist())
        g = torch.Generator().manual_seed(1)
        states = states_from_trajectories(traj, cls, 5, g)
        got = states.flatten().tolist()
        assert states.shape == (5, 1) and len(set(got)) == 5 and set(got) <= allowed
        again = states_from_trajectories(traj, cls, 5, torch.Generator().manual_seed(1))
        assert torch.equal(states, again)
        everything = states_from_trajectories(traj, cls, 10_000)
        assert sorted(everything.flatten().tolist()) == sorted(allowed)
    assert states_from_trajectories(traj, 7, 3).shape == (0, 1)


def test_states_from_trajectories_errors():
    traj = synthetic_trajectories()
    with pytest.raises(KeyError, match="class"):
        states_from_trajectories(traj.exclude(keys.AGENT_CLASS), 0, 3)
    assert states_from_trajectories(traj.exclude(keys.AGENT_CLASS), None, 3).shape == (3, 1)
    with pytest.raises(ValueError, match="num_states"):
        states_from_trajectories(traj, 0, 0)


def test_states_from_evaluate_teams_trajectories():
    """The real rollout layout: states of class c are observations of class-c slots at valid steps."""
    env = make_env("common_interest_mining", num_envs=2, seed=0, team_size=6, coupling=1)
    actor_cfg = ActorConfig(obs_dim=env.config.obs_dim, hidden_dim=8)
    pools = [PolicyPool(actor_cfg, 3, generator=torch.Generator().manual_seed(c)) for c in range(3)]
    for pool in pools:
        pool.init_random(3)
    classes = torch.tensor(env.config.default_classes).expand(2, -1).clone()
    teams = TeamBatch(classes, torch.randint(3, classes.shape, generator=torch.Generator().manual_seed(0)))
    traj = evaluate_teams(env, pools, teams)[keys.TRAJECTORIES]
    for c in range(3):
        states = states_from_trajectories(traj, c, 10_000)
        mask = traj[keys.VALID] & (traj[keys.AGENT_CLASS] == c)
        assert torch.equal(states, traj[keys.OBSERVATION][mask])
        flat = pools[c].get_flat(range(3))
        assert 0.0 <= expected_action_variance(flat, actor_cfg, states) <= 1.0


def test_eav_per_class():
    cfg = EAVConfig()
    P = num_params(ACTOR)
    archives = [EliteArchive(P, 2, capacity=32) for _ in range(4)]
    copies = random_policies(1, seed=0).expand(5, -1)
    never = fixed_action_policies(one_action_per_bin(cfg))
    for archive, flat in zip(archives, (copies, never, copies[:1], copies), strict=True):
        n = flat.shape[0]
        episodes = TensorDict({"x": torch.zeros(n, 3)}, batch_size=[n, 3])
        archive.add(flat, torch.full((n,), 0.5), torch.zeros(n, 2), episodes=episodes, uids=torch.arange(n))
    states = [torch.randn(20, 4)] * 3 + [torch.zeros(0, 4)]
    out = eav_per_class(archives, ACTOR, states, cfg=cfg)
    assert out.shape == (4,) and out.dtype == torch.float64
    assert out[:2].tolist() == [0.0, 1.0] and bool(out[2:].isnan().all())
    with pytest.raises(ValueError, match="one tensor per archive"):
        eav_per_class(archives, ACTOR, states[:2])


# ---------------------------------------------------------------- fitness and coverage
def test_coverage_by_hand():
    points = torch.tensor([[0.1, 0.1], [0.2, 0.3], [0.9, 0.1], [0.9, 0.9], [2.0, 0.5]])  # the last is outside
    assert coverage(points, bounds=(0.0, 1.0), cells=2) == 0.75
    assert coverage(points, bounds=(0.0, 1.0), cells=1) == 1.0
    assert coverage(torch.zeros(0, 3)) == 0.0
    assert coverage(torch.tensor([[1], [2], [3]]), cells=3) == 1.0  # integer descriptors, own bounding box
    with pytest.raises(ValueError, match="shape"):
        coverage(torch.zeros(4))
    with pytest.raises(ValueError, match="cells"):
        coverage(points, cells=0)


def test_mean_pairwise_distance_against_pairs_by_hand():
    points = torch.tensor([[0.1, 0.1], [0.2, 0.3], [0.9, 0.1], [0.6, 0.9], [5.0, 5.0]])
    pairs = [math.dist(a, b) for i, a in enumerate(points.tolist()) for b in points.tolist()[i + 1 :]]
    assert mean_pairwise_distance(points) == pytest.approx(sum(pairs) / len(pairs), rel=1e-12)
    assert mean_pairwise_distance(points[:1]) == 0.0
    with pytest.raises(ValueError, match="descriptors"):
        mean_pairwise_distance(torch.zeros(3))


def coverage_reference(points: list[list[float]], low: list[float], high: list[float], cells: int) -> float:
    """Slow, obviously correct: each point inside the box to its cell tuple, one interval per dimension at a
    time (the upper edge in the last cell; a zero-width dimension in cell 0); distinct cells over cells ** d."""
    d = len(low)
    occupied = set()
    for x in points:
        if not all(low[k] <= x[k] <= high[k] for k in range(d)):
            continue
        cell = []
        for k in range(d):
            width = high[k] - low[k]
            i = 0 if width == 0 else math.floor((x[k] - low[k]) / width * cells)
            cell.append(min(max(i, 0), cells - 1))
        occupied.add(tuple(cell))
    return len(occupied) / cells**d


@HYP
@given(seed=st.integers(0, 2**31 - 1), d=st.integers(1, 3), cells=st.integers(1, 6), fixed=st.booleans())
def test_coverage_matches_the_reference(seed, d, cells, fixed):
    points = torch.randn(40, d, generator=torch.Generator().manual_seed(seed)).double()
    if fixed:
        low, high = [-1.0] * d, [1.0] * d
        bounds = (-1.0, 1.0)
    else:
        low, high = points.min(0).values.tolist(), points.max(0).values.tolist()
        bounds = None
    expected = coverage_reference(points.tolist(), low, high, cells)
    assert coverage(points, bounds=bounds, cells=cells) == pytest.approx(expected, abs=1e-12)
