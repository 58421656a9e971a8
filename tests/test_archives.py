"""Tests of :mod:`daim_torchrl.archives`.

* Equation 1: :meth:`NoveltyArchive.novelty` against a brute-force pure-Python reference (hypothesis).
* Fitness-proportional sampling (Algorithm 4 line 3): frequencies within binomial tolerance of ``Phi``; the
  selection weightings (``"proportional"``, ``"rank"``, ``"shifted"``) against their exact probabilities computed
  by hand, and the default bit for bit against the draw as it was before them.
* Contract tests over every registered archive (pyribs ``archive_base_test`` style): add / len / capacity,
  eviction against a pure-Python reference model, uid updates, re-projection, ``state_dict``, bad input.
"""

from __future__ import annotations

import io
import math
import statistics
import warnings
from collections.abc import Callable

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from daim_torchrl import archives, keys
from daim_torchrl.archives import ARCHIVES, Archive, EliteArchive, Encoder, NoveltyArchive, knn_mean_distance

P, D, T, OBS = 5, 2, 4, 3
HYPOTHESIS = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------------------------------------------- helpers
def make_episodes(n: int, seed: int = 0) -> TensorDict:
    """``n`` single-agent episodes laid out as ``EpisodeStore`` rows, batch size (n, T)."""
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            keys.OBSERVATION: torch.randn(n, T, OBS, generator=gen),
            keys.ACTION: torch.rand(n, T, 3, generator=gen) * 2 - 1,
            keys.NEXT_OBSERVATION: torch.randn(n, T, OBS, generator=gen),
            keys.VALID: torch.ones(n, T, dtype=torch.bool),
        },
        batch_size=[n, T],
    )


def make_rows(n: int, *, first_uid: int = 0, seed: int = 0, phi: torch.Tensor | None = None) -> dict:
    """Keyword arguments of one valid ``add`` call of ``n`` rows. A uid's parameters depend on the uid alone (a
    uid names one parameter vector); the other fields on ``seed``."""
    gen = torch.Generator().manual_seed(seed)
    solution = [torch.randn(P, generator=torch.Generator().manual_seed(10_000 + u)) for u in range(first_uid, first_uid + n)]
    return {
        "solution": torch.stack(solution) if n else torch.zeros(0, P),
        "episodes": make_episodes(n, seed),
        "measures": torch.randn(n, D, generator=gen),
        "objective": torch.rand(n, generator=gen, dtype=torch.float64) if phi is None else phi,
        "uids": torch.arange(first_uid, first_uid + n),
        "parent_uids": torch.arange(first_uid, first_uid + n) + 1000,
    }


class FakeEncoder:
    """Descriptor = mean observation over time, first ``D`` features, times ``scale``; records every call."""

    def __init__(self, scale: float = 1.0, out: Callable[[int], torch.Tensor] | None = None) -> None:
        self.scale, self.out, self.calls = scale, out, []

    def encode(self, episodes: TensorDict) -> torch.Tensor:
        self.calls.append(episodes.clone())
        if self.out is not None:
            return self.out(episodes.batch_size[0])
        return self.scale * episodes.get(keys.OBSERVATION).mean(1)[:, :D]


def snapshot(archive: Archive) -> dict:
    """Everything observable about ``archive``, for 'nothing changed' checks."""
    return archive.state_dict()


def assert_same_state(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], torch.Tensor):
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
        elif isinstance(a[key], TensorDict):
            assert (a[key] == b[key]).all()
        else:
            assert a[key] == b[key], key


@pytest.fixture(params=sorted(ARCHIVES), ids=sorted(ARCHIVES))
def archive_cls(request: pytest.FixtureRequest) -> type[Archive]:
    """Every registered archive class in turn."""
    return ARCHIVES[request.param]


# ---------------------------------------------------------------------------------------------------- equation 1
def reference_novelty(query: list[float], points: list[list[float]], k: int, exclude_self: bool) -> float:
    """Equation 1 by brute force: mean of the k smallest distances (all if fewer), one exact self-match dropped."""
    dists = sorted(math.dist(query, p) for p in points)
    if exclude_self and dists and dists[0] == 0.0:
        dists = dists[1:]
    nearest = dists[:k]
    return sum(nearest) / len(nearest) if nearest else 0.0


grid_value = st.integers(-40, 40).map(lambda i: i / 4)  # exact in float32; duplicates and ties are common


@st.composite
def knn_case(draw):
    d = draw(st.integers(1, 3))
    points = draw(st.lists(st.lists(grid_value, min_size=d, max_size=d), min_size=0, max_size=25))
    queries = draw(st.lists(st.lists(grid_value, min_size=d, max_size=d), min_size=1, max_size=4))
    if points and draw(st.booleans()):  # score archive members themselves
        queries = queries + draw(st.lists(st.sampled_from(points), min_size=1, max_size=3))
    k = draw(st.integers(1, 30))  # often larger than the archive
    return d, points, queries, k, draw(st.booleans())


@HYPOTHESIS
@given(knn_case())
def test_novelty_matches_bruteforce_reference(case):
    d, points, queries, k, exclude_self = case
    archive = NoveltyArchive(P, d, capacity=max(1, len(points)))
    if points:
        n = len(points)
        archive.add(torch.zeros(n, P), torch.zeros(n, dtype=torch.float64), torch.tensor(points), episodes=make_episodes(n), uids=torch.arange(n))
    got = archive.novelty(torch.tensor(queries), k, exclude_self=exclude_self)
    want = [reference_novelty(q, points, k, exclude_self) for q in queries]
    assert got.shape == (len(queries),)
    torch.testing.assert_close(got.double(), torch.tensor(want, dtype=torch.float64), rtol=1e-5, atol=1e-5)


def test_novelty_chunked_equals_unchunked(monkeypatch):
    gen = torch.Generator().manual_seed(1)
    points, queries = torch.randn(37, 3, generator=gen), torch.randn(11, 3, generator=gen)
    whole = knn_mean_distance(queries, points, 5)
    monkeypatch.setattr(archives.novelty, "_KNN_CHUNK_ELEMENTS", 40)  # one query row per chunk
    torch.testing.assert_close(knn_mean_distance(queries, points, 5), whole)
    torch.testing.assert_close(
        knn_mean_distance(points, points, 5, exclude_self=True),
        torch.tensor([reference_novelty(p, points.tolist(), 5, True) for p in points.tolist()]),
    )


def test_novelty_k_default_empty_archive_and_bad_k():
    archive = NoveltyArchive(P, D, capacity=8, k=2)
    torch.testing.assert_close(archive.novelty(torch.ones(3, D)), torch.zeros(3))
    archive.add(**make_rows(4))
    q = torch.randn(3, D)
    torch.testing.assert_close(archive.novelty(q), archive.novelty(q, 2))
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="k must be"):
            archive.novelty(q, bad)
    with pytest.raises(ValueError, match="descriptors"):
        archive.novelty(torch.ones(3, D + 1))
    with pytest.raises(ValueError, match="descriptors"):
        archive.novelty(torch.tensor([[0.0, math.nan]]))
    with pytest.raises(ValueError, match=r"NoveltyArchive\.k"):
        NoveltyArchive(P, D, k=0)


# ---------------------------------------------------------------------------------------------------- sampling
FAMILY_WISE_ALPHA = 1e-4  # chance that a correct sampler fails this test (two-sided, Bonferroni over entries)


def binomial_bounds(counts: torch.Tensor, probs: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(|count - n p|, z sqrt(n p (1 - p))) per entry, z for ``FAMILY_WISE_ALPHA`` over all entries."""
    z = statistics.NormalDist().inv_cdf(1 - FAMILY_WISE_ALPHA / (2 * probs.numel()))
    return (counts - n * probs).abs(), z * (n * probs * (1 - probs)).sqrt()


def test_sampling_frequencies_match_phi_within_binomial_tolerance():
    phi = torch.tensor([0.05, 0.1, 0.2, 0.3, 0.5, 0.8, 1.0, 0.0, 0.25, 0.4], dtype=torch.float64)
    archive = EliteArchive(P, D, capacity=16)
    archive.add(**make_rows(len(phi), phi=phi))
    n = 50_000
    indices, flat = archive.sample(n, generator=torch.Generator().manual_seed(1234))
    assert indices.shape == (n,) and flat.shape == (n, P)
    counts = torch.bincount(indices, minlength=len(phi)).double()
    probs = phi / phi.sum()
    deviation, bound = binomial_bounds(counts, probs, n)
    assert bool((deviation <= bound).all()), (counts, n * probs, bound)
    assert counts[7] == 0  # Phi = 0 is never drawn while another Phi > 0
    # The tolerance has power: uniform draws (the usual QD sampler) would fail it.
    uniform_dev, _ = binomial_bounds(torch.full_like(probs, n / len(phi)), probs, n)
    assert bool((uniform_dev > bound).any())


def test_sampling_all_zero_phi_is_uniform():
    archive = EliteArchive(P, D, capacity=8)
    archive.add(**make_rows(6, phi=torch.zeros(6, dtype=torch.float64)))
    n = 30_000
    indices, _ = archive.sample(n, generator=torch.Generator().manual_seed(7))
    counts = torch.bincount(indices, minlength=6).double()
    deviation, bound = binomial_bounds(counts, torch.full((6,), 1 / 6, dtype=torch.float64), n)
    assert bool((deviation <= bound).all()), counts


def test_sampling_uses_running_mean_phi_and_is_seeded():
    archive = EliteArchive(P, D, capacity=4)
    archive.add(**make_rows(2, phi=torch.tensor([1.0, 0.5], dtype=torch.float64)))
    archive.update_fitness(torch.tensor([0, 0, 0]), torch.zeros(3))  # uid 0: Phi (1 + 0 + 0 + 0) / 4
    torch.testing.assert_close(archive.phi, torch.tensor([0.25, 0.5], dtype=torch.float64))
    a = archive.sample(500, generator=torch.Generator().manual_seed(3))
    b = archive.sample(500, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    torch.testing.assert_close(a[1], archive.flat[a[0]])
    a[1].add_(1.0)  # returned parameters are copies
    assert not torch.equal(a[1], archive.flat[a[0]])


def test_sample_bad_calls():
    archive = EliteArchive(P, D, capacity=4)
    with pytest.raises(ValueError, match="empty"):
        archive.sample(3)
    archive.add(**make_rows(2))
    for bad in (0, -2, 2.0):
        with pytest.raises(ValueError, match="n must be"):
            archive.sample(bad)


# ---------------------------------------------------------------------------------------------------- weightings
# Objectives of a user's negative cost, with a tie: every weighting treats them differently.
COSTS = [-4.0, -1.0, 0.0, 0.5, 0.5, 2.0, 3.0]


def todays_draw(phi: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """``draw_by_phi`` as it was before the weightings (the draw DA-IM's runs depend on), copied verbatim."""
    weights = phi.clamp(min=0.0)
    if not bool((weights > 0).any()):
        weights = torch.ones_like(weights)
    return torch.multinomial(weights, n, replacement=True, generator=generator)


def reference_probabilities(name: str, phi: list[float]) -> list[float]:
    """The exact categorical probabilities of each weighting, by hand, one entry at a time."""
    if name == "proportional":
        weights = [max(x, 0.0) for x in phi]
        if not any(w > 0 for w in weights):
            weights = [1.0] * len(phi)
    elif name == "rank":  # rank 1 for the lowest; tied entries share the mean of the ranks they span
        weights = []
        for x in phi:
            lower = sum(1 for y in phi if y < x)
            equal = sum(1 for y in phi if y == x)
            weights.append(lower + (equal + 1) / 2)
    elif name == "shifted":
        weights = [x - min(phi) + 1e-6 for x in phi]
    total = sum(weights)
    return [w / total for w in weights]


@pytest.mark.parametrize("phi", [[0.05, 0.0, 0.7, 0.25], [0.0, 0.0, 0.0], COSTS, [-1.0, -2.0]])
def test_default_draw_is_todays_draw_bit_for_bit(phi, recwarn):
    """The default weighting makes the same torch calls as before: same indices, same generator consumption."""
    phi = torch.tensor(phi, dtype=torch.float64)
    archive = EliteArchive(P, D, capacity=8)
    archive.add(**make_rows(len(phi), phi=phi))
    for draw in (
        lambda g: archives.draw_by_phi(phi, 1000, g),
        lambda g: archive.sample(1000, generator=g)[0],
        lambda g: archive.sample(1000, g, weighting="proportional")[0],
    ):
        ours, theirs = torch.Generator().manual_seed(11), torch.Generator().manual_seed(11)
        assert torch.equal(draw(ours), todays_draw(phi, 1000, theirs))
        assert torch.equal(ours.get_state(), theirs.get_state())


@pytest.mark.parametrize("name", ["proportional", "rank", "shifted"])
def test_each_weighting_draws_its_reference_probabilities(name, recwarn):
    """Frequencies over n draws against the exact probabilities computed by hand, within the binomial bound."""
    phi = torch.tensor(COSTS, dtype=torch.float64)
    expected = torch.tensor(reference_probabilities(name, COSTS), dtype=torch.float64)
    weights = archives.WEIGHTINGS[name](phi)
    torch.testing.assert_close(weights / weights.sum(), expected, rtol=1e-12, atol=0.0)
    archive = EliteArchive(P, D, capacity=8)
    archive.add(**make_rows(len(COSTS), phi=phi))
    n = 200_000
    indices, _ = archive.sample(n, generator=torch.Generator().manual_seed(5), weighting=name)
    counts = torch.bincount(indices, minlength=len(COSTS)).double()
    deviation, bound = binomial_bounds(counts, expected, n)
    assert bool((deviation <= bound).all()), (name, counts / n, expected)
    # The bound has power: it tells every weighting from each other one.
    for other in {"proportional", "rank", "shifted"} - {name}:
        deviation, bound = binomial_bounds(counts, torch.tensor(reference_probabilities(other, COSTS)), n)
        assert bool((deviation > bound).any()), other


def test_rank_and_shifted_restore_selection_pressure_on_a_negative_cost():
    """Issue 28: with the default, a negative cost gives no pressure (every entry weighs 0, drawn uniformly);
    "rank" draws the best m times as often as the worst, "shifted" in proportion to the distance above it."""
    cost = -torch.arange(20, 0, -1, dtype=torch.float64)  # -20 (worst) .. -1 (best)
    archive = EliteArchive(P, D, capacity=20)
    archive.add(**make_rows(20, phi=cost))
    n = 100_000
    with pytest.warns(UserWarning, match="weighting='rank'"):
        flat = archive.sample(n, generator=torch.Generator().manual_seed(0))[0]
    share = torch.bincount(flat, minlength=20).double() / n
    assert abs(share[-1] - share[0]) < 0.01  # uniform: about 5% each
    ranked = torch.bincount(archive.sample(n, torch.Generator().manual_seed(0), weighting="rank")[0], minlength=20)
    assert 15 < ranked[-1] / ranked[0] < 25  # exactly 20 in expectation
    shifted = torch.bincount(archive.sample(n, torch.Generator().manual_seed(0), weighting="shifted")[0], minlength=20)
    assert shifted[0] == 0 and shifted[-1] > shifted[1]  # the worst weighs 1e-6


def test_proportional_warns_on_negative_phi_only():
    archive = EliteArchive(P, D, capacity=8)
    archive.add(**make_rows(3, phi=torch.tensor([0.0, 0.3, 1.0], dtype=torch.float64)))
    negative = EliteArchive(P, D, capacity=8)
    negative.add(**make_rows(3, phi=torch.tensor([-0.5, 0.3, 1.0], dtype=torch.float64)))
    with pytest.warns(UserWarning, match=r"negative.*weighting='rank' or weighting='shifted'"):
        negative.sample(10, generator=torch.Generator().manual_seed(0))
    with pytest.warns(UserWarning, match="weighting="):
        archives.draw_by_phi(negative.phi, 10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails
        archive.sample(10, generator=torch.Generator().manual_seed(0))
        archives.draw_by_phi(torch.zeros(4, dtype=torch.float64), 10)
        for name in ("rank", "shifted"):
            negative.sample(10, generator=torch.Generator().manual_seed(0), weighting=name)


def test_a_callable_weighting_is_used_and_checked():
    phi = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)
    archive = EliteArchive(P, D, capacity=4)
    archive.add(**make_rows(3, phi=phi))
    n = 100_000
    indices, _ = archive.sample(n, torch.Generator().manual_seed(2), weighting=torch.exp)  # Boltzmann
    expected = phi.exp() / phi.exp().sum()
    deviation, bound = binomial_bounds(torch.bincount(indices, minlength=3).double(), expected, n)
    assert bool((deviation <= bound).all())
    for bad, match in [
        (lambda p: -p, "finite weights >= 0"),
        (lambda p: torch.zeros_like(p), "not all 0"),
        (lambda p: p[:2], "shape of phi"),
        (lambda p: p.tolist(), "float tensor"),
    ]:
        with pytest.raises(ValueError, match=match):
            archive.sample(3, weighting=bad)
    with pytest.raises(ValueError, match=r"weighting must be one of \['proportional', 'rank', 'shifted'\]"):
        archive.sample(3, weighting="fitness")
    with pytest.raises(TypeError, match="weighting must be"):
        archive.sample(3, weighting=3)


# ---------------------------------------------------------------------------------------------------- contract
def test_registry_and_protocol():
    assert set(ARCHIVES) == {"elite", "novelty"}
    assert all(issubclass(cls, Archive) for cls in ARCHIVES.values())
    assert isinstance(FakeEncoder(), Encoder)


def test_constructor_validates(archive_cls):
    for field, kwargs in (
        ("num_params", {"num_params": 0}),
        ("latent_dim", {"latent_dim": 0}),
        ("capacity", {"capacity": 0}),
        ("capacity", {"capacity": 2.5}),
    ):
        args = {"num_params": P, "latent_dim": D, **kwargs}
        with pytest.raises(ValueError, match=field):
            archive_cls(args.pop("num_params"), args.pop("latent_dim"), **args)
    with pytest.raises(ValueError, match="dtype"):
        archive_cls(P, D, dtype=torch.long)
    assert archive_cls(P, D).capacity == archive_cls.default_capacity


def test_empty_archive(archive_cls):
    archive = archive_cls(P, D, capacity=5)
    assert len(archive) == 0 and archive.capacity == 5 and archive.episodes is None
    assert archive.flat.shape == (0, P) and archive.descriptors.shape == (0, D) and archive.uids.shape == (0,)
    encoder = FakeEncoder()
    archive.update_projection(encoder)
    assert encoder.calls == []
    assert archive.slots_of(torch.tensor([1, 2])).tolist() == [-1, -1]
    assert not archive.update_fitness(torch.tensor([1]), torch.tensor([0.5])).any()
    assert archive.add(**make_rows(0)).shape == (0,) and len(archive) == 0


def test_add_stores_every_field(archive_cls):
    archive = archive_cls(P, D, capacity=10)
    rows = make_rows(6, first_uid=20)
    slots = archive.slots_of(archive.add(**rows))
    assert len(archive) == 6 and sorted(slots.tolist()) == list(range(6))
    torch.testing.assert_close(archive.flat[slots], rows["solution"])
    torch.testing.assert_close(archive.descriptors[slots], rows["measures"])
    torch.testing.assert_close(archive.phi[slots], rows["objective"])
    assert torch.equal(archive.uids[slots], rows["uids"])
    assert torch.equal(archive.parent_uids[slots], rows["parent_uids"])
    assert archive.visits.tolist() == [1] * 6
    assert (archive.episodes[slots] == rows["episodes"]).all()
    assert torch.equal(archive.slots_of(rows["uids"]), slots)
    more = archive.slots_of(archive.add(**make_rows(3, first_uid=40, seed=1)))
    assert len(archive) == 9 and sorted(more.tolist()) == [6, 7, 8]
    default_parent = make_rows(1, first_uid=60)
    del default_parent["parent_uids"]
    slot = archive.slots_of(archive.add(**default_parent))
    assert archive.parent_uids[slot].tolist() == [-1]


def test_known_uid_updates_running_mean_instead_of_duplicating(archive_cls):
    archive = archive_cls(P, D, capacity=10)
    first = make_rows(3, phi=torch.tensor([0.2, 0.4, 0.6], dtype=torch.float64))
    archive.add(**first)
    again = make_rows(1, first_uid=1, seed=5, phi=torch.tensor([0.9], dtype=torch.float64))
    again["solution"] = first["solution"][1:2]  # the same policy again (a uid names one parameter vector)
    slot = archive.slots_of(archive.add(**again, visits=torch.tensor([2])))
    assert len(archive) == 3 and slot.tolist() == archive.slots_of(torch.tensor([1])).tolist()
    s = int(slot)
    assert archive.phi[s].item() == pytest.approx((0.4 * 1 + 0.9 * 2) / 3)
    assert archive.visits[s].item() == 3
    torch.testing.assert_close(archive.descriptors[s], again["measures"][0])  # newest behavior
    assert (archive.episodes[s] == again["episodes"][0]).all()
    torch.testing.assert_close(archive.flat[s], first["solution"][1])  # a uid names one parameter vector
    assert archive.parent_uids[s].item() == first["parent_uids"][1].item()


def test_repeated_uids_in_one_call_are_merged(archive_cls):
    archive = archive_cls(P, D, capacity=10)
    rows = make_rows(3, phi=torch.tensor([0.1, 0.2, 0.6], dtype=torch.float64))
    rows["uids"] = torch.tensor([5, 5, 5])
    rows["solution"] = rows["solution"][2:].expand(3, -1).clone()  # one policy, three evaluations
    slots = archive.slots_of(archive.add(**rows))
    assert len(archive) == 1 and slots.tolist() == [0, 0, 0]
    assert archive.phi.tolist() == pytest.approx([0.3]) and archive.visits.tolist() == [3]
    torch.testing.assert_close(archive.flat[0], rows["solution"][2])  # the last row's payload
    torch.testing.assert_close(archive.descriptors[0], rows["measures"][2])


def test_prior_phi_with_zero_visits(archive_cls):
    archive = archive_cls(P, D, capacity=10)
    archive.add(**make_rows(1, phi=torch.tensor([0.9], dtype=torch.float64)), visits=torch.tensor([0]))
    assert archive.phi.tolist() == [0.9] and archive.visits.tolist() == [0]
    archive.update_fitness(torch.tensor([0]), torch.tensor([0.1]))  # the first real evaluation replaces it
    assert archive.phi.tolist() == pytest.approx([0.1]) and archive.visits.tolist() == [1]
    archive.update_fitness(torch.tensor([0]), torch.tensor([0.8]), visits=torch.tensor([0]))  # prior: ignored
    assert archive.phi.tolist() == pytest.approx([0.1]) and archive.visits.tolist() == [1]


def test_update_fitness_counts_repeats_and_ignores_unknown(archive_cls):
    archive = archive_cls(P, D, capacity=10)
    archive.add(**make_rows(2, phi=torch.tensor([0.5, 0.5], dtype=torch.float64)))
    found = archive.update_fitness(torch.tensor([1, 99, 1]), torch.tensor([1.0, 0.3, 0.0]))
    assert found.tolist() == [True, False, True]
    assert archive.phi.tolist() == pytest.approx([0.5, 0.5])  # uid 1: (0.5 + 1 + 0) / 3
    assert archive.visits.tolist() == [1, 3] and len(archive) == 2


def test_any_real_objective_is_stored_as_given(archive_cls):
    archive = archive_cls(P, D, capacity=4)
    archive.add(**make_rows(3, phi=torch.tensor([-3.5, 1 + 1e-7, 250.0], dtype=torch.float64)))
    assert archive.phi.tolist() == [-3.5, 1 + 1e-7, 250.0]


def test_elite_sampling_weighs_negative_objectives_as_zero():
    """The default ("proportional") weighting, with its warning; "rank" and "shifted" are the way out."""
    archive = EliteArchive(P, D, capacity=4)
    archive.add(**make_rows(3, phi=torch.tensor([-5.0, 0.0, 2.0], dtype=torch.float64)))
    with pytest.warns(UserWarning, match="weighting="):
        idx, _ = archive.sample(200, generator=torch.Generator().manual_seed(0))
    assert set(idx.tolist()) == {2}
    only_negative = EliteArchive(P, D, capacity=4)
    only_negative.add(**make_rows(2, phi=torch.tensor([-1.0, -2.0], dtype=torch.float64)))
    with pytest.warns(UserWarning, match="weighting="):
        idx, _ = only_negative.sample(400, generator=torch.Generator().manual_seed(0))
    assert set(idx.tolist()) == {0, 1}  # none above 0: uniform


def test_a_known_uid_with_other_parameters_is_refused_and_nothing_is_written(archive_cls):
    archive = archive_cls(P, D, capacity=10)
    archive.add(**make_rows(2))
    before = archive.state_dict()
    clash = make_rows(1, first_uid=1, seed=9)
    clash["solution"] = clash["solution"] + 1.0  # uid 1 again, other parameters
    with pytest.raises(ValueError, match=r"uids \[1\] come with other parameters"):
        archive.add(**clash)
    twice = make_rows(2, first_uid=7, seed=3)
    twice["uids"] = torch.tensor([7, 7])  # one uid, two parameter vectors in one call (rows of uids 7 and 8)
    with pytest.raises(ValueError, match=r"uids \[7\]"):
        archive.add(**twice)
    after = archive.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in before.items() if isinstance(v, torch.Tensor))


def test_add_without_uids_assigns_new_ids_above_every_seen_one(archive_cls):
    archive = archive_cls(P, D, capacity=10)
    archive.add(**make_rows(2, first_uid=40))
    rows = make_rows(3, seed=2)
    del rows["uids"], rows["parent_uids"]
    uids = archive.add(**rows)
    assert uids.tolist() == [42, 43, 44] and torch.equal(archive.slots_of(uids), torch.tensor([2, 3, 4]))
    restored = archive_cls(P, D, capacity=10)
    restored.load_state_dict(archive.state_dict())
    assert restored.add(**{k: v[:1] for k, v in rows.items()} | {"solution": torch.zeros(1, P)}).tolist() == [45]


def test_rows_without_episodes_keep_their_measures_through_a_reprojection(archive_cls):
    archive = archive_cls(P, D, capacity=10)
    archive.add(**make_rows(2))  # with episodes
    plain = make_rows(2, first_uid=10, seed=4)
    del plain["episodes"]
    archive.add(**plain)
    encoder = FakeEncoder(scale=3.0)
    archive.update_projection(encoder)
    assert encoder.calls[0].batch_size[0] == 2  # only the entries that have an episode are re-encoded
    torch.testing.assert_close(archive.descriptors[2:], plain["measures"])
    only_plain = archive_cls(P, D, capacity=4)
    only_plain.add(**plain)
    only_plain.update_projection(encoder)  # nothing to re-encode, no episode storage at all
    assert only_plain.episodes is None and len(encoder.calls) == 1


def test_overfilling_keeps_capacity_and_consistent_rows(archive_cls):
    archive = archive_cls(P, D, capacity=8)
    by_uid = {}
    for batch in range(4):
        rows = make_rows(5, first_uid=10 * batch, seed=batch)
        slots = archive.slots_of(archive.add(**rows))
        for i, uid in enumerate(rows["uids"].tolist()):
            by_uid[uid] = rows["solution"][i]
            if slots[i] >= 0:
                assert archive.uids[slots[i]].item() == uid
        assert len(archive) == min(8, 5 * (batch + 1))
    assert archive.uids.unique().numel() == 8
    for slot, uid in enumerate(archive.uids.tolist()):
        torch.testing.assert_close(archive.flat[slot], by_uid[uid])
    one_call = archive_cls(P, D, capacity=3)
    slots = one_call.slots_of(one_call.add(**make_rows(7)))
    assert len(one_call) == 3 and (slots >= 0).sum() == 3


def test_elite_eviction_lowest_phi_then_oldest():
    archive = EliteArchive(P, D, capacity=3)
    archive.add(**make_rows(3, phi=torch.tensor([0.2, 0.0, 0.0], dtype=torch.float64)))  # uids 0, 1, 2
    slots = archive.slots_of(archive.add(**make_rows(1, first_uid=3, phi=torch.tensor([0.0], dtype=torch.float64))))
    assert slots.tolist() == [1] and sorted(archive.uids.tolist()) == [0, 2, 3]  # tie at 0: oldest (1) goes
    archive.update_fitness(torch.tensor([0]), torch.tensor([0.6]))  # uid 0: Phi 0.4
    archive.add(**make_rows(1, first_uid=4, phi=torch.tensor([0.7], dtype=torch.float64)))
    assert sorted(archive.uids.tolist()) == [0, 3, 4]  # uid 2 (Phi 0, oldest) evicted
    archive.update_fitness(torch.tensor([3]), torch.tensor([0.1]))  # nothing stored is at Phi 0 any more
    before = snapshot(archive)
    rows = make_rows(1, first_uid=5, phi=torch.tensor([0.0], dtype=torch.float64))
    assert archive.slots_of(archive.add(**rows)).tolist() == [-1]  # below every stored Phi: rejected
    after = snapshot(archive)
    assert after["next_id"] == 6  # the rejected uid was seen: new ids go above it
    after["clock"], after["next_id"] = before["clock"], before["next_id"]
    assert_same_state(before, after)


def test_novelty_eviction_least_recently_seen():
    archive = NoveltyArchive(P, D, capacity=3)
    archive.add(**make_rows(3, phi=torch.tensor([1.0, 0.0, 0.5], dtype=torch.float64)))  # uids 0, 1, 2
    archive.update_fitness(torch.tensor([0]), torch.tensor([1.0]))  # uid 0 played again
    archive.add(**make_rows(1, first_uid=3, phi=torch.tensor([0.0], dtype=torch.float64)))
    assert sorted(archive.uids.tolist()) == [0, 2, 3]  # uid 1 was least recently seen; Phi plays no part
    archive.add(**make_rows(2, first_uid=4))
    assert sorted(archive.uids.tolist()) == [3, 4, 5]  # the two least recently seen (2, then 0) went


class ReferenceArchive:
    """Slow, obviously correct model of an archive's bookkeeping (dicts, no tensors)."""

    def __init__(self, capacity: int, keep_priority: Callable[[float], float]) -> None:
        self.capacity, self.keep_priority, self.entries, self.clock = capacity, keep_priority, {}, 0

    def _groups(self, uids, phis, visits):
        groups = {}
        for row, (uid, phi, v) in enumerate(zip(uids, phis, visits, strict=True)):
            groups.setdefault(uid, []).append((row, phi, v))
        for uid, rows in groups.items():
            vsum = sum(v for _, _, v in rows)
            merged = sum(p * v for _, p, v in rows) / vsum if vsum else rows[-1][1]
            yield uid, rows[-1][0], vsum, merged

    def _fold(self, entry, vsum, merged):
        total = entry["visits"] + vsum
        entry["phi"] = (entry["phi"] * entry["visits"] + merged * vsum) / total if total else merged
        entry["visits"] = total

    def update_fitness(self, uids, phis, visits):
        for uid, last, vsum, merged in self._groups(uids, phis, visits):
            if uid in self.entries:
                self._fold(self.entries[uid], vsum, merged)
                self.entries[uid]["seen"] = self.clock + last
        self.clock += len(uids)

    def add(self, uids, phis, visits, tags):
        incoming = {}
        for uid, last, vsum, merged in self._groups(uids, phis, visits):
            if uid in self.entries:
                entry = self.entries[uid]
                self._fold(entry, vsum, merged)
                entry.update(seen=self.clock + last, descriptor_tag=tags[last])
            else:
                incoming[uid] = {
                    "phi": merged,
                    "visits": vsum,
                    "seen": self.clock + last,
                    "flat_tag": float(uid),
                    "descriptor_tag": tags[last],
                }
        everything = {**self.entries, **incoming}
        ranked = sorted(
            everything, key=lambda u: (self.keep_priority(everything[u]["phi"]), everything[u]["seen"])
        )
        self.entries = {u: everything[u] for u in ranked[-self.capacity :]}
        self.clock += len(uids)


operation = st.tuples(
    st.sampled_from(["add", "add", "update"]),
    st.lists(
        st.tuples(st.integers(0, 12), st.integers(0, 4).map(lambda i: i / 4), st.integers(0, 2)),
        min_size=1,
        max_size=6,
    ),
)


@pytest.mark.parametrize("name", sorted(ARCHIVES))
@HYPOTHESIS
@given(capacity=st.integers(1, 6), ops=st.lists(operation, min_size=1, max_size=8))
def test_bookkeeping_matches_reference_model(name, capacity, ops):
    cls = ARCHIVES[name]
    archive = cls(P, D, capacity=capacity)
    reference = ReferenceArchive(capacity, (lambda phi: phi) if cls is EliteArchive else (lambda phi: 0.0))
    tag = 0
    for kind, rows in ops:
        uids, phis, visits = (list(col) for col in zip(*rows, strict=True))
        n = len(uids)
        if kind == "update":
            archive.update_fitness(torch.tensor(uids), torch.tensor(phis), visits=torch.tensor(visits))
            reference.update_fitness(uids, phis, visits)
            continue
        tags = [float(tag + i) for i in range(n)]
        tag += n
        slots = archive.slots_of(archive.add(torch.tensor(uids, dtype=torch.float32)[:, None].expand(n, P), torch.tensor(phis, dtype=torch.float64), torch.tensor(tags)[:, None].expand(n, D), episodes=make_episodes(n), uids=torch.tensor(uids), visits=torch.tensor(visits)))
        reference.add(uids, phis, visits, tags)
        for uid, slot in zip(uids, slots.tolist(), strict=True):
            assert (slot >= 0) == (uid in reference.entries)
        assert len(archive) == len(reference.entries)
        stored = dict(zip(archive.uids.tolist(), range(len(archive)), strict=True))
        assert set(stored) == set(reference.entries)
        for uid, entry in reference.entries.items():
            s = stored[uid]
            assert archive.phi[s].item() == pytest.approx(entry["phi"], abs=1e-12)
            assert archive.visits[s].item() == entry["visits"]
            assert archive.flat[s, 0].item() == entry["flat_tag"]
            assert archive.descriptors[s, 0].item() == entry["descriptor_tag"]


def test_update_projection_encodes_all_entries_once(archive_cls):
    archive = archive_cls(P, D, capacity=6)
    archive.add(**make_rows(4))
    archive.add(**make_rows(4, first_uid=4, seed=1))  # overflow: slots reused
    encoder = FakeEncoder(scale=3.0)
    archive.update_projection(encoder)
    assert len(encoder.calls) == 1
    seen = encoder.calls[0]
    assert seen.batch_size[0] == len(archive) == 6 and (seen == archive.episodes).all()
    torch.testing.assert_close(
        archive.descriptors, 3.0 * archive.episodes.get(keys.OBSERVATION).mean(1)[:, :D]
    )


@pytest.mark.parametrize(
    ("out", "match"),
    [
        (lambda n: torch.zeros(n, D + 1), "shape"),
        (lambda n: torch.zeros(n - 1, D), "shape"),
        (lambda n: torch.full((n, D), math.nan), "NaN"),
    ],
    ids=["wrong-dim", "wrong-count", "nan"],
)
def test_update_projection_rejects_bad_encoder_output(archive_cls, out, match):
    archive = archive_cls(P, D, capacity=6)
    archive.add(**make_rows(4))
    before = snapshot(archive)
    with pytest.raises(ValueError, match=match):
        archive.update_projection(FakeEncoder(out=out))
    assert_same_state(before, snapshot(archive))
    with pytest.raises(TypeError, match="encode"):
        archive.update_projection(object())


def test_state_dict_round_trip(archive_cls):
    archive = archive_cls(P, D, capacity=6)
    archive.add(**make_rows(4))
    archive.add(**make_rows(4, first_uid=2, seed=1))  # updates and overflow
    archive.update_fitness(torch.tensor([3]), torch.tensor([0.25]))
    buffer = io.BytesIO()
    torch.save(archive.state_dict(), buffer)
    buffer.seek(0)
    restored = archive_cls(P, D, capacity=6)
    restored.load_state_dict(torch.load(buffer, weights_only=False))
    assert_same_state(archive.state_dict(), restored.state_dict())
    rows = make_rows(3, first_uid=5, seed=2)
    assert torch.equal(archive.slots_of(archive.add(**rows)), restored.slots_of(restored.add(**rows)))  # same clock, same eviction
    assert_same_state(archive.state_dict(), restored.state_dict())
    with pytest.raises(ValueError, match="capacity"):
        archive_cls(P, D, capacity=7).load_state_dict(archive.state_dict())
    other = next(cls for cls in ARCHIVES.values() if cls is not archive_cls)
    with pytest.raises(ValueError, match="name"):
        other(P, D, capacity=6).load_state_dict(archive.state_dict())


def _nan_episode(rows):
    rows["episodes"].get(keys.OBSERVATION)[1, 2, 0] = math.nan


def _other_keys(rows):
    rows["episodes"] = rows["episodes"].exclude(keys.VALID)


def _other_length(rows):
    rows["episodes"] = make_episodes(3).apply(lambda v: v[:, :-1], batch_size=[3, T - 1])


BAD_INPUTS = {
    "solution-nan": (lambda r: r["solution"].__setitem__((0, 1), math.nan), "solution"),
    "solution-shape": (lambda r: r.update(solution=torch.zeros(3, P + 1)), "solution"),
    "measures-inf": (lambda r: r["measures"].__setitem__((2, 0), math.inf), "measures"),
    "measures-shape": (lambda r: r.update(measures=torch.zeros(3, D + 1)), "measures"),
    "objective-nan": (lambda r: r["objective"].__setitem__(0, math.nan), "objective"),
    "objective-shape": (lambda r: r.update(objective=torch.zeros(4)), "objective"),
    "uids-float": (lambda r: r.update(uids=r["uids"].double()), "uids"),
    "parent-uids-float": (lambda r: r.update(parent_uids=r["parent_uids"].double()), "parent_uids"),
    "visits-negative": (lambda r: r.update(visits=torch.tensor([1, -1, 1])), "visits"),
    "episodes-nan": (_nan_episode, "episodes"),
    "episodes-batch": (lambda r: r.update(episodes=make_episodes(4)), "episodes"),
    "episodes-type": (lambda r: r.update(episodes=torch.zeros(3, T)), "episodes"),
    "episodes-keys": (_other_keys, "episodes"),
    "episodes-length": (_other_length, "episodes"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_raises_and_writes_nothing(archive_cls, case):
    corrupt, name = BAD_INPUTS[case]
    archive = archive_cls(P, D, capacity=4)
    archive.add(**make_rows(3))
    before = snapshot(archive)
    rows = make_rows(3, first_uid=2, seed=9)  # uid 2 is stored: a partial write would show
    corrupt(rows)
    with pytest.raises(ValueError, match=name):
        archive.add(**rows)
    assert_same_state(before, snapshot(archive))
    with pytest.raises(ValueError, match="objective"):
        archive.update_fitness(torch.tensor([0]), torch.tensor([math.nan]))
    assert_same_state(before, snapshot(archive))


def test_data_is_one_store_of_every_field(archive_cls):
    archive = archive_cls(P, D, capacity=8)
    rows = make_rows(5)
    uids = archive.add(**rows)
    data = archive.data
    assert data.batch_size == (5,) and set(Archive.FIELDS) <= set(data.keys())
    assert torch.equal(data["flat"], archive.flat) and torch.equal(data["uids"], uids)
    assert torch.equal(data["descriptors"], rows["measures"]) and data["episodes"].batch_size[0] == 5


@pytest.mark.parametrize("cls", [EliteArchive, NoveltyArchive])
def test_lazily_grown_storage_behaves_as_storage_allocated_at_once(cls, monkeypatch):
    """The store starts at ``initial_rows`` and doubles as entries arrive: a sequence of adds (with repeats,
    episodes and evictions past the capacity) leaves the same entries as an archive allocated whole."""
    g = torch.Generator().manual_seed(0)
    archives = []
    for rows in (1, 10):  # 10 = the capacity: everything allocated at construction
        monkeypatch.setattr(cls, "initial_rows", rows)
        archives.append(cls(4, 2, capacity=10))
    assert archives[0]._store.batch_size[0] == 1 and archives[1]._store.batch_size[0] == 10
    for step in range(8):
        n = int(torch.randint(1, 5, (1,), generator=g))
        uids = torch.randint(0, 30, (n,), generator=g)
        flat = uids.unsqueeze(1).float().expand(n, 4) / 7  # one parameter vector per uid
        phi, desc = torch.rand(n, generator=g), torch.randn(n, 2, generator=g)
        episodes = TensorDict({"x": torch.randn(n, 3, generator=g)}, batch_size=[n, 3])
        for archive in archives:
            archive.add(flat, phi, desc, episodes=episodes, uids=uids)
        a, b = archives[0].data, archives[1].data
        assert len(archives[0]) == len(archives[1])
        assert all(torch.equal(a.get(k), b.get(k)) for k in b.keys(include_nested=True, leaves_only=True)), step
    assert archives[0]._store.batch_size[0] <= 10 and len(archives[0]) == 10  # filled, never past the capacity
