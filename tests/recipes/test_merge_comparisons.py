"""Saved comparisons merged (daim_torchrl.compare.merge, tools/merge_comparisons.py): the cells are the t-interval
of the running max over the seeds of every directory, a stop_solved run holds 1.0 to the budget, bad input is named."""

from __future__ import annotations

import csv
import gzip
import math
import subprocess
import sys
from pathlib import Path

import pytest

from daim_torchrl.compare.merge import merge_comparisons, read_comparisons
from daim_torchrl.compare.results import ENDS_COLUMNS, SUMMARY_COLUMNS

ROOT = Path(__file__).resolve().parents[2]

#: method -> seed -> best phi per generation (one generation = 1000 frames), and (end frames, solved).
RUNS = {
    "a": {0: ([0.1, 0.4, 0.2], (3000, 0)), 1: ([0.0, 1.0], (2000, 1))},  # seed 1 solved at 2000 frames
    "b": {0: ([0.2, 0.2, 0.6], (3000, 0)), 1: ([0.3, 0.1], (2000, 0))},  # seed 1 ended early, unsolved
}


def write_comparison(directory: Path, runs: dict, *, gz: bool = False, ends: bool = True) -> Path:
    directory.mkdir(parents=True)
    rows, end_rows = [], []
    for method, seeds in runs.items():
        for seed, (phis, (end, solved)) in seeds.items():
            for g, phi in enumerate(phis):
                rows.append([method, "cim", 3, seed, 1000 * (g + 1), phi, max(phis[: g + 1]), ""])
            end_rows.append([method, "cim", 3, seed, end, solved])
    for name, columns, body, write in (("summary.csv", SUMMARY_COLUMNS, rows, True), ("ends.csv", ENDS_COLUMNS,
                                                                                         end_rows, ends)):
        if not write:
            continue
        with (directory / name).open("w", newline="") as fh:
            csv.writer(fh).writerows([columns, *body])
        if gz:
            path = directory / name
            path.with_name(f"{name}.gz").write_bytes(gzip.compress(path.read_bytes()))
            path.unlink()
    return directory


def hand(values: list[float]) -> str:
    t975 = {1: 12.706204736174694, 2: 4.302652729749462}[len(values) - 1]  # scipy.stats.t.ppf(0.975, df)
    mean = sum(values) / len(values)
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
    return f"{mean:.3f} ± {t975 * sd / math.sqrt(len(values)):.3f}"


def cells(table: str, method: str) -> list[str]:
    line = next(line for line in table.splitlines() if line.startswith(f"| {method} | cim | 3 |"))
    return [c.strip() for c in line.strip("|").split("|")][3:]


@pytest.mark.parametrize("gz", [False, True])
def test_two_directories_merge_into_one_table_and_plot(tmp_path, gz):
    one = write_comparison(tmp_path / "one", {"a": RUNS["a"]}, gz=gz)
    two = write_comparison(tmp_path / "two", {"b": RUNS["b"]}, gz=gz)
    written = merge_comparisons([one, two], tmp_path / "out", budget=3000, milestones=[1000, 2000, 3000])
    assert [p.name for p in written] == ["fitness_cim_c3.png", "table.md"]
    assert (tmp_path / "out" / "fitness_cim_c3.png").stat().st_size > 0
    table = (tmp_path / "out" / "table.md").read_text()
    # a: seed 1 solved at 2000 frames, so it holds 1.0 at 3000; b: seed 1 ended at 2000 unsolved: left out at 3000
    assert cells(table, "a") == ["2", hand([0.1, 0.0]), hand([0.4, 1.0]), hand([0.4, 1.0])]
    assert cells(table, "b") == ["2", hand([0.2, 0.3]), hand([0.2, 0.3]), "0.600 (n=1)"]


def test_without_ends_csv_a_curve_ends_at_its_last_generation(tmp_path):
    old = write_comparison(tmp_path / "old", {"a": RUNS["a"]}, ends=False)
    seeds = read_comparisons([old], budget=3000)[("cim", 3)]["a"]
    assert seeds[1][0].tolist() == [1000.0, 2000.0]  # not held to the budget: ends.csv would say it was solved
    with_ends = read_comparisons([write_comparison(tmp_path / "new", {"a": RUNS["a"]})], budget=3000)
    assert with_ends[("cim", 3)]["a"][1][0].tolist() == [1000.0, 2000.0, 3000.0]


def test_a_run_in_two_directories_or_a_directory_without_summary_is_named(tmp_path):
    one = write_comparison(tmp_path / "one", {"a": RUNS["a"]})
    again = write_comparison(tmp_path / "again", {"a": {1: RUNS["a"][1]}})
    with pytest.raises(ValueError, match=r"run a cim_c3 seed1 is in both .*one and .*again"):
        read_comparisons([one, again], budget=3000)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty: no summary.csv"):
        read_comparisons([tmp_path / "empty"], budget=3000)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "summary.csv").write_text("method,seed\nx,0\n")
    with pytest.raises(ValueError, match=r"bad/summary.csv: lacks the column\(s\) \['problem'"):
        read_comparisons([tmp_path / "bad"], budget=3000)


def test_the_script_writes_its_outputs_and_names_bad_input(tmp_path):
    one = write_comparison(tmp_path / "one", RUNS)
    script = [sys.executable, str(ROOT / "tools" / "merge_comparisons.py")]
    ok = subprocess.run([*script, str(one), "--budget", "3k", "--milestones", "1k,3k", "--methods", "b,a",
                         "--out", str(tmp_path / "out")], capture_output=True, text=True, check=False)
    assert ok.returncode == 0, ok.stderr
    table = (tmp_path / "out" / "table.md").read_text()
    assert table.index("| b | cim") < table.index("| a | cim")  # --methods order
    assert "--methods b,a" in table  # the command, printed beside the table
    bad = subprocess.run([*script, str(one), "--methods", "a,zz"], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "methods ['zz'] are in none of the comparisons" in bad.stderr
    bad = subprocess.run([*script, str(one), "--budget", "lots"], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "expected a frame count such as 3M or 500k, got 'lots'" in bad.stderr


def write_evals(directory: Path, rows: list[tuple]) -> None:
    from daim_torchrl.compare.evals import EVAL_COLUMNS

    with (directory / "evals.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows([EVAL_COLUMNS, *rows])


def test_saved_evaluations_merge_into_stats_with_rliable(tmp_path):
    """Two batches' evals.csv: stats.md has each method's eval_phi at every milestone (a run's first evaluation at or
    past it; a solved run holds its last) and the probabilities of improvement."""
    first = write_comparison(tmp_path / "one", {"a": RUNS["a"]})
    second = write_comparison(tmp_path / "two", {"b": RUNS["b"]})
    write_evals(first, [("a", "cim", 3, 0, 1000, 0.2, 0.2, 0.2), ("a", "cim", 3, 0, 3000, 0.4, 0.3, 0.5),
                        ("a", "cim", 3, 1, 1000, 0.5, 0.5, 0.5), ("a", "cim", 3, 1, 2000, 1.0, 0.9, 1.0)])
    write_evals(second, [("b", "cim", 3, 0, 1000, 0.1, 0.1, 0.1), ("b", "cim", 3, 0, 3000, 0.3, 0.3, 0.3),
                         ("b", "cim", 3, 1, 2000, 0.2, 0.2, 0.2)])
    written = merge_comparisons([first, second], tmp_path / "m", budget=3000, milestones=[1000, 3000])
    stats = (tmp_path / "m" / "stats.md").read_text()
    assert (tmp_path / "m" / "profile_cim_c3.png") in written
    # a at 3000: seed 0 0.4, seed 1 solved at 2000 (its end < 3000) holds 1.0 -> mean 0.7
    assert any(line.startswith("| a | 3 k | 2 |") and "| 0.700 [0.400, 1.000] |" in line for line in stats.splitlines())
    # b at 3000: seed 1 ended at 2000 unsolved (a smaller budget): it has no value there, only seed 0's 0.3 counts
    assert any(line.startswith("| b | 3 k | 1 |") and "| 0.300 [0.300, 0.300] |" in line for line in stats.splitlines())
    assert "| a |  | 1.000 [1.000, 1.000] |" in stats  # every run of a beats every run of b at 3 k


def test_one_method_from_two_commits_is_refused_unless_forced(tmp_path):
    import json

    first = write_comparison(tmp_path / "one", {"a": {0: RUNS["a"][0]}})
    second = write_comparison(tmp_path / "two", {"a": {1: RUNS["a"][1]}})
    (first / "methods.json").write_text(json.dumps({"a": {"algorithm": "daim", "overrides": {"generations": 10},
                                                          "commit": "abc1234"}}))
    (second / "methods.json").write_text(json.dumps({"a": {"algorithm": "daim", "overrides": {"generations": 20},
                                                           "commit": "abc1234"}}))
    with pytest.raises(ValueError, match=r"method a differs between .*one and .*two in overrides.generations: 10 "
                                         r"against 20 \(merge anyway with --force"):
        merge_comparisons([first, second], tmp_path / "m", budget=3000, milestones=[3000])
    merge_comparisons([first, second], tmp_path / "m", budget=3000, milestones=[3000], force=True)
    table = (tmp_path / "m" / "table.md").read_text()
    assert "**Merged despite differences** (`--force`):" in table and "overrides.generations: 10 against 20" in table
