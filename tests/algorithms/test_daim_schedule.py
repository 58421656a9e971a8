"""DAIMConfig.schedule="parallel" (Algorithm 2's line 9 read literally, issue 14): the islands work on the state of the
iteration's start, the first iteration is line 7's mainland run alone, and a checkpoint inside a cut iteration
(the islands done, the mainland cut) resumes exactly."""

from __future__ import annotations

import pytest
from test_contract import TINY

from daim_torchrl.algorithms import ALGORITHMS, load_checkpoint, save_checkpoint
from daim_torchrl.algorithms.base import StopRequested
from daim_torchrl.config import ConfigError, apply_overrides, merge


def make(**extra):
    algo_cls, config_cls = ALGORITHMS["daim"]
    return algo_cls(apply_overrides(config_cls(), merge(TINY["daim"], {"schedule": "parallel", "generations": 2}, extra)))


def steady(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if not k.startswith("time/") and v == v}


def test_the_first_iteration_is_the_initial_mainland_run_and_the_islands_read_the_start_state():
    algo = make()
    first = algo.step()
    assert not any(k.startswith("island/") for k in first)  # line 7: no elite teams yet, no island steps
    assert all(island.iterations == 0 for island in algo.islands)
    rows_before = [len(algo.buffers[c]) for c in range(3)]
    seen = []
    for island in algo.islands:
        step = island.step

        def spy(context, uids=None, island=island, step=step):
            seen.append((island.class_index, len(island.replay), algo.mainland.generation))
            return step(context, uids)

        island.step = spy
    second = algo.step()
    assert any(k.startswith("island/") for k in second)
    # Every island stepped before this iteration's generations added to R_i: on the iteration's start state.
    assert seen and all(n == rows_before[c] and generation == 2 for c, n, generation in seen)
    assert algo.mainland.generation == 4


def test_a_checkpoint_inside_a_cut_iteration_resumes_exactly(tmp_path):
    whole = make()
    expected = [steady(whole.step()) for _ in range(3)]
    cut = make()
    cut.step()
    cut.should_stop = lambda: cut._generations_done == 1  # the islands have stepped, the mainland is cut
    with pytest.raises(StopRequested):
        cut.step()
    save_checkpoint(tmp_path / "checkpoint.pt", cut)
    resumed = make()
    load_checkpoint(tmp_path / "checkpoint.pt", resumed)
    assert resumed.mid_iteration
    assert [steady(resumed.step()) for _ in range(2)] == expected[1:]
    assert resumed.frames == whole.frames


def test_parallel_with_the_learners_team_is_refused():
    with pytest.raises(ConfigError, match=r"^schedule: must be 'sequential' under learners_team\.episodes=2 "
                                          r"\('parallel' runs the islands while the mainland trains"):
        make(learners_team={"episodes": 2})
