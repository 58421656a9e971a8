"""daim_torchrl.metric_names against what runs write: every ``metrics.csv`` column of a smoke run of every algorithm has
a pattern, every pattern is logged by some run (or needs an option named in ``NOT_EXERCISED``), and
docs/metrics_reference.md is what tools/metrics_reference.py generates."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

from daim_torchrl.algorithms import ALGORITHMS
from daim_torchrl.config import merge
from daim_torchrl.logging import FIXED_COLUMNS, ROW_KINDS
from daim_torchrl.metric_names import ALGORITHM_NAMES, FAMILIES, METRICS, ROWS, MetricDoc, describe
from daim_torchrl.recipe import run_recipe

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import metrics_reference  # noqa: E402
from metrics_fingerprint import RUNS  # noqa: E402

#: Smoke runs of tools/metrics_fingerprint.py (one per algorithm, both problems, every cheap option that adds keys),
#: with changes: name -> fields merged over ``RUNS[name]``.
SMOKE = {
    "ccea_cim": {},
    # CM's classes, the fixes (theta^pg's own episodes: island/<class>/pg_rollout_frames), island_batching (time/islands/es)
    "daim_cm_fixes": {"island_batching": True},
    # the learners' team of every generation (diag/generation_learners/..., diag/migration/<class>/from_learner)
    "daim_cim_learners": {},
    "merl_cim": {},
    "im_cim": {},
    "mrl_cim": {},
    "method:learners_team": {},
}
#: Conditions (``MetricDoc.condition``) the smoke runs do not turn on, and why.
NOT_EXERCISED = {
    "`backend=ray`": "starts a Ray cluster and actors, too slow here (tests/algorithms/test_daim_ray.py checks Ray runs)",
}


@pytest.fixture(scope="module")
def logged(tmp_path_factory) -> dict[str, tuple[str, list[str], dict[str, set[str]]]]:
    """Per smoke run: its algorithm, the header of its metrics.csv and, per column, the row kinds with a value."""
    out = tmp_path_factory.mktemp("metric_names")
    runs = {}
    for name, fields in SMOKE.items():
        algorithm, base = RUNS[name]
        data = merge(base, fields, {"eval_every": 1000, "eval_episodes": 4, "name": name.replace(":", "_"),
                                    "out_dir": str(out), "progress": False, "plots": False, "threads": 1, "seed": 0})
        with (run_recipe(algorithm, data) / "metrics.csv").open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            kinds: dict[str, set[str]] = {column: set() for column in header}
            for row in reader:
                for column, value in zip(header, row, strict=True):
                    if value != "":
                        kinds[column].add(row[0])
        runs[name] = (algorithm, header, kinds)
    return runs


def test_the_reference_page_is_what_the_tool_generates():
    page = ROOT / "docs" / "metrics_reference.md"
    assert page.read_text() == metrics_reference.render(), f"docs/metrics_reference.md is stale: run {metrics_reference.COMMAND}"


def test_patterns_are_valid_and_grouped():
    assert set(ALGORITHM_NAMES) == set(ALGORITHMS)
    assert ROWS[: len(ROW_KINDS)] == ROW_KINDS
    patterns = [doc.pattern for doc in METRICS]
    assert len(patterns) == len(set(patterns))
    assert [doc.pattern for doc in METRICS if doc.family == "columns"] == list(FIXED_COLUMNS)
    assert {doc.family for doc in METRICS} == set(FAMILIES)
    assert all("|" not in doc.meaning and doc.meaning.endswith(".") for doc in METRICS)
    with pytest.raises(ValueError, match="unknown placeholders"):
        MetricDoc("island/<klass>/x", ("iteration",), ("daim",), "x.")
    with pytest.raises(ValueError, match="algorithms"):
        MetricDoc("x", ("iteration",), ("dqn",), "x.")


def test_describe_matches_whole_keys_with_one_segment_per_placeholder():
    assert describe("island/refiner/es_novelty").pattern == "island/<class>/es_novelty"
    assert describe("island/rover/frames").pattern == "island/<class>/frames"
    assert describe("island/phi_mean").pattern == "island/phi_mean"
    assert describe("mrl/share/driller/12").pattern == "mrl/share/<class>/<i>"
    assert describe("plots/behavior_space").rows == ("media",)
    assert describe("frames").family == "columns"
    for key in ("island/driller", "island/driller/es_novelty/x", "mrl/share/driller/a", "island/robot/frames",
                "mainland/best", "xmainland/best_phi"):
        assert describe(key) is None, key


@pytest.mark.slow
def test_every_logged_column_is_described_for_its_algorithm_and_rows(logged):
    assert {algorithm for algorithm, _, _ in logged.values()} == set(ALGORITHMS)
    for name, (algorithm, header, kinds) in logged.items():
        assert header[: len(FIXED_COLUMNS)] == list(FIXED_COLUMNS), name
        for column in header:
            docs = [doc for doc in METRICS if doc.matches(column)]
            assert len(docs) == 1, f"{name}: column {column!r} matches {[d.pattern for d in docs] or 'no pattern'}"
            doc = docs[0]
            assert algorithm in doc.algorithms, f"{name}: {column!r} is logged by {algorithm}, not in {doc.algorithms}"
            assert kinds[column] <= set(doc.rows), f"{name}: {column!r} in {sorted(kinds[column])} rows, not {doc.rows}"


@pytest.mark.slow
def test_every_pattern_is_logged_by_each_of_its_algorithms_in_each_of_its_rows(logged):
    seen: dict[str, set[tuple[str, str]]] = {doc.pattern: set() for doc in METRICS}
    for algorithm, header, kinds in logged.values():
        for column in header:
            seen[describe(column).pattern] |= {(algorithm, kind) for kind in kinds[column]}
    assert set(NOT_EXERCISED) <= {doc.condition for doc in METRICS}
    for doc in METRICS:
        if doc.rows == ("media",):  # W&B / TensorBoard only
            assert not seen[doc.pattern]
            continue
        if doc.condition in NOT_EXERCISED:
            assert not seen[doc.pattern], f"{doc.pattern} is logged without {doc.condition}: drop its condition"
            continue
        algorithms = {algorithm for algorithm, _ in seen[doc.pattern]}
        rows = {kind for _, kind in seen[doc.pattern]}
        assert algorithms == set(doc.algorithms), f"{doc.pattern}: logged by {sorted(algorithms)}, listed {doc.algorithms}"
        assert rows == set(doc.rows), f"{doc.pattern}: logged in {sorted(rows)} rows, listed {doc.rows}"
