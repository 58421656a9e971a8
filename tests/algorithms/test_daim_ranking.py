"""DA-IM's elites and f_i: the elite rows DA-IM archives are the teams ``Mainland.tell`` kept, and line 13 gets
the sum of ("team", "class_fitness") over every team of the iteration's N generations (section 4.4.1), across a
checkpoint inside a cut iteration too.

The mainland's evaluations are rewritten after ``evaluate_teams`` (phi 0 for every team: all ties; class fitness
a known function of the team row and generation), so that the tie-break decides the elites and f_i is nonzero
in a tiny run whose random policies finish no ore.
"""

from __future__ import annotations

import io

import pytest
import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import DAIM
from daim_torchrl.algorithms import daim as daim_mod
from daim_torchrl.algorithms.base import StopRequested
from daim_torchrl.alignment import composition_gradient
from daim_torchrl.recipe import parse

POP, ELITES = 6, 2


def tiny(**over):
    island = {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
              "product_episodes": 1}
    data = {"mainland": {"population_size": POP, "num_elites": ELITES}, "generations": 2, "island": island,
            "eav_states": 0, "replay": {"capacity": 2000, "episode_capacity": 64}, "threads": 1, **over}
    return parse("daim", data)[1]


def fake_class_fitness(teams, generation: int) -> torch.Tensor:
    """(num_teams, 3): class 0 counts 10 * a permutation of the rows (so row sums, the "transitions" tie-break
    key, are distinct), classes 1 and 2 small numbers that change with the generation."""
    t = torch.arange(teams.num_teams)
    return torch.stack([10.0 * ((5 * t + generation) % teams.num_teams), (t + generation) % 3.0, (t * generation) % 2.0], 1)


@pytest.fixture
def rigged(monkeypatch):
    """``rigged(algo)``: the mainland evaluations of ``algo`` (the one made last) get phi = 0 and the fake f_i."""
    real = daim_mod.evaluate_teams
    holder = []

    def evaluate(env, pools, teams, **kw):
        out = real(env, pools, teams, **kw)
        out.set(keys.PHI, torch.zeros_like(out[keys.PHI]))
        out.set(keys.CLASS_FITNESS, fake_class_fitness(teams, holder[-1].mainland.generation).to(out[keys.PHI]))
        return out

    monkeypatch.setattr(daim_mod, "evaluate_teams", evaluate)

    def attach(algo):
        holder.append(algo)
        return algo

    return attach


def spy(algo):
    """Record the mainland's kept elites, the rows DA-IM archives and the f given to the composition update."""
    seen = {}
    tell, archive, update = algo.mainland.tell, algo._archive_mainland, algo.composition.update

    def tell_spy(phi, tie_break=None):
        info = tell(phi, tie_break)
        seen["kept_uids"] = algo.mainland.team_uids(algo.mainland.elites)
        return info

    def archive_spy(last, pools, elite_rows):
        seen["last"], seen["elite_rows"] = last, elite_rows.clone()
        return archive(last, pools, elite_rows)

    def update_spy(f):
        seen["f"], seen["w_before"] = torch.as_tensor(f).clone(), algo.composition.w
        return update(f)

    algo.mainland.tell, algo._archive_mainland, algo.composition.update = tell_spy, archive_spy, update_spy
    return seen


def expected_elite_rows(last) -> list[int]:
    """Rank by phi, then transitions (the row sum of f_i), by hand: Python's sort is stable."""
    phi, transitions = last[keys.PHI].tolist(), last[keys.CLASS_FITNESS].sum(-1).tolist()
    return sorted(range(len(phi)), key=lambda r: (-phi[r], -transitions[r]))[:ELITES]


def test_elites_archived_are_the_teams_the_mainland_kept(rigged):
    """In an all-tie generation the mainland keeps the teams with the most transitions (``tie_break``); a re-ranking
    by phi alone would give rows 0 and 1."""
    algo = rigged(DAIM(tiny(tie_break="transitions")))
    seen = spy(algo)
    algo.step()
    last, rows = seen["last"], seen["elite_rows"]
    assert rows.tolist() == expected_elite_rows(last) != [0, 1]
    assert torch.equal(last[keys.POLICY_UID][rows], seen["kept_uids"])


def test_cumulative_f_is_the_sum_over_every_team_of_every_generation(rigged):
    algo = rigged(DAIM(tiny(generations=3)))
    seen = spy(algo)
    per_generation = []
    algo.on_generation(lambda a, _: per_generation.append(a._last.result[keys.CLASS_FITNESS].clone()))
    for _ in range(2):  # the second iteration starts a new sum
        per_generation.clear()
        metrics = algo.step()
        assert len(per_generation) == 3
        hand = torch.zeros(3, dtype=torch.float64)
        for result in per_generation:
            for team in range(POP):
                hand += result[team].double()
        assert seen["f"].dtype == torch.float64 and torch.equal(seen["f"], hand)
        cfg = algo.config.alignment
        step = cfg.alpha * composition_gradient(seen["w_before"], hand, cfg.nu)
        torch.testing.assert_close(algo.composition.w, seen["w_before"] + step, rtol=0, atol=1e-15)
        names = algo.env.config.class_names
        assert [metrics[f"alignment/f/{n}"] for n in names] == hand.tolist()


def test_cumulative_f_survives_a_checkpoint_inside_a_cut_iteration(rigged):
    cfg = tiny(generations=3)
    whole = rigged(DAIM(cfg))
    whole_seen = spy(whole)
    whole.step()
    cut = rigged(DAIM(cfg))
    cut.should_stop = lambda: cut._generations_done == 2
    with pytest.raises(StopRequested):
        cut.step()
    buffer = io.BytesIO()
    torch.save(cut.state_dict(), buffer)
    buffer.seek(0)
    resumed = rigged(DAIM(cfg))
    resumed.load_state_dict(torch.load(buffer, weights_only=False))
    resumed_seen = spy(resumed)
    resumed.step()
    assert float(whole_seen["f"].abs().sum()) > 0
    assert torch.equal(resumed_seen["f"], whole_seen["f"])
    assert torch.equal(resumed_seen["elite_rows"], whole_seen["elite_rows"])
    assert torch.equal(resumed.composition.w, whole.composition.w)


def test_recipe_override_class_blocks_reaches_the_mainland(monkeypatch):
    from daim_torchrl import operators as mainland_mod

    calls = []
    real = mainland_mod.class_block_crossover

    def counting(*args):
        calls.append(args[0].shape[0])
        return real(*args)

    monkeypatch.setattr(mainland_mod, "class_block_crossover", counting)
    algo = DAIM(tiny(mainland={"population_size": POP, "num_elites": ELITES, "crossover": "class_blocks"}))
    assert algo.mainland.config.crossover == "class_blocks"
    algo.step()
    assert calls == [POP - ELITES] * 2  # one call per generation, every child at once


@pytest.mark.parametrize(("field", "value"), [("tie_break", "phi"), ("schedule", "async")])
def test_options_are_validated_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        tiny(**{field: value})
