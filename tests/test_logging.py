"""RunLogger: metrics.csv, the TorchRL loggers, exact resume per backend, W&B offline files read back."""

from __future__ import annotations

import csv
import importlib.util

import numpy as np
import pytest

from daim_torchrl.logging import FIXED_COLUMNS, RunLogger, _wandb_api_key_configured
from daim_torchrl.wandb_offline import _wandb_records, read_wandb_offline, read_wandb_offline_run

CONFIG = {"algorithm": {"env": {"coupling": 3, "name": "cim"}, "lr": 1e-3, "dims": (64, 64)}, "run": {"seed": 0}}


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def _log_rows(logger, rows):
    for i, metrics in rows:
        logger.log("generation" if i % 2 else "iteration", metrics, frames=10 * i, iteration=i, generation=i // 2)


def _metrics(i, shift=0.0):
    """Row i's metrics: "a" always, "b" from row 2 on, "late" only from row 4 on (after the checkpoint at 3)."""
    out = {"a": i + shift}
    if i >= 2:
        out["b"] = 0.1 * i + shift
    if i >= 4:
        out["late"] = -i - shift
    return out


def _png(path, color):
    from PIL import Image

    Image.fromarray(np.full((12, 16, 3), color, np.uint8)).save(path)
    return path


VIDEO = np.stack([np.full((8, 8, 3), 40 * t, np.uint8) for t in range(4)])


def test_metrics_csv_header_rows_and_new_column(tmp_path):
    logger = RunLogger("none", tmp_path, exp_name="x", config=CONFIG, seed=7)
    logger.log("iteration", {"m/z": 1.5, "m/a": 0.1}, frames=10, iteration=1, generation=0)
    # flushed after every row: readable before close
    assert _rows(logger.metrics_csv) == [[*FIXED_COLUMNS, "m/a", "m/z"], ["iteration", "10", "7", "1", "0", "0.1", "1.5"]]
    logger.log("generation", {"m/a": 0.2, "island/0/loss": -3.0}, frames=20, iteration=1, generation=1)
    logger.log("iteration", {"m/z": float("nan")}, frames=30, iteration=2, generation=1)
    logger.log_images([_png(tmp_path / "p.png", 9)], frames=30)  # "none": nothing, no error
    logger.log_video("v", VIDEO, frames=30)
    logger.log_artifact(tmp_path / "p.png", name="p")
    logger.close()
    assert logger.metrics_csv == tmp_path / "metrics.csv"
    assert _rows(logger.metrics_csv) == [
        [*FIXED_COLUMNS, "island/0/loss", "m/a", "m/z"],  # rewritten with the new column, sorted
        ["iteration", "10", "7", "1", "0", "", "0.1", "1.5"],
        ["generation", "20", "7", "1", "1", "-3.0", "0.2", ""],
        ["iteration", "30", "7", "2", "1", "", "", "nan"],
    ]
    assert logger.state_dict()["metrics_rows"] == 3
    assert not list(tmp_path.glob("x*"))  # "none" writes no TorchRL files


def test_log_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="logger must be one of"):
        RunLogger("mlflow", tmp_path, exp_name="x", config={}, seed=0)
    with pytest.raises(ValueError, match="unknown keys"):
        RunLogger("wandb", tmp_path, exp_name="x", config={}, seed=0, wandb={"projekt": "p"})
    logger = RunLogger("none", tmp_path, exp_name="x", config={}, seed=0)
    with pytest.raises(ValueError, match="kind must be one of"):
        logger.log("epoch", {"a": 1.0}, frames=0, iteration=0, generation=0)
    with pytest.raises(ValueError, match="fixed columns"):
        logger.log("iteration", {"frames": 1.0}, frames=0, iteration=0, generation=0)
    logger.close()


def test_csv_resume_truncates_to_the_state(tmp_path):
    first = RunLogger("csv", tmp_path, exp_name="exp", config=CONFIG, seed=1)
    _log_rows(first, [(i, _metrics(i)) for i in range(3)])
    state = first.state_dict()
    _log_rows(first, [(i, _metrics(i)) for i in range(3, 5)])  # written after the checkpoint: lost on resume
    first.close()  # (a SIGKILL would leave the same files: every row is flushed)
    assert len(_rows(tmp_path / "metrics.csv")) == 1 + 5
    assert state["csv_lines"] == {"a": 3, "b": 1}

    second = RunLogger("csv", tmp_path, exp_name="exp", config=CONFIG, seed=1, state=state)
    _log_rows(second, [(i, _metrics(i, shift=100.0)) for i in range(3, 5)])
    second.close()

    (tmp_path / "ref").mkdir()
    expected = RunLogger("none", tmp_path / "ref", exp_name="exp", config=CONFIG, seed=1)
    _log_rows(expected, [(i, _metrics(i)) for i in range(3)] + [(i, _metrics(i, shift=100.0)) for i in range(3, 5)])
    expected.close()
    # metrics.csv: the first 3 rows, then the 2 new ones, row for row, as an uninterrupted run writes it
    assert _rows(tmp_path / "metrics.csv") == _rows(tmp_path / "ref" / "metrics.csv")
    assert [r[FIXED_COLUMNS.index("frames")] for r in _rows(tmp_path / "metrics.csv")[1:]] == ["0", "10", "20", "30", "40"]
    scalars = tmp_path / "exp" / "scalars"
    assert _rows(scalars / "a.csv") == [["0", "0.0"], ["10", "1.0"], ["20", "2.0"], ["30", "103.0"], ["40", "104.0"]]
    assert _rows(scalars / "b.csv") == [["20", "0.2"], ["30", "100.3"], ["40", "100.4"]]
    assert _rows(scalars / "late.csv") == [["40", "-104.0"]]  # the lost row's line is gone
    (hparams,) = (tmp_path / "exp" / "texts").iterdir()  # written once, not again on resume
    assert "algorithm.lr: 0.001" in hparams.read_text()


def test_tensorboard_resume_purges_and_steps_appear_once(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    first = RunLogger("tensorboard", tmp_path, exp_name="exp", config=CONFIG, seed=0)
    _log_rows(first, [(i, _metrics(i)) for i in range(3)])
    state = first.state_dict()
    assert state["tb_step"] == 21
    _log_rows(first, [(i, _metrics(i)) for i in range(3, 5)])
    first.close()
    second = RunLogger("tensorboard", tmp_path, exp_name="exp", config=CONFIG, seed=0, state=state)
    _log_rows(second, [(i, _metrics(i, shift=100.0)) for i in range(3, 5)])
    second.close()
    assert len(_rows(tmp_path / "metrics.csv")) == 1 + 5

    acc = EventAccumulator(str(tmp_path / "exp"), purge_orphaned_data=True)
    acc.Reload()
    a = acc.Scalars("a")
    assert [e.step for e in a] == [0, 10, 20, 30, 40]  # each step once: the pre-resume 30 and 40 are purged
    assert [e.value for e in a] == pytest.approx([0, 1, 2, 103, 104])
    assert [e.step for e in acc.Scalars("b")] == [20, 30, 40]
    assert [(e.step, e.value) for e in acc.Scalars("late")] == [(40, -104.0)]


def test_tensorboard_resume_in_the_same_second_as_a_later_sorting_file_still_purges(tmp_path):
    """The interrupted run's events file is renamed to this second and a host that sorts last: a resumed writer
    created in the same second would be read before it (TensorBoard reads files in name order) and its purge
    would miss the orphaned steps; the resumed logger waits for the next second instead."""
    import time

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    first = RunLogger("tensorboard", tmp_path, exp_name="exp", config=CONFIG, seed=0)
    _log_rows(first, [(i, _metrics(i)) for i in range(3)])
    state = first.state_dict()
    _log_rows(first, [(i, _metrics(i)) for i in range(3, 5)])
    first.close()
    (events,) = (tmp_path / "exp").glob("events.out.tfevents.*")
    now = int(time.time())
    events.rename(events.with_name(f"events.out.tfevents.{now:010d}.zzzz.99999999.0"))
    second = RunLogger("tensorboard", tmp_path, exp_name="exp", config=CONFIG, seed=0, state=state)
    _log_rows(second, [(i, _metrics(i, shift=100.0)) for i in range(3, 5)])
    second.close()
    acc = EventAccumulator(str(tmp_path / "exp"), purge_orphaned_data=True)
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("a")] == pytest.approx([(0, 0), (10, 1), (20, 2), (30, 103),
                                                                          (40, 104)])
    names = sorted(f.name for f in (tmp_path / "exp").glob("events.out.tfevents.*"))
    assert names[0].endswith(".zzzz.99999999.0") and int(names[1].split(".")[3]) > now


def test_wait_past_event_files_waits_until_the_clock_passes_the_newest_name(tmp_path):
    from daim_torchrl.logging import wait_past_event_files

    for name in ("events.out.tfevents.0000000100.h.1.0", "events.out.tfevents.0000000102.h.2.0", "other.txt"):
        (tmp_path / name).touch()
    ticks = iter([101.0, 101.0, 102.0, 102.9, 103.0, 999.0])  # the first read: is the newest file from the future?
    clock_reads, sleeps = [], []

    def clock():
        clock_reads.append(next(ticks))
        return clock_reads[-1]

    wait_past_event_files(tmp_path, clock=clock, sleep=sleeps.append)
    assert clock_reads == [101.0, 101.0, 102.0, 102.9, 103.0] and len(sleeps) == 3
    wait_past_event_files(tmp_path / "missing", clock=lambda: 0.0, sleep=sleeps.append)  # no files: no wait
    assert len(sleeps) == 3
    with pytest.warns(UserWarning, match="stamped 52 s ahead of this clock"):
        wait_past_event_files(tmp_path, clock=lambda: 50.0, sleep=sleeps.append)  # a file from the future
    assert len(sleeps) == 3


def test_tensorboard_image_and_video(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logger = RunLogger("tensorboard", tmp_path, exp_name="exp", config=CONFIG, seed=0)
    logger.log("iteration", {"a": 1.0}, frames=5, iteration=0, generation=0)
    logger.log_images([_png(tmp_path / "fitness.png", 200)], frames=5)
    has_editor = importlib.util.find_spec("moviepy") is not None and importlib.util.find_spec("moviepy.editor") is not None
    if has_editor:
        logger.log_video("eval/best_team", VIDEO, frames=5, fps=4)
    logger.close()
    acc = EventAccumulator(str(tmp_path / "exp"), size_guidance={"images": 0})
    acc.Reload()
    images = acc.Tags()["images"]
    assert "plots/fitness" in images
    (img,) = acc.Images("plots/fitness")
    assert (img.step, img.width, img.height) == (5, 16, 12)
    if not has_editor:
        pytest.skip("moviepy.editor (moviepy<2) not installed: TensorBoard video not tested")
    (video,) = acc.Images("eval/best_team")  # add_video writes an animated GIF as an image summary
    assert video.step == 5 and video.encoded_image_string[:3] == b"GIF"


@pytest.fixture
def wandb_env(monkeypatch, tmp_path):
    """Fast, silent, no-account W&B: no system stats / machine info / git, no console capture."""
    pytest.importorskip("wandb")
    for name in ("WANDB_MODE", "WANDB_API_KEY", "WANDB_IDENTITY_TOKEN_FILE", "WANDB_BASE_URL", "NETRC"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    for name, value in {
        "WANDB_SILENT": "true",
        "WANDB_CONSOLE": "off",
        "WANDB_DISABLE_GIT": "true",
        "WANDB_DISABLE_CODE": "true",
        "WANDB_X_DISABLE_STATS": "true",
        "WANDB_X_DISABLE_MACHINE_INFO": "true",
        "WANDB_X_DISABLE_META": "true",
        "WANDB_CONFIG_DIR": str(tmp_path / "wandb-config"),
        "WANDB_CACHE_DIR": str(tmp_path / "wandb-cache"),
        "WANDB_DATA_DIR": str(tmp_path / "wandb-data"),
    }.items():
        monkeypatch.setenv(name, value)


def test_wandb_offline_one_axis_resume_media_artifact(tmp_path, wandb_env, capsys, monkeypatch):
    import daim_torchrl.logging as run_logging

    monkeypatch.setattr(run_logging, "_said_offline", False)  # the notice is once per process
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    settings = {"name": "daim_cim-seed0", "group": "daim-cim-c3", "tags": ["daim", "cim"], "job_type": "train", "entity": None}
    assert not _wandb_api_key_configured()
    # no WANDB_MODE, no key, no mode: offline by default, said once
    first = RunLogger("wandb", run_dir, exp_name="daim_cim", config=CONFIG, seed=0, wandb=settings)
    _log_rows(first, [(i, _metrics(i)) for i in range(3)])
    state = first.state_dict()
    first.close()
    assert "logging offline" in capsys.readouterr().out
    assert state["wandb_step"] == 3 and state["wandb_id"]

    config, history = read_wandb_offline(run_dir)
    assert config == {"algorithm": {"env": {"coupling": 3, "name": "cim"}, "lr": 1e-3, "dims": [64, 64]}, "run": {"seed": 0}}
    assert [h["_step"] for h in history] == [0, 1, 2]  # one history row per log call
    assert [h["frames"] for h in history] == [0, 10, 20]
    assert [h["iteration"] for h in history] == [0, 1, 2] and "kind" not in history[0]
    assert not any(k.endswith("step") and k != "_step" for h in history for k in h)  # no per-scalar */step axes
    run = read_wandb_offline_run(run_dir)
    assert (run.name, run.group, run.tags, run.job_type, run.project) == (
        "daim_cim-seed0", "daim-cim-c3", ["daim", "cim"], "train", "daim-torchrl"
    )

    # a run killed after its checkpoint at row 3: rows 3 and 4 reach W&B, then resume from the state at 3
    killed = RunLogger("wandb", run_dir, exp_name="daim_cim", config=CONFIG, seed=0, wandb={**settings, "mode": "offline"}, state=state)
    _log_rows(killed, [(i, _metrics(i)) for i in range(3, 5)])
    killed.close()
    resumed = RunLogger("wandb", run_dir, exp_name="daim_cim", config=CONFIG, seed=0, wandb={**settings, "mode": "offline"}, state=state)
    _log_rows(resumed, [(i, _metrics(i, shift=100.0)) for i in range(3, 5)])
    resumed.log_images([_png(run_dir / "fitness.png", 90), _png(run_dir / "mu.png", 30)], frames=40)
    resumed.log_video("eval/best_team", VIDEO, frames=40, fps=4)
    (run_dir / "checkpoint.pt").write_bytes(b"weights")
    resumed.log_artifact(run_dir / "checkpoint.pt", name="checkpoint-daim_cim-seed0")
    resumed.close()

    run = read_wandb_offline_run(run_dir)
    assert len(run.files) == 3
    per_file = []
    for path in run.files:
        records = list(_wandb_records(path))
        assert {r.run.run_id for r in records if r.WhichOneof("record_type") == "run"} == {state["wandb_id"]}
        per_file.append([r.history.step.num for r in records if r.HasField("history")])
    assert per_file == [[0, 1, 2], [3, 4], [3, 4, 5, 6]]  # the resumed run continues at 3, never restarts at 0
    assert run.run_id == state["wandb_id"]
    metric_rows = [h for h in run.history if "a" in h]
    assert [h["_step"] for h in run.history] == [0, 1, 2, 3, 4, 5, 6]
    # W&B keeps the first copy of a step; the copies are equal in a real (exact) resume, here they differ to show which
    assert [h["a"] for h in metric_rows] == [0, 1, 2, 3, 4]
    assert sorted(run.images) == ["plots/fitness", "plots/mu"] and run.videos == ["eval/best_team"]
    assert run.history[5]["frames"] == 40 and run.history[5]["plots/fitness"]["_type"] == "image-file"
    assert run.artifacts == [("checkpoint-daim_cim-seed0", "checkpoint")]
    assert "env" not in run.config and "packages" not in str(run.config)


def test_sigkill_loses_no_written_row(tmp_path):
    import subprocess
    import sys

    script = (
        "import os, signal, sys\n"
        "from pathlib import Path\n"
        "from daim_torchrl.logging import RunLogger\n"
        "logger = RunLogger('csv', Path(sys.argv[1]), exp_name='exp', config={}, seed=0)\n"
        "for i in range(3):\n"
        "    logger.log('iteration', {'a': float(i), f'new{i}': 1.0}, frames=i, iteration=i, generation=0)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, timeout=120)
    assert proc.returncode == -9, proc.stderr.decode()
    rows = _rows(tmp_path / "metrics.csv")
    assert rows[0] == [*FIXED_COLUMNS, "a", "new0", "new1", "new2"] and len(rows) == 1 + 3
    assert len(_rows(tmp_path / "exp" / "scalars" / "a.csv")) == 3


def test_run_dir_is_created_and_a_file_in_its_place_is_refused(tmp_path):
    logger = RunLogger("csv", tmp_path / "a" / "b", exp_name="exp", config=CONFIG, seed=0)
    logger.log("generation", {"x": 1.0}, frames=1, iteration=0, generation=1)
    logger.close()
    assert (tmp_path / "a" / "b" / "metrics.csv").is_file()
    (tmp_path / "f").write_text("")
    with pytest.raises(ValueError, match=r"run_dir .*f is a file, not a directory"):
        RunLogger("csv", tmp_path / "f", exp_name="exp", config=CONFIG, seed=0)
