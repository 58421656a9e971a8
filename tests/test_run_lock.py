"""rundir.RunLock: one process per run directory path; run_recipe and compare.py refuse or skip a held one."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

from daim_torchrl.recipe import run_recipe
from daim_torchrl.rundir import RunError, RunLock, lock_holder, lock_path

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="RunLock locks nothing without fcntl")

HOLDER = textwrap.dedent('''
    import sys, time
    from pathlib import Path
    from daim_torchrl.rundir import RunLock
    with RunLock(sys.argv[1]):
        Path(sys.argv[2]).write_text("held")
        time.sleep(600)
''')


@pytest.fixture
def held(tmp_path):
    """A run directory path held by another process; yields (run_dir, that process)."""
    run_dir, ready = tmp_path / "x" / "seed0", tmp_path / "ready"
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(run_dir), str(ready)])
    deadline = time.monotonic() + 60
    while not ready.exists():
        assert proc.poll() is None and time.monotonic() < deadline, "the holder did not start"
        time.sleep(0.05)
    yield run_dir, proc
    proc.kill()
    proc.wait()


def test_a_held_path_is_refused_naming_the_holder_and_freed_when_it_is_killed(held):
    run_dir, proc = held
    assert lock_holder(run_dir) == str(proc.pid)
    with pytest.raises(RunError, match=rf"{run_dir} is in use by another process \(pid {proc.pid}\)"):
        with RunLock(run_dir, wait=0.2):
            pass
    proc.kill()  # SIGKILL: no cleanup ran, yet the OS released the lock
    proc.wait()
    assert lock_holder(run_dir) is None
    with RunLock(run_dir) as lock:
        assert lock_path(run_dir).read_text() == f"{os.getpid()}\n" and lock.run_dir == run_dir
        with pytest.raises(RunError, match="in use"), RunLock(run_dir, wait=0.0):  # not re-entrant
            pass
    assert lock_holder(run_dir) is None  # released on exit


def test_the_lock_file_sits_beside_the_run_directory_and_one_path_has_one_lock(tmp_path, monkeypatch):
    tmp_path = tmp_path.resolve()
    assert lock_path(tmp_path / "runs" / "seed3") == tmp_path / "runs" / ".seed3.lock"
    assert lock_path(tmp_path / "runs" / ".." / "runs" / "seed3") == tmp_path / "runs" / ".seed3.lock"
    (tmp_path / "runs" / "seed3").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "runs" / "seed3")
    assert lock_path(".") == tmp_path / "runs" / ".seed3.lock"  # resume=. from inside the run directory
    assert lock_holder(tmp_path / "never") is None and not lock_path(tmp_path / "never").exists()  # creates nothing


def test_the_probe_neither_writes_nor_blocks_the_holder(held):
    run_dir, proc = held
    before = lock_path(run_dir).read_text()
    assert lock_holder(run_dir) == str(proc.pid) and lock_path(run_dir).read_text() == before


def test_run_recipe_refuses_a_run_directory_another_process_holds(held):
    run_dir, proc = held
    cfg = {"name": "x", "out_dir": str(run_dir.parent.parent), "seed": 0, "max_iterations": 1, "progress": False,
           "plots": False, "resume": "auto", "mainland": {"population_size": 6, "num_elites": 2}}
    with pytest.raises(RunError, match=rf"in use by another process \(pid {proc.pid}\)"):
        run_recipe("ccea", cfg)
    assert not run_dir.exists()  # nothing written
    proc.kill()
    proc.wait()
    assert run_recipe("ccea", cfg) == run_dir  # free again: the run goes


def test_compare_skips_a_run_another_process_holds_and_runs_the_others(tmp_path, capsys):
    from daim_torchrl.compare import compare

    root = tmp_path / "c" / "runs" / "ccea" / "cim_c3"
    busy = root / "seed0"
    busy.mkdir(parents=True)
    (busy / "log.txt").write_text("a run in progress, no checkpoint yet\n")  # would be moved aside if not held
    ready = tmp_path / "ready"
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(busy), str(ready)])
    try:
        while not ready.exists():
            assert proc.poll() is None
            time.sleep(0.05)
        argv = [f"out_dir={tmp_path}", "name=c", "methods=ccea", "problems=cim_c3", "seeds=0,1", "frames=600",
                "jobs=1", "common=mainland.population_size=6,mainland.num_elites=2,plots=false,logger=none"]
        assert compare(argv, progress=False) == 1
    finally:
        proc.kill()
        proc.wait()
    err = capsys.readouterr().err
    assert f"ccea cim_c3 seed0: skipped, another process (pid {proc.pid}) is running it" in err
    assert (busy / "log.txt").read_text().startswith("a run in progress") and not list(root.glob("seed0.failed*"))
    assert (root / "seed1" / "checkpoint.pt").is_file()
    assert f"skipped: another process (pid {proc.pid}) is running it" in (tmp_path / "c" / "table.md").read_text()


def test_a_run_process_that_finds_its_directory_taken_is_reported_busy_not_crashed(tmp_path, monkeypatch, capsys):
    """The parent's check passed (patched out here: another compare's run took the path between the check and
    the run process's own lock); the run process exits BUSY_EXIT and compare reports it skipped."""
    import contextlib

    from daim_torchrl.compare import compare, running

    out = tmp_path
    busy = out / "c" / "runs" / "ccea" / "cim_c3" / "seed0"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(busy), str(out / "ready2")])
    try:
        while not (out / "ready2").exists():
            assert holder.poll() is None
            time.sleep(0.05)
        monkeypatch.setattr(running, "RunLock", lambda *a, **k: contextlib.nullcontext())
        argv = [f"out_dir={out}", "name=c", "methods=ccea", "problems=cim_c3", "seeds=0", "frames=600", "jobs=1",
                "common=mainland.population_size=6,mainland.num_elites=2,plots=false,logger=none"]
        assert compare(argv, progress=False) == 1
    finally:
        holder.kill()
        holder.wait()
    err = capsys.readouterr().err
    assert "ccea cim_c3 seed0: skipped, another process took it first: error:" in err and "FAILED" not in err
    assert f"in use by another process (pid {holder.pid})" in err
