"""Mainland (Algorithm 3): protocol guards, elites, crossover, tournament, mutation statistics.

Statistical tolerances: a count X ~ Binomial(N, p) is accepted within z = 4.5 standard deviations
(sqrt(N p (1 - p))) of N p; a correct implementation fails with probability < 7e-6 per check (normal
approximation, N p (1 - p) >= 100 everywhere below). The seeds are fixed, so the tests are deterministic; the
tolerance is what a different seed would need.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from daim_torchrl import operators as mainland_mod  # Algorithm 3's operators (issue 12: out of mainland.py)
from daim_torchrl.mainland import Mainland, MainlandConfig
from daim_torchrl.operators import perturb
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.teams import TeamBatch

Z = 4.5
TINY = ActorConfig(obs_dim=2, hidden_dim=2, num_hidden_layers=1)


def binomial_ok(count: float, n: int, p: float) -> bool:
    return abs(count - n * p) <= Z * math.sqrt(n * p * (1 - p))


def make(pop=10, elites=2, composition=(0, 1, 2, 0, 1, 2), seed=0, **cfg) -> Mainland:
    config = MainlandConfig(population_size=pop, num_elites=elites, **cfg)
    return Mainland.random(config, TINY, list(composition), generator=torch.Generator().manual_seed(seed))


def slot_flats(m: Mainland) -> list[list[torch.Tensor]]:
    pop = m.population
    return [
        [m.pools[int(c)].get_flat(int(i))[0] for c, i in zip(pop.classes[t], pop.policy_ids[t], strict=True)]
        for t in range(pop.num_teams)
    ]


# ---------------------------------------------------------------------- protocol and bad input
def test_ask_twice_raises():
    m = make()
    m.ask()
    with pytest.raises(RuntimeError, match="ask"):
        m.ask()


def test_tell_without_ask_raises():
    with pytest.raises(RuntimeError, match="without ask"):
        make().tell(torch.zeros(10))


@pytest.mark.parametrize("phi", [torch.zeros(9), torch.zeros(11)])
def test_tell_wrong_length_raises(phi):
    m = make()
    m.ask()
    with pytest.raises(ValueError, match="population_size=10"):
        m.tell(phi)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_tell_non_finite_raises(bad):
    m = make()
    m.ask()
    phi = torch.zeros(10)
    phi[3] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        m.tell(phi)


def test_elites_larger_than_population_raise():
    with pytest.raises(ValueError, match="num_elites"):
        MainlandConfig(population_size=5, num_elites=6)


@pytest.mark.parametrize(
    "field,value", [("mutation_prob", 1.5), ("mutation_frac", -0.1), ("tournament_size", 0), ("noise", "bogus")]
)
def test_config_validation_names_field(field, value):
    with pytest.raises(ValueError, match=rf"^MainlandConfig\.{field}: must be .+, got "):
        MainlandConfig(**{field: value})


def test_population_with_missing_policy_raises():
    pools = [PolicyPool(TINY, 2) for _ in range(3)]
    for p in pools:
        p.init_random(2)
    teams = TeamBatch(torch.tensor([[0, 1, 2]] * 2), torch.tensor([[0, 1, 5], [0, 0, 0]]))
    with pytest.raises(ValueError, match="population"):
        Mainland(MainlandConfig(population_size=2, num_elites=1), pools, teams)


def test_population_with_missing_class_raises():
    pools = [PolicyPool(TINY, 2) for _ in range(2)]
    for p in pools:
        p.init_random(2)
    teams = TeamBatch(torch.tensor([[0, 1, 2]] * 2), torch.zeros(2, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="no pool"):
        Mainland(MainlandConfig(population_size=2, num_elites=1), pools, teams)


# ---------------------------------------------------------------------- elites, crossover, tournament
def test_elites_survive_unchanged_and_lead_the_population():
    m = make(pop=12, elites=3)
    before = slot_flats(m)
    before_uids = m.team_uids(m.population)
    m.ask()
    phi = torch.rand(12, generator=torch.Generator().manual_seed(1))
    m.tell(phi)
    order = torch.argsort(phi, descending=True)[:3]
    after = slot_flats(m)
    after_uids = m.team_uids(m.population)
    for new_t, old_t in enumerate(order.tolist()):
        assert torch.equal(after_uids[new_t], before_uids[old_t])
        for a, b in zip(after[new_t], before[old_t], strict=True):
            assert torch.equal(a, b)
    assert torch.equal(m.elites.classes, m.population.classes[:3])


def test_elites_index_the_new_pools():
    """After tell (and after replace_non_elites, which compacts again), mainland.elites reads the elite policies
    from mainland.pools: the islands and the recipe's video use the two together."""
    m = make(pop=12, elites=3)
    before, before_uids = slot_flats(m), m.team_uids(m.population)
    m.ask()
    phi = torch.rand(12, generator=torch.Generator().manual_seed(4))
    m.tell(phi)
    top = torch.argsort(phi, descending=True)[:3].tolist()
    for replaced in (False, True):
        if replaced:
            classes = m.population.classes[3:]
            policies = []
            for c, pool in enumerate(m.pools):
                n = int((classes == c).sum())
                uid = m.lineage.new_uids(n)
                policies.append((torch.randn(n, pool.num_params, generator=torch.Generator().manual_seed(c)), uid))
            m.replace_non_elites(classes, policies)
        assert torch.equal(m.team_uids(m.elites), before_uids[top])
        for k, t in enumerate(top):
            for s, (c, i) in enumerate(zip(m.elites.classes[k], m.elites.policy_ids[k], strict=True)):
                assert torch.equal(m.pools[int(c)].get_flat(int(i))[0], before[t][s])


def test_children_are_single_point_crossovers_of_an_elite_and_a_non_elite():
    S = 6
    m = make(pop=20, elites=4, mutation_prob=0.0)
    uids = m.team_uids(m.population)
    owner = {int(u): t for t in range(20) for u in uids[t]}
    m.ask()
    phi = torch.linspace(1.0, 0.0, 20)  # team t has rank t
    m.tell(phi)
    children = m.team_uids(m.population)[4:]
    for child in children:
        src = [owner[int(u)] for u in child]
        cut = next(k for k in range(S) if src[k] != src[0])
        assert 1 <= cut <= S - 1
        assert all(s == src[0] for s in src[:cut]) and all(s == src[cut] for s in src[cut:])
        assert src[0] < 4 <= src[cut]  # prefix from an elite, suffix from a non-elite


def test_cut_points_uniform_and_tournament_distribution():
    """Cut k ~ U{1..S-1}; t_y = best of 2 uniform draws from the n non-elites, so the j-th best (j = 1..n)
    is chosen with probability (2 (n - j) + 1) / n^2."""
    S, P, e = 4, 12, 2
    n = P - e
    cuts = torch.zeros(S, dtype=torch.long)
    ranks = torch.zeros(n, dtype=torch.long)
    trials = 0
    for seed in range(240):
        m = make(pop=P, elites=e, composition=(0, 1, 2, 0), seed=seed, mutation_prob=0.0)
        uids = m.team_uids(m.population)
        owner = {int(u): t for t in range(P) for u in uids[t]}
        m.ask()
        m.tell(torch.linspace(1.0, 0.0, P))
        for child in m.team_uids(m.population)[e:]:
            src = [owner[int(u)] for u in child]
            cut = next(k for k in range(S) if src[k] != src[0])
            cuts[cut] += 1
            ranks[src[cut] - e] += 1
            trials += 1
    assert cuts[0] == 0
    for k in range(1, S):
        assert binomial_ok(float(cuts[k]), trials, 1 / (S - 1))
    for j in range(1, n + 1):
        assert binomial_ok(float(ranks[j - 1]), trials, (2 * (n - j) + 1) / n**2)


# ---------------------------------------------------------------------- mutation
def test_perturbation_obeys_mf_and_std():
    """m_f and the noise std of Algorithm 3 line 9 (m_p, the choice of mutated slots, is checked through tell)."""
    k, P = 1200, 200
    cfg = MainlandConfig(mutation_frac=0.15, mutation_std=0.1)
    parents = torch.randn(k, P, generator=torch.Generator().manual_seed(0))
    children, ok = perturb(parents, cfg, torch.Generator().manual_seed(1))
    assert ok.all()
    changed = children != parents
    assert binomial_ok(float(changed.sum()), k * P, 0.15)
    delta = (children - parents)[changed]
    # sample std of N normal draws has relative standard error 1 / sqrt(2 N)
    assert abs(delta.std().item() / 0.1 - 1) <= Z / math.sqrt(2 * delta.numel())
    assert abs(delta.mean().item()) <= Z * 0.1 / math.sqrt(delta.numel())


# ---------------------------------------------------------------------- hit positions (geometric skipping)
def _hit_positions_reference(n: int, p: float, generator: torch.Generator, draws: int) -> list[int]:
    """Slow, obviously correct: walk the uniforms one by one (drawn in the same rounds of ``draws``), each
    giving the gap 1 + floor(log(1 - u) / log(1 - p)) to the next hit, until a hit falls at or past n."""
    log_q = torch.tensor(math.log1p(-p))
    hits, pos = [], -1
    while True:
        for u in torch.rand(draws, generator=generator):
            pos += 1 + int(torch.floor(torch.log1p(-u) / log_q))
            if pos >= n:
                return hits
            hits.append(pos)


@pytest.mark.parametrize("draws", [None, 3, 50])
@pytest.mark.parametrize("p", [0.15, 0.6])
def test_hit_positions_match_a_one_by_one_reference(p, draws):
    n = 997
    fast = mainland_mod._hit_positions(n, p, torch.Generator().manual_seed(4), torch.device("cpu"), draws=draws)
    default = math.ceil(n * p + 6.0 * math.sqrt(n * p * (1.0 - p))) + 8
    slow = _hit_positions_reference(n, p, torch.Generator().manual_seed(4), draws or default)
    assert fast.tolist() == slow  # draws=3 and 50: many rounds, the continuation path


@pytest.mark.parametrize("p", [0.001, 0.15, 0.5, 0.97])
def test_hit_positions_are_independent_bernoulli_trials(p):
    """Count ~ Binomial(R n, p); per-position counts ~ Binomial(R, p) (chi-square over n positions); adjacent
    pairs: sum of X_i X_{i+1} has mean m p^2 and variance m p^2 (1 - p^2) + 2 (m - 1) (p^3 - p^4) per row
    of m = n - 1 overlapping pairs (neighbouring pairs share a trial), checked where that mean is >= 100 (the
    normal approximation of the module docstring)."""
    n, reps = 200, 3000 if p > 0.01 else 60000
    g = torch.Generator().manual_seed(11)
    # one call over reps rows of n: rows are consecutive runs of the same process
    hits = mainland_mod._hit_positions(reps * n, p, g, torch.device("cpu"))
    assert bool((hits.diff() > 0).all()) and int(hits.min()) >= 0 and int(hits.max()) < reps * n
    x = torch.zeros(reps * n)
    x[hits] = 1.0
    x = x.view(reps, n)
    assert binomial_ok(float(x.sum()), reps * n, p)
    per_pos = x.sum(0)
    chi2 = float(((per_pos - reps * p) ** 2 / (reps * p * (1 - p))).sum())
    assert abs(chi2 - n) <= Z * math.sqrt(2 * n)
    m = n - 1
    if reps * m * p**2 >= 100:
        pairs = float((x[:, 1:] * x[:, :-1]).sum())
        var = reps * (m * p**2 * (1 - p**2) + 2 * (m - 1) * (p**3 - p**4))
        assert abs(pairs - reps * m * p**2) <= Z * math.sqrt(var)


def test_hit_positions_edge_probabilities():
    g, cpu = torch.Generator().manual_seed(0), torch.device("cpu")
    assert mainland_mod._hit_positions(50, 0.0, g, cpu).numel() == 0
    assert torch.equal(mainland_mod._hit_positions(50, 1.0, g, cpu), torch.arange(50))
    assert mainland_mod._hit_positions(0, 0.5, g, cpu).numel() == 0


def test_failed_mutation_in_tell_keeps_the_parent(monkeypatch):
    """A mutation still non-finite after max_redraws is dropped inside tell: its slot keeps the parent's policy
    (same uid and weights), no lineage entry is recorded for it, and the pools stay finite and compact."""
    real = mainland_mod._perturb_once

    def first_row_always_bad(flat, config, generator):
        idx, new = real(flat, config, generator)
        new = new.clone()
        new[idx // flat.shape[1] == 0] = float("nan")  # row 0 of every draw: the first mutated slot per class
        return idx, new

    monkeypatch.setattr(mainland_mod, "_perturb_once", first_row_always_bad)
    m = make(pop=10, elites=2, mutation_prob=1.0, mutation_frac=0.5, max_redraws=2)
    parent_uids = m.team_uids(m.population)
    m.ask()
    info = m.tell(torch.linspace(1.0, 0.0, 10))  # team t keeps rank t
    uids = m.team_uids(m.population)
    born = m.lineage["generation"] == 1
    assert info.mutated == int(born.sum())
    new_uid = torch.isin(uids, m.lineage["uid"][born])
    assert int((~new_uid[2:]).sum()) == 3  # one failed slot per class among the children
    for c, pool in enumerate(m.pools):
        assert torch.isfinite(pool.flat).all()
        used = m.population.policy_ids[m.population.classes == c].unique()
        assert torch.equal(used, torch.arange(len(pool)))
    old = set(parent_uids.reshape(-1).tolist())
    assert all(int(u) in old for u in uids[2:][~new_uid[2:]])  # the failed slots hold an existing policy


def test_mainland_mutates_every_new_team_slot_with_mp():
    P, e, S = 50, 5, 6
    m = make(pop=P, elites=e, mutation_prob=0.6)
    m.ask()
    info = m.tell(torch.rand(P, generator=torch.Generator().manual_seed(3)))
    assert binomial_ok(info.mutated, (P - e) * S, 0.6)
    born = m.lineage["generation"] == 1
    assert int(born.sum()) == info.mutated
    assert torch.all(m.lineage["parent_uid"][born] >= 0)


def test_proportional_noise_scales_with_weight():
    cfg = MainlandConfig(mutation_prob=1.0, mutation_frac=1.0, mutation_std=0.1, noise="proportional")
    parents = torch.full((1, 20000), 5.0)
    children, _ = perturb(parents, cfg, torch.Generator().manual_seed(0))
    rel = (children - parents).std().item() / 0.5
    assert abs(rel - 1) <= Z / math.sqrt(2 * 20000)


@pytest.mark.parametrize("inplace", [False, True])
@pytest.mark.parametrize("bad", ["all", "first"])
def test_non_finite_mutation_is_redrawn(monkeypatch, inplace, bad):
    calls = {"n": 0}
    real = mainland_mod._perturb_once

    def flaky(flat, config, generator):
        idx, new = real(flat, config, generator)
        calls["n"] += 1
        if calls["n"] == 1:
            new = new.clone()
            if bad == "all":
                new[:] = float("inf")
            else:  # only the hits of row 0 are non-finite: the other rows keep this draw
                new[idx // flat.shape[1] == 0] = float("inf")
        return idx, new

    monkeypatch.setattr(mainland_mod, "_perturb_once", flaky)
    cfg = MainlandConfig(mutation_prob=1.0, mutation_frac=0.5)
    parents = torch.zeros(4, 10)
    children, ok = perturb(parents.clone() if inplace else parents, cfg, torch.Generator().manual_seed(0), inplace=inplace)
    assert calls["n"] == 2
    assert torch.all(ok) and torch.isfinite(children).all() and not torch.equal(children, parents)
    assert torch.equal(parents, torch.zeros(4, 10))  # not written unless inplace
    # Reference: the same generator stream drawn by hand. Draw 1 for all rows, draw 2 for the redrawn rows only.
    g = torch.Generator().manual_seed(0)
    idx1, new1 = real(parents, cfg, g)
    expected = parents.clone()
    redrawn = torch.arange(4) if bad == "all" else torch.tensor([0])
    kept_hits = ~torch.isin(idx1 // 10, redrawn)
    expected.view(-1)[idx1[kept_hits]] = new1[kept_hits]
    idx2, new2 = real(parents[redrawn], cfg, g)
    expected[redrawn[idx2 // 10], idx2 % 10] = new2
    assert torch.equal(children, expected)


def test_always_non_finite_mutation_keeps_the_parent():
    cfg = MainlandConfig(mutation_prob=1.0, mutation_frac=1.0, mutation_std=float("inf"), weight_limit=float("inf"), max_redraws=3)
    parents = torch.randn(5, 8, generator=torch.Generator().manual_seed(0))
    children, ok = perturb(parents, cfg, torch.Generator().manual_seed(1))
    assert not ok.any()
    assert torch.equal(children, parents)


def test_pools_hold_only_finite_policies_used_by_the_population():
    m = make(pop=10, elites=2, mutation_std=float("inf"), weight_limit=float("inf"), mutation_frac=0.02, max_redraws=1)
    for _ in range(3):
        m.ask()
        m.tell(torch.rand(10, generator=torch.Generator().manual_seed(m.generation)))
    for c, pool in enumerate(m.pools):
        flat = pool.get_flat(torch.arange(len(pool)))
        assert torch.isfinite(flat).all()
        used = m.population.policy_ids[m.population.classes == c].unique()
        assert torch.equal(used, torch.arange(len(pool)))  # compacted: every entry is used


def test_state_dict_round_trip_continues_identically():
    a = make(pop=10, elites=2, seed=5)
    for _ in range(2):
        a.ask()
        a.tell(torch.rand(10, generator=torch.Generator().manual_seed(a.generation)))
    state = a.state_dict()
    b = make(pop=10, elites=2, seed=99)
    b.load_state_dict(state)
    for m in (a, b):
        m.ask()
        m.tell(torch.linspace(0, 1, 10))
    assert torch.equal(a.team_uids(a.population), b.team_uids(b.population))
    for pa, pb in zip(a.pools, b.pools, strict=True):
        assert torch.equal(pa.get_flat(torch.arange(len(pa))), pb.get_flat(torch.arange(len(pb))))


def test_tie_break_ranks_equal_phi_lexicographically():
    m = make(pop=6, elites=3)
    uids = m.team_uids(m.population)
    m.ask()
    phi = torch.tensor([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    keys = torch.tensor([[1.0, 0.0], [0.0, 0.0], [2.0, 0.1], [2.0, 0.3], [0.0, 9.0], [1.0, 0.0]])
    m.tell(phi, tie_break=keys)
    # phi first (team 1), then transitions (teams 3 and 2 tie at 2; dense breaks it: 3 before 2)
    expected = uids[torch.tensor([1, 3, 2])]
    assert torch.equal(m.team_uids(m.population)[:3], expected)


def test_tie_break_of_wrong_shape_raises():
    m = make(pop=6, elites=3)
    m.ask()
    with pytest.raises(ValueError, match="tie_break"):
        m.tell(torch.zeros(6), tie_break=torch.zeros(5))


def test_a_class_can_vanish_from_the_population_without_breaking_compaction():
    """Crossover of teams with different compositions can drop a class; its pool then empties."""
    pools = [PolicyPool(TINY, 4) for _ in range(3)]
    for p in pools:
        p.init_random(4)
    classes = torch.tensor([[0, 0, 1], [0, 1, 1], [0, 0, 0], [0, 0, 1]])
    m = Mainland(MainlandConfig(population_size=4, num_elites=1), pools, TeamBatch(classes, torch.zeros(4, 3, dtype=torch.long)))
    for _ in range(3):
        m.ask()
        m.tell(torch.tensor([1.0, 0.0, 0.0, 0.0]))
    assert len(m.pools[2]) == 0  # class 2 never appears
    m.population.validate([len(p) for p in m.pools])


# ---------------------------------------------------------------------- ranking and class-block crossover (issue 11)
def test_tell_returns_the_ranking_of_rank_teams():
    m = make(pop=6, elites=3)
    uids = m.team_uids(m.population)
    m.ask()
    phi = torch.tensor([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    keys = torch.tensor([[1.0, 0.0], [0.0, 0.0], [2.0, 0.1], [2.0, 0.3], [0.0, 9.0], [1.0, 0.0]])
    told = m.tell(phi, tie_break=keys)
    order = mainland_mod.rank_teams(phi, keys)
    assert order.tolist() == [1, 3, 2, 0, 5, 4]  # phi, then transitions, then dense; 0 before 5 (stable)
    assert torch.equal(told.order, order) and torch.equal(told.elite_rows, order[:3]) and m.last is told
    assert torch.equal(m.team_uids(m.elites), uids[order[:3]])


def test_crossover_option_is_validated():
    with pytest.raises(ValueError, match="crossover"):
        MainlandConfig(crossover="uniform")


def class_blocks_reference(cx, ix, cy, iy, from_y):
    """One child, one slot at a time: class-c slot number k of t_x takes t_y's (k mod m)-th class-c policy."""
    out = ix.clone()
    n, S = cx.shape
    for j in range(n):
        for s in range(S):
            c = int(cx[j, s])
            k = sum(1 for t in range(s) if int(cx[j, t]) == c)
            y_slots = [t for t in range(S) if int(cy[j, t]) == c]
            if bool(from_y[j, c]) and y_slots:
                out[j, s] = iy[j, y_slots[k % len(y_slots)]]
    return cx.clone(), out


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 6), S=st.integers(1, 9), seed=st.integers(0, 2**31 - 1), class_sorted=st.booleans())
def test_class_block_crossover_matches_a_per_child_reference(n, S, seed, class_sorted):
    g = torch.Generator().manual_seed(seed)
    cx, cy = torch.randint(0, 3, (n, S), generator=g), torch.randint(0, 3, (n, S), generator=g)
    if class_sorted:  # DA-IM's teams are sorted by class
        cx, cy = cx.sort(1).values, cy.sort(1).values
    ix = torch.randint(0, 50, (n, S), generator=g)
    iy = torch.randint(50, 100, (n, S), generator=g)
    from_y = torch.rand(n, 3, generator=g) < 0.5
    cls, ids = mainland_mod.class_block_crossover(cx, ix, cy, iy, from_y)
    ref_cls, ref_ids = class_blocks_reference(cx, ix, cy, iy, from_y)
    assert torch.equal(cls, ref_cls) and torch.equal(cls, cx)
    assert torch.equal(ids, ref_ids)


def explains(cls_x, uid_x, cls_y, uid_y, child_cls, child_uid) -> bool:
    """Is the child t_x's composition with each class's policies all from t_x or all from t_y (cycled)?"""
    if not torch.equal(child_cls, cls_x):
        return False
    for c in range(3):
        mine, xs, ys = child_uid[child_cls == c].tolist(), uid_x[cls_x == c].tolist(), uid_y[cls_y == c].tolist()
        cycled = [ys[k % len(ys)] for k in range(len(xs))] if ys else xs
        if mine not in (xs, cycled):
            return False
    return True


@settings(max_examples=40, deadline=None)
@given(pop=st.integers(3, 10), S=st.integers(1, 7), seed=st.integers(0, 2**31 - 1), class_sorted=st.booleans())
def test_class_block_children_keep_their_elite_parents_composition(pop, S, seed, class_sorted):
    """Random compositions (one own policy per slot, so a uid names its team and slot): every child of tell has
    the slot classes (so the class multiset) of an elite t_x, and each class's policies are t_x's or, cycled, those
    of the same-class slots of one non-elite t_y."""
    g = torch.Generator().manual_seed(seed)
    e = 1 + seed % (pop - 1)
    classes = torch.randint(0, 3, (pop, S), generator=g)
    if class_sorted:
        classes = classes.sort(1).values
    pools, ids = [], torch.zeros_like(classes)
    for c in range(3):
        mask = classes == c
        pool = PolicyPool(TINY, max(1, int(mask.sum())), generator=g)
        if bool(mask.any()):
            ids[mask] = pool.init_random(int(mask.sum()))
        pools.append(pool)
    config = MainlandConfig(population_size=pop, num_elites=e, crossover="class_blocks", mutation_prob=0.0)
    m = Mainland(config, pools, TeamBatch(classes, ids), generator=g)
    uids = m.team_uids(m.population)
    m.ask()
    told = m.tell(torch.randint(0, 3, (pop,), generator=g).float())  # ties included
    elites, rest = told.order[:e].tolist(), told.order[e:].tolist()
    child_classes, child_uids = m.population.classes[e:], m.team_uids(m.population)[e:]
    elite_counts = {tuple(classes[x].bincount(minlength=3).tolist()) for x in elites}
    for cc, cu in zip(child_classes, child_uids, strict=True):
        assert tuple(cc.bincount(minlength=3).tolist()) in elite_counts
        assert any(
            explains(classes[x], uids[x], classes[y], uids[y], cc, cu) for x in elites for y in rest
        ), (cc.tolist(), cu.tolist())
    m.population.validate([len(p) for p in m.pools])


def test_single_point_can_drop_a_class_that_class_blocks_keeps():
    """The cause of issue 11's lost drillers: elite [0, 0, 1, 2] x non-elite [1, 1, 2, 2] cut at 2 is [0, 0, 2, 2]."""
    classes = torch.tensor([[0, 0, 1, 2], [1, 1, 2, 2]])

    def children(crossover: str, seed: int) -> torch.Tensor:
        pools = [PolicyPool(TINY, 2) for _ in range(3)]
        for p in pools:
            p.init_random(2)
        config = MainlandConfig(population_size=2, num_elites=1, crossover=crossover, mutation_prob=0.0)
        m = Mainland(config, pools, TeamBatch(classes, torch.zeros(2, 4, dtype=torch.long)),
                     generator=torch.Generator().manual_seed(seed))
        m.ask()
        m.tell(torch.tensor([1.0, 0.0]))
        return m.population.classes[1]

    single = [children("single_point", s) for s in range(30)]
    assert any(not bool((c == 1).any()) for c in single)  # a child without class 1
    assert all(torch.equal(children("class_blocks", s), classes[0]) for s in range(30))



# ---------------------------------------------------------------------- mutation_unit="team_policy"
def team_policy_units_reference(slots: list[int], ids: list[int], team_size: int, chosen_groups: list[bool]):
    """Groups in first-seen order of (team, id) over ascending slots; the first slot of a chosen group mutates,
    the others follow it."""
    groups: dict[tuple[int, int], list[int]] = {}
    for s in slots:
        groups.setdefault((s // team_size, ids[s]), []).append(s)
    keys = sorted(groups)  # torch.unique sorts the keys team-major, then by id
    followers, leader = [], []
    mutating = sorted(groups[key][0] for key, chosen in zip(keys, chosen_groups, strict=True) if chosen)
    for key, chosen in zip(keys, chosen_groups, strict=True):
        if chosen:
            for s in groups[key][1:]:
                followers.append(s)
                leader.append(mutating.index(groups[key][0]))
    order = sorted(range(len(followers)), key=lambda i: followers[i])
    return mutating, [followers[i] for i in order], [leader[i] for i in order]


@settings(max_examples=60, deadline=None)
@given(P=st.integers(1, 6), S=st.integers(1, 8), seed=st.integers(0, 2**31 - 1), prob=st.sampled_from([0.0, 0.5, 1.0]))
def test_team_policy_units_match_a_per_group_reference(P, S, seed, prob):
    g = torch.Generator().manual_seed(seed)
    ids = torch.randint(0, 4, (P, S), generator=g)
    slots = torch.nonzero(torch.rand(P * S, generator=g) < 0.7).squeeze(1)
    draw = torch.Generator().manual_seed(seed + 1)
    mutating, followers, leader = mainland_mod._team_policy_units(slots, ids, S, prob, draw)
    keys = sorted({(int(s) // S, int(ids.view(-1)[s])) for s in slots})
    chosen = (torch.rand(len(keys), generator=torch.Generator().manual_seed(seed + 1)) < prob).tolist()
    ref = team_policy_units_reference(slots.tolist(), ids.view(-1).tolist(), S, chosen)
    assert (mutating.tolist(), followers.tolist(), leader.tolist()) == ref


@pytest.mark.parametrize("crossover", ["class_blocks", "single_point"])
def test_team_policy_mutation_keeps_one_policy_per_class_and_team(crossover):
    """With shared_init and class-block crossover every team keeps one policy per class for 20 generations; the
    same run mutating slot by slot does not (4 slots of a class, m_p = 0.6: a child class keeps one policy with
    probability 0.4^4 + 0.6 * ... < 0.2, over 8 children x 3 classes x 20 generations). Single-point crossover
    can mix two parents' policies of a class, so there only the mutation count is checked: one new policy per
    mutated (team, policy) group."""
    comp = [0, 1, 2] * 4

    def run(unit: str) -> tuple[int, list[int]]:
        config = MainlandConfig(population_size=10, num_elites=2, mutation_unit=unit, crossover=crossover)
        m = Mainland.random(config, TINY, comp, shared_init=True, generator=torch.Generator().manual_seed(0))
        split, created = 0, []
        for gen in range(20):
            pop = m.population
            before = {(t, c): set(pop.policy_ids[t][pop.classes[t] == c].tolist()) for t in range(10) for c in range(3)}
            m.ask()
            info = m.tell(torch.rand(10, generator=torch.Generator().manual_seed(gen)))
            pop = m.population
            split += sum(
                len(set(pop.policy_ids[t][pop.classes[t] == c].tolist())) > 1 for t in range(10) for c in range(3)
            )
            created.append(info.mutated)
            assert before  # the population was read before tell
        return split, created

    split_team, created_team = run("team_policy")
    split_slot, created_slot = run("slot")
    if crossover == "class_blocks":
        assert split_team == 0
        assert split_slot > 0
    # team_policy creates at most one child per (child team, class) group: 8 children x 3 classes
    assert max(created_team) <= 8 * 3 * (1 if crossover == "class_blocks" else 4)
    assert sum(created_slot) > sum(created_team)


def test_mutation_unit_is_validated():
    with pytest.raises(ValueError, match="mutation_unit"):
        MainlandConfig(mutation_unit="team")


def test_team_policy_mutation_that_fails_keeps_the_whole_group_on_its_parent():
    """Half of the mutations are non-finite (std inf on a random share of draws, max_redraws 0): every group
    either holds one finite new child or its old parent, never a mix, and the pools stay finite and compact."""
    config = MainlandConfig(population_size=8, num_elites=2, mutation_unit="team_policy", crossover="class_blocks",
                            mutation_std=float("inf"), weight_limit=float("inf"), mutation_frac=0.02, max_redraws=0)
    m = Mainland.random(config, TINY, [0, 1, 2] * 3, shared_init=True, generator=torch.Generator().manual_seed(3))
    for gen in range(6):
        m.ask()
        m.tell(torch.rand(8, generator=torch.Generator().manual_seed(gen)))
        pop = m.population
        for t in range(8):
            for c in range(3):
                assert pop.policy_ids[t][pop.classes[t] == c].unique().numel() == 1
        for c, pool in enumerate(m.pools):
            assert torch.isfinite(pool.get_flat(torch.arange(len(pool)))).all()
            assert torch.equal(pop.policy_ids[pop.classes == c].unique(), torch.arange(len(pool)))


def test_cancel_withdraws_an_ask_and_changes_nothing():
    m = make(pop=6, elites=2)
    state = m.state_dict()
    teams = m.ask()
    m.cancel()  # e.g. the evaluation raised
    with pytest.raises(RuntimeError, match="tell"):
        m.tell(torch.zeros(6))
    with pytest.raises(RuntimeError, match="pending"):
        m.cancel()
    again = m.ask()
    assert torch.equal(again.policy_ids, teams.policy_ids) and torch.equal(again.classes, teams.classes)
    assert m.generation == 0 and state["generator"] is not None
    assert torch.equal(m.generator.get_state(), state["generator"])  # no random draw either


def test_migrate_replaces_only_the_last_teams():
    """``migrate`` (MERL's learners' team): the last k teams become the migrants, one pool entry per repeated uid;
    every other team keeps its policies bit for bit, the elites included."""
    m = make(pop=6, elites=2)
    m.ask()
    m.tell(torch.arange(6.0))
    before = slot_flats(m)
    classes = torch.tensor([[0, 1, 2, 0, 1, 2]])
    flats = {c: torch.full((2, m.pools[c].flat.shape[1]), float(c + 7)) for c in range(3)}
    uids = {c: torch.full((2,), 1000 + c) for c in range(3)}
    sizes = [len(p) for p in m.pools]
    m.migrate(classes, [(flats[c], uids[c]) for c in range(3)])
    after = slot_flats(m)
    for t in range(5):
        assert all(torch.equal(a, b) for a, b in zip(before[t], after[t], strict=True)), t
    assert all(bool((f == int(c) + 7).all()) for c, f in zip(classes[0], after[5], strict=True))
    assert m.uids[0][m.population.policy_ids[5, 0]] == 1000
    ids = m.population.policy_ids[5]
    assert ids[0] == ids[3] and ids[1] == ids[4]  # the two slots of a class share the migrant's one entry
    assert all(len(p) <= s + 1 for p, s in zip(m.pools, sizes, strict=True))  # the last team's old policies may go
    with pytest.raises(ValueError, match="migrate: classes must have shape"):
        m.migrate(torch.zeros(5, 6, dtype=torch.long), [(flats[0], uids[0]), None, None])
    m.ask()
    with pytest.raises(RuntimeError, match="between ask"):
        m.migrate(classes, [(flats[c], uids[c]) for c in range(3)])
