"""The experiment shell: run directories, budgets at generation boundaries, checkpoints by time and on signals,
and logs that continue exactly after an interrupted run is resumed."""

from __future__ import annotations

import csv
import errno
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from daim_torchrl.algorithms import DAIM, load_checkpoint, run, save_checkpoint
from daim_torchrl.recipe import parse, run_recipe
from daim_torchrl.rundir import RunError

ROOT = Path(__file__).resolve().parents[2]

#: Generations of the tiny DA-IM: 6 teams x 50 steps = 300 frames each.
GEN_FRAMES = 300


def tiny(**run) -> dict:
    island = {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
              "product_episodes": 1}
    algorithm = {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 3, "island": island,
                 "eav_states": 16, "replay": {"capacity": 2000, "episode_capacity": 64}}
    return {"name": "t", **algorithm, "progress": False, "plots": False, "threads": 1, **run}


def rows(path: Path) -> list[dict]:
    """metrics.csv rows without the wall-clock columns (time/...)."""
    with path.open(newline="") as fh:
        return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in csv.DictReader(fh)]


def scalar_files(run_dir: Path) -> dict[str, list[str]]:
    """Every TorchRL CSV scalar file of a run (no time/ ones), as its lines."""
    base = run_dir / "t" / "scalars"
    return {p.relative_to(base).as_posix(): p.read_text().splitlines() for p in sorted(base.rglob("*.csv"))
            if not p.relative_to(base).as_posix().startswith("time/")}


def test_seeds_get_their_own_directories_and_a_second_run_is_refused(tmp_path):
    a = run_recipe("ccea", {"name": "x", "out_dir": str(tmp_path), "max_iterations": 2, "progress": False, "plots": False,
                            "mainland": {"population_size": 6, "num_elites": 2}, "seed": 0})
    b = run_recipe("ccea", {"name": "x", "out_dir": str(tmp_path), "max_iterations": 2, "progress": False, "plots": False,
                            "mainland": {"population_size": 6, "num_elites": 2}, "seed": 1})
    assert (a, b) == (tmp_path / "x" / "seed0", tmp_path / "x" / "seed1")
    assert {r["seed"] for r in rows(a / "metrics.csv")} == {"0"} and {r["seed"] for r in rows(b / "metrics.csv")} == {"1"}
    before = {p: p.read_bytes() for p in a.rglob("*") if p.is_file()}
    with pytest.raises(RunError, match=r"already holds a run .* resume="):
        run_recipe("ccea", {"name": "x", "out_dir": str(tmp_path), "max_iterations": 3, "progress": False,
                            "mainland": {"population_size": 6, "num_elites": 2}, "seed": 0})
    assert {p: p.read_bytes() for p in a.rglob("*") if p.is_file()} == before  # nothing of the old run touched


def test_resume_auto_continues_or_starts(tmp_path):
    cfg = {"name": "x", "out_dir": str(tmp_path), "progress": False, "plots": False, "resume": "auto",
           "mainland": {"population_size": 6, "num_elites": 2}}
    run_dir = run_recipe("ccea", {**cfg, "max_iterations": 2})  # nothing there: a new run
    run_recipe("ccea", {**cfg, "max_iterations": 4})  # a checkpoint there: continued
    assert [r["iteration"] for r in rows(run_dir / "metrics.csv") if r["kind"] != "eval"] == ["1", "2", "3", "4"]


def test_resume_refuses_another_recipe_or_problem(tmp_path):
    run_dir = run_recipe("ccea", {"name": "x", "out_dir": str(tmp_path), "max_iterations": 1, "progress": False,
                                  "plots": False, "mainland": {"population_size": 6, "num_elites": 2}})
    with pytest.raises(RunError, match="is a 'ccea' run, not 'daim'"):
        run_recipe("daim", tiny(resume=str(run_dir), max_iterations=2))
    with pytest.raises(RunError, match="ran 'common_interest_mining', not 'cooperative_mining'"):
        run_recipe("ccea", {"name": "x", "out_dir": str(tmp_path), "max_iterations": 2, "resume": str(run_dir),
                            "env": {"name": "cooperative_mining"}, "mainland": {"population_size": 6, "num_elites": 2}})
    with pytest.raises(RunError, match=r"holds no checkpoint\.pt"):
        run_recipe("ccea", {"resume": str(tmp_path)})


def test_read_only_out_dir_is_one_clear_error(tmp_path):
    if os.geteuid() == 0:
        target = Path("/proc/daim-torchrl-test")  # root writes through chmod; /proc refuses everyone
    else:
        target = tmp_path / "ro"
        target.mkdir()
        target.chmod(0o500)
    with pytest.raises(RunError, match=r"^out_dir: cannot write to"):
        run_recipe("ccea", {"out_dir": str(target), "max_iterations": 1, "progress": False})


def test_a_failed_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    """A full disk during a checkpoint write: the run goes on, the previous checkpoint stays loadable, no temp
    file is left, and log.txt says so."""
    import daim_torchrl.algorithms.base as base

    real_save, calls = torch.save, []

    def full_disk(obj, fh, *a, **k):
        calls.append(1)
        if len(calls) >= 2:  # the first checkpoint works; every later one meets a full disk
            fh.write(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")
        real_save(obj, fh, *a, **k)

    monkeypatch.setattr(base.torch, "save", full_disk)
    run_dir = run_recipe("ccea", {"name": "x", "out_dir": str(tmp_path), "max_iterations": 3, "checkpoint_every": 1,
                                  "progress": False, "plots": False, "mainland": {"population_size": 6, "num_elites": 2}})
    assert len(calls) == 4  # iterations 1, 2, 3 and the end
    payload = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert payload["iteration"] == 1
    assert not [p for p in run_dir.iterdir() if ".tmp-" in p.name]
    assert "No space left on device" in (run_dir / "log.txt").read_text()


def test_max_frames_stops_at_a_generation_boundary_and_resume_finishes_the_iteration(tmp_path):
    # iteration 1 ends past 3 generations plus the islands' frames; 2 generations into iteration 2 is past the budget
    first = DAIM(parse("daim", tiny())[1])
    first.step()
    budget = first.frames + GEN_FRAMES + 1
    cut = run_recipe("daim", tiny(out_dir=str(tmp_path / "cut"), max_frames=budget))
    log = (cut / "log.txt").read_text()
    assert "reached inside an iteration" in log
    payload = torch.load(cut / "checkpoint.pt", weights_only=False)
    assert budget <= payload["frames"] < budget + GEN_FRAMES
    assert payload["state"]["cut_iteration"]["generations_done"] == 2
    run_recipe("daim", tiny(out_dir=str(tmp_path / "cut"), max_iterations=3, max_frames=None, resume=str(cut)))
    whole = run_recipe("daim", tiny(out_dir=str(tmp_path / "whole"), max_iterations=3, max_frames=None))
    assert rows(cut / "metrics.csv") == rows(whole / "metrics.csv")


def test_stop_phi_stops_at_the_generation_boundary_where_best_phi_reaches_it():
    algo = DAIM(parse("daim", tiny())[1])
    algo.on_generation(lambda a, m: setattr(a, "best_phi", 0.5 if a.generation < 4 else 1.0 - 1e-7))  # float32 phi
    result = run(algo, max_iterations=3, progress=False, stop_phi=1.0)
    assert result.reason == "stop_phi" and algo.generation == 4 and algo.iteration == 1 and algo.mid_iteration
    lower = DAIM(parse("daim", tiny())[1])
    lower.on_generation(lambda a, m: setattr(a, "best_phi", 0.5))
    assert run(lower, max_iterations=2, progress=False, stop_phi=0.6).reason == "max_iterations"
    assert lower.generation == 6


def test_checkpoints_by_wall_time_at_every_generation_boundary():
    algo = DAIM(parse("daim", tiny())[1])
    written = []
    run(algo, max_iterations=2, progress=False, on_checkpoint=lambda: written.append((algo.iteration, algo.generation)),
        checkpoint_every=0, checkpoint_seconds=1e-9)
    # every generation boundary (3 per iteration) and every iteration end take one; then the final one
    assert written == [(0, 1), (0, 2), (0, 3), (1, 3), (1, 4), (1, 5), (1, 6), (2, 6), (2, 6)]


def test_progress_bar_keeps_its_percentage_when_the_budget_is_overshot(capsys):
    algo = DAIM(parse("daim", tiny())[1])
    run(algo, max_frames=GEN_FRAMES + 1, progress=True)  # the second generation ends 299 frames past the budget
    err = capsys.readouterr().err
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    assert "100%" in last and f"{GEN_FRAMES + 1}/{GEN_FRAMES + 1}" in last and "frames=600" in last, last


CHILD = textwrap.dedent('''
    import os, signal, sys
    from daim_torchrl.algorithms import base
    from daim_torchrl.recipe import RunInterrupted, run_recipe
    sig, at = int(sys.argv[1]), int(sys.argv[2])
    init = base.Algorithm.__init__

    def patched(self):
        init(self)
        self.generation_hooks.append(lambda a, m: os.kill(os.getpid(), sig) if a.generation == at else None)

    base.Algorithm.__init__ = patched
    cfg = eval(sys.argv[3])
    try:
        run_recipe("daim", cfg)
    except RunInterrupted as err:  # what daim_torchrl.launch does for the recipe scripts
        print(err, file=sys.stderr)
        sys.exit(err.exit_code)
''')


def run_child(cfg: dict, sig: int, at: int) -> subprocess.CompletedProcess:
    """Run ``cfg`` in a subprocess that sends itself ``sig`` after generation ``at``."""
    env = {**os.environ, "MPLBACKEND": "Agg", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    return subprocess.run([sys.executable, "-c", CHILD, str(sig), str(at), repr(cfg)], capture_output=True, text=True,
                          env=env, timeout=600, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


@pytest.mark.slow
@pytest.mark.parametrize("sig,at", [(signal.SIGINT, 2), (signal.SIGTERM, 4), (signal.SIGKILL, 5), (signal.SIGKILL, 7)])
def test_interrupted_and_resumed_logs_equal_the_uninterrupted_run(tmp_path, sig, at):
    """Interrupt after generation ``at`` (SIGINT / SIGTERM: inside iteration 1 or 2; SIGKILL: after the
    iteration-1 checkpoint, so rows after it were written), resume, and compare every log file row for row."""
    whole = run_recipe("daim", tiny(out_dir=str(tmp_path / "whole"), max_iterations=3, checkpoint_every=1))
    cut_cfg = tiny(out_dir=str(tmp_path / "cut"), max_iterations=3, checkpoint_every=1, checkpoint_seconds=None)
    proc = run_child(cut_cfg, sig, at)
    cut = tmp_path / "cut" / "t" / "seed0"
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
        assert len(rows(cut / "metrics.csv")) > 4  # iteration 1's rows (3 generations + 1) and some after
    else:
        assert proc.returncode == 128 + sig, proc.stderr[-2000:]
        assert "checkpoint written" in proc.stderr and f"resume={cut}" in proc.stderr
        payload = torch.load(cut / "checkpoint.pt", weights_only=False)
        assert payload["state"]["mainland"]["generation"] == at  # the last completed generation
    run_recipe("daim", {**cut_cfg, "resume": str(cut)})
    assert rows(cut / "metrics.csv") == rows(whole / "metrics.csv")
    assert scalar_files(cut) == scalar_files(whole)


@pytest.mark.slow
def test_tensorboard_and_wandb_logs_continue_after_sigkill(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")  # CI disables W&B; this test reads its offline files
    monkeypatch.setenv("WANDB_SILENT", "true")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from daim_torchrl.wandb_offline import read_wandb_offline

    def tb_scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
        acc = EventAccumulator(str(run_dir / "t"), purge_orphaned_data=True)
        acc.Reload()
        # by step: the resumed run's events file and the first one's are read in file order, not step order
        return {tag: sorted((e.step, e.value) for e in acc.Scalars(tag)) for tag in acc.Tags()["scalars"]
                if not tag.startswith("time/")}

    for logger in ("tensorboard", "wandb"):
        whole = run_recipe("daim", tiny(out_dir=str(tmp_path / logger / "whole"), max_iterations=3, logger=logger))
        cut_cfg = tiny(out_dir=str(tmp_path / logger / "cut"), max_iterations=3, logger=logger, checkpoint_every=1,
                       checkpoint_seconds=None)
        assert run_child(cut_cfg, signal.SIGKILL, 5).returncode == -signal.SIGKILL
        cut = tmp_path / logger / "cut" / "t" / "seed0"
        run_recipe("daim", {**cut_cfg, "resume": str(cut)})
        if logger == "tensorboard":
            assert tb_scalars(cut) == tb_scalars(whole)
        else:
            _, history_cut = read_wandb_offline(cut)
            _, history_whole = read_wandb_offline(whole)
            # W&B keeps the first row of each step: read the resumed run that way
            kept = {}
            for row in history_cut:
                kept.setdefault(row["_step"], row)
            steps = sorted(kept)
            assert steps == list(range(len(history_whole)))

            def plain(h):
                return {k: v for k, v in h.items() if not k.startswith(("time/", "_"))}

            assert [plain(kept[s]) for s in steps] == [plain(h) for h in history_whole]


def test_checkpoint_round_trip_inside_a_cut_iteration(tmp_path):
    cfg = parse("daim", tiny())[1]
    a = DAIM(cfg)
    run(a, max_frames=1, progress=False)  # stops after the first generation
    assert a.mid_iteration and a.generation == 1
    save_checkpoint(tmp_path / "c.pt", a)
    b = DAIM(cfg)
    load_checkpoint(tmp_path / "c.pt", b)
    ma, mb = a.step(), b.step()
    assert {k: v for k, v in ma.items() if not k.startswith("time/")} == {k: v for k, v in mb.items() if not k.startswith("time/")}


def test_a_larger_budget_continues_the_evaluation_schedule_of_the_uninterrupted_run(tmp_path):
    """A budget reached inside an iteration after an evaluation milestone: the run ends with an evaluation of its
    own (after its last checkpoint, so not kept by a continuation), and the continued run still evaluates at the
    iteration end where the uninterrupted run does (the schedule is in the checkpoint): every row equal."""
    cfg = tiny(resume="auto", eval_every=1700, eval_episodes=2, checkpoint_every=1)
    whole = run_recipe("daim", {**cfg, "out_dir": str(tmp_path / "whole"), "max_frames": 3300})
    cut = run_recipe("daim", {**cfg, "out_dir": str(tmp_path / "cut"), "max_frames": 1700})
    assert [r["frames"] for r in rows(cut / "metrics.csv") if r["kind"] == "eval"] == ["1800"]  # the end of its run
    run_recipe("daim", {**cfg, "out_dir": str(tmp_path / "cut"), "max_frames": 3300})
    evals = [r["frames"] for r in rows(whole / "metrics.csv") if r["kind"] == "eval"]
    assert evals[0] == "3000"  # the first iteration end past 1700
    assert rows(cut / "metrics.csv") == rows(whole / "metrics.csv")
