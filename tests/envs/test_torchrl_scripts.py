"""TorchRL's own multi-agent scripts (``examples/torchrl_multiagent/``, copied from pytorch/rl with ``VmasEnv``
replaced by ``make_env``) train on the mining env: two iterations each, in a subprocess.

The overrides shrink a run to two collector batches of 100 frames (2 teams x 50 steps) and two epochs of two
minibatches. The CSV runs have evaluation off (``eval.evaluation_episodes=0``: TorchRL's CSV logger writes
evaluation videos as mp4, which needs torchcodec); the W&B offline runs evaluate at both iterations and write
the rendered episode as a video.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "examples" / "torchrl_multiagent"
FRAMES_PER_BATCH = 100
#: script -> the loss terms it logs (``train/learner/<term>``).
LOSSES = {
    "maddpg_iddpg": ("loss_actor", "loss_value"),
    "mappo_ippo": ("loss_objective", "loss_critic"),
}
TINY = [
    "collector.n_iters=2",
    f"collector.frames_per_batch={FRAMES_PER_BATCH}",
    "train.num_epochs=2",
    "train.minibatch_size=50",
]


def _run(script: str, run_dir: Path, *overrides: str, env: dict | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(SCRIPTS / f"{script}.py"), *TINY, *overrides, f"hydra.run.dir={run_dir}"]
    environ = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=environ, cwd=run_dir.parent)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out


def _scalars(run_dir: Path, name: str) -> list[tuple[int, float]]:
    """Rows (step, value) of the CSV logger's ``scalars/<name>.csv`` under ``run_dir``."""
    (path,) = run_dir.glob(f"*/scalars/{name}.csv")
    rows = [line.split(",") for line in path.read_text().splitlines() if line]
    return [(int(step), float(value)) for step, value in rows]


@pytest.mark.parametrize("script", sorted(LOSSES))
def test_script_trains_two_iterations(script, tmp_path):
    """Exit 0, two training iterations logged, 100 then 200 frames, every logged loss finite, episodes ended
    (the scripts log the episode reward at done steps only, so a missing done would crash them)."""
    run_dir = tmp_path / "run"
    _run(script, run_dir, "logger.backend=csv", "eval.evaluation_episodes=0")
    assert _scalars(run_dir, "train_training_iteration") == [(0, 0.0), (1, 1.0)]
    assert _scalars(run_dir, "train_total_frames") == [(0, FRAMES_PER_BATCH), (1, 2 * FRAMES_PER_BATCH)]
    for term in LOSSES[script]:
        values = _scalars(run_dir, f"train_learner_{term}")
        assert [step for step, _ in values] == [0, 1], term
        assert all(math.isfinite(v) for _, v in values), (term, values)
    episode = _scalars(run_dir, "train_reward_episode_reward_mean")
    assert len(episode) == 2 and all(math.isfinite(v) and v >= 0 for _, v in episode)
    assert not list(run_dir.glob("*/scalars/eval_*.csv"))  # evaluation was off


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(LOSSES))
def test_script_evaluates_and_records_video_wandb_offline(script, tmp_path):
    """With evaluation on (one team, every iteration) under W&B offline: the scripts' render callback and
    video logging run on ``MiningEnv.render``; one eval video per iteration."""
    pytest.importorskip("wandb")
    pytest.importorskip("moviepy")
    run_dir = tmp_path / "run"
    env = {
        "WANDB_MODE": "offline",
        "WANDB_SILENT": "true",
    }  # the run lands in run_dir/wandb (the logger's dir)
    _run(
        script,
        run_dir,
        "logger.backend=wandb",
        "eval.evaluation_episodes=1",
        "eval.evaluation_interval=1",
        env=env,
    )
    found = tmp_path.glob("**/wandb/offline-run-*/files/media/videos/eval/*.mp4")
    videos = sorted(p.name.split("_")[1] for p in found)  # video_<step>_<hash>.mp4
    assert videos == ["0", "1"]
