"""tools/diversity_table.py: which runs of several batches make one Table 1 (the methods read together)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import diversity_table  # noqa: E402

from daim_torchrl.compare.plan import parse_problem  # noqa: E402
from daim_torchrl.rundir import CHECKPOINT_NAME  # noqa: E402


def fake_run(root: Path, method: str, seed: int, frames: int | None) -> None:
    """A run directory as compare.py leaves it: a checkpoint and log.txt, ended at ``frames`` (None: still going)."""
    run = root / "runs" / method / "cim_c3" / f"seed{seed}"
    run.mkdir(parents=True)
    (run / CHECKPOINT_NAME).write_bytes(b"x")
    lines = [f"2026-12-24 00:19:52 new run in {run}"]
    if frames is not None:
        lines.append(f"2026-12-24 00:28:30 max_frames=3,000,000 reached inside an iteration: stopped at iteration 74, "
                     f"generation 748, {frames:,} frames, a generation boundary")
    (run / "log.txt").write_text("\n".join(lines) + "\n")


def test_runs_are_taken_from_the_directory_that_holds_their_method_and_unfinished_ones_are_named(tmp_path):
    first, second = tmp_path / "b1", tmp_path / "b2"
    fake_run(first, "daim", 10, 3_000_578)
    fake_run(first, "daim", 11, 3_001_800)
    fake_run(second, "im_shaped", 10, 3_000_000)
    fake_run(second, "im_shaped", 11, 1_200_000)  # resumable, not finished
    finished, missing = diversity_table.find_runs([first, second], ["daim", "im_shaped"], [parse_problem("cim_c3")],
                                                  [10, 11], 3_000_000)
    assert [(s.method, s.seed) for s in finished] == [("daim", 10), ("daim", 11), ("im_shaped", 10)]
    assert finished[2].run_dir == second / "runs" / "im_shaped" / "cim_c3" / "seed10"
    assert missing == ["im_shaped cim_c3 seed11"]


def test_a_method_in_two_directories_or_in_none_is_refused(tmp_path):
    for d in ("b1", "b2"):
        fake_run(tmp_path / d, "daim", 10, 3_000_000)
    with pytest.raises(SystemExit, match="'daim' must be in exactly one directory"):
        diversity_table.find_runs([tmp_path / "b1", tmp_path / "b2"], ["daim"], [parse_problem("cim_c3")], [10], 3_000_000)
    with pytest.raises(SystemExit, match="'merl' must be in exactly one directory, found in none"):
        diversity_table.find_runs([tmp_path / "b1"], ["merl"], [parse_problem("cim_c3")], [10], 3_000_000)


def test_seed_ranges():
    assert diversity_table.parse_seeds("10-14") == [10, 11, 12, 13, 14]
    assert diversity_table.parse_seeds("3,5-6") == [3, 5, 6]


@pytest.mark.parametrize("budget", ["lots", "0", "1.5k5"])
def test_a_budget_that_is_no_frame_count_is_one_error_line(tmp_path, capsys, budget):
    fake_run(tmp_path / "b1", "daim", 10, 3_000_000)
    argv = [str(tmp_path / "b1"), "--methods", "daim", "--problems", "cim_c3", "--seeds", "10", "--budget", budget,
            "--out", str(tmp_path / "out")]
    assert diversity_table.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: --budget: expected a frame count such as 3M or 500k, got {budget!r}"]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text", ["5-3", "a", "10-", "1,,2"])
def test_seeds_that_are_no_seeds_are_refused(text):
    import argparse

    with pytest.raises(argparse.ArgumentTypeError, match="expected seeds such as 10-14"):
        diversity_table.parse_seeds(text)


def test_table1_at_runs_the_script_with_a_commits_package_and_removes_its_worktree(tmp_path):
    """``tools/table1_at.sh HEAD ...``: the script runs from a temporary worktree of the commit (here, one whose
    runs are not finished: one error line, exit 1), and the worktree is gone afterwards; an unknown commit is
    refused by name."""
    import subprocess

    if subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True).returncode != 0:
        pytest.skip("not a git checkout")
    fake_run(tmp_path / "b1", "daim", 10, None)  # still going
    script = str(ROOT / "tools" / "table1_at.sh")
    before = subprocess.run(["git", "-C", str(ROOT), "worktree", "list"], capture_output=True, text=True).stdout
    env = {**os.environ, "PYTHON": sys.executable}
    done = subprocess.run([script, "HEAD", str(tmp_path / "b1"), "--methods", "daim", "--problems", "cim_c3",
                           "--seeds", "10", "--out", str(tmp_path / "out")], capture_output=True, text=True,
                          timeout=300, env=env)
    assert done.returncode == 1, done.stderr
    assert "not finished, left out: daim cim_c3 seed10" in done.stderr and "no finished run" in done.stderr
    after = subprocess.run(["git", "-C", str(ROOT), "worktree", "list"], capture_output=True, text=True).stdout
    assert after == before
    bad = subprocess.run([script, "no-such-commit", str(tmp_path / "b1")], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "error: COMMIT: no commit no-such-commit" in bad.stderr
