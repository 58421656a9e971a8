"""daim_torchrl.cores: free cores measured, and the one line a run says when its threads do not fit."""

from __future__ import annotations

import subprocess
import sys

import daim_torchrl.recipe as recipe
from daim_torchrl.cores import busy_cores, thread_warning, usable_cores


def test_the_warning_names_the_threads_the_free_cores_and_the_fix():
    line = thread_warning(2, busy=1.0, cores=2)
    assert line.startswith("threads=2 but only 1 of 2 cores is free") and "rerun with threads=1" in line
    assert thread_warning(1, busy=1.0, cores=2) is None
    assert thread_warning(2, busy=0.2, cores=2) is None  # a light neighbour rounds to no busy core
    assert "rerun with threads=1" in thread_warning(4, busy=3.0, cores=4)
    assert thread_warning(1, busy=5.0, cores=2) is None  # one thread always fits: nothing to fix


def test_a_spinning_process_counts_as_a_busy_core():
    """A pure-Python busy loop keeps one core near 100%: over 0.5 s at least 0.6 of a core is measured busy
    (the lower bound leaves room for a scheduler that shares the core with this process's waits)."""
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        assert busy_cores(0.5) >= 0.6
    finally:
        spinner.kill()
        spinner.wait()
    assert 1 <= usable_cores()


def test_a_run_says_the_warning_in_its_log(tmp_path, monkeypatch):
    monkeypatch.setattr(recipe, "thread_warning", lambda threads: f"threads={threads} do not fit (test)")
    run_dir = recipe.run_recipe("ccea", {"name": "t", "out_dir": str(tmp_path), "max_iterations": 1, "progress": False,
                                         "plots": False, "mainland": {"population_size": 6, "num_elites": 2}})
    assert "warning: threads=1 do not fit (test)" in (run_dir / "log.txt").read_text()
