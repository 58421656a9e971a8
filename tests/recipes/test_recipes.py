"""Recipes end to end at tiny budgets: smoke runs in subprocesses, exact resume, crash safety, bad config."""

from __future__ import annotations

import csv
import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from daim_torchrl.algorithms import CCEA, CCEAConfig, load_checkpoint, save_checkpoint
from daim_torchrl.mainland import MainlandConfig
from daim_torchrl.recipe import run_recipe
from daim_torchrl.rundir import RunError

ROOT = Path(__file__).resolve().parents[2]

TINY_DAIM = [
    "mainland.population_size=6",
    "mainland.num_elites=2",
    "generations=1",
    "island.num_updates=2",
    "island.es_steps=1",
    "island.es.num_perturbations=2",
    "island.behavior.epochs=1",
    "island.product_episodes=1",
    "eav_states=16",
]
TINY_CCEA = ["mainland.population_size=6", "mainland.num_elites=2"]
TINY_MERL = ["mainland.population_size=4", "mainland.num_elites=2", "episodes_per_team=1", "learner_rollouts=2",
             "burn_in=64", "replay.batch_size=32", "grad_steps_per_frame=0.01"]
TINY_MRL = ["islands=2", "episodes_per_island=2", "species_per_class=2", "ppo.epochs=1"]
TINY_IM = ["mainland.population_size=6", "mainland.num_elites=2", "generations=1", "island_rollouts=2", "migrants=2",
           "ppo.epochs=1"]


def tiny_daim_dict(**run) -> dict:
    island = {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
              "product_episodes": 1}
    algorithm = {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 1, "island": island,
                 "eav_states": 16, "replay": {"capacity": 2000, "episode_capacity": 64}}
    return {"name": "resume", **algorithm, "progress": False, **run}


def run_script(recipe: str, out: Path, *overrides: str, env_extra: dict | None = None, check=True):
    env = {**os.environ, "WANDB_MODE": "offline", "MPLBACKEND": "Agg", **(env_extra or {})}
    cmd = [sys.executable, str(ROOT / "recipes" / f"{recipe}.py"), f"out_dir={out}", "progress=false",
           "threads=1", *overrides]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, cwd=out)
    if check:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


def read_scalar(path: Path) -> list[tuple[float, float]]:
    with path.open() as fh:
        return [(float(a), float(b)) for a, b in csv.reader(fh)]


@pytest.mark.parametrize(
    "recipe,logger",
    [("daim_cim", "csv"), ("daim_cm", "csv"), ("ccea_cim", "csv"), ("ccea_cm", "csv"), ("merl_cim", "csv"),
     ("merl_cm", "csv"), ("im_cim", "csv"), ("mrl_cim", "csv"),
     ("daim_cim", "tensorboard"), ("daim_cim", "wandb"), ("daim_cim", "none")],
)
def test_recipe_smoke(tmp_path, recipe, logger):
    tiny = {"daim": TINY_DAIM, "ccea": TINY_CCEA, "merl": TINY_MERL, "im": TINY_IM, "mrl": TINY_MRL}[recipe.split("_")[0]]
    run_script(recipe, tmp_path, *tiny, "max_iterations=2", f"logger={logger}", f"name={recipe}")
    run_dir = tmp_path / recipe / "seed0"
    for name in ("config.json", "checkpoint.pt", "fitness.png", "best_team.gif", "metrics.csv", "log.txt"):
        assert (run_dir / name).is_file(), name
    if recipe.startswith("daim"):
        for name in ("mu.png", "eav.png", "behavior_space.png"):
            assert (run_dir / name).is_file(), name
    if logger == "csv":
        scalars = run_dir / recipe / "scalars"
        best = read_scalar(scalars / "mainland" / "best_phi.csv")
        steps = [s for s, _ in best]
        assert len(steps) >= 2 and all(b > a for a, b in itertools.pairwise(steps)), steps
        assert all(0.0 <= v <= 1.0 for _, v in best)
        expected = {"mainland/best_phi", "mainland/mean_phi", "mainland/best_phi_so_far"}
        if recipe.startswith("merl"):
            expected |= {"learner/phi_mean", "learner/refiner/updates", "diag/migrant_rank"}
        if recipe.startswith("mrl"):
            expected |= {"mrl/best_island_mean_phi", "mrl/share/refiner/0"}
        if recipe.startswith("im"):
            expected |= {"island/phi_mean", "island/refiner/rd_mean", "diag/migration/refiner/from_island"}
        if recipe.startswith("daim"):
            expected |= {"alignment/mu/refiner", "alignment/entropy", "eval/eav/refiner", "time/mainland",
                         "mainland/best_phi_so_far"}
        found = {p.relative_to(scalars).with_suffix("").as_posix() for p in scalars.rglob("*.csv")}
        assert expected <= found, expected - found
    elif logger == "tensorboard":
        assert list(run_dir.rglob("events.out.tfevents.*"))
    elif logger == "wandb":
        assert list(run_dir.rglob("offline-run-*"))


def test_unknown_key_fails_before_any_work(tmp_path):
    proc = run_script("daim_cim", tmp_path, "bogus=1", check=False)
    assert proc.returncode != 0
    assert proc.returncode == 2 and "bogus" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr  # one line, no traceback
    assert not (tmp_path / "runs").exists() and not (tmp_path / "daim_cim").exists()


def test_out_of_range_value_names_the_key(tmp_path):
    proc = run_script("ccea_cim", tmp_path, "mainland.num_elites=500", check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: mainland.num_elites: must be an integer in [0, population_size=100], got 500"
    ]
    assert not (tmp_path / "ccea_cim").exists()


def test_resume_gives_the_metrics_of_the_uninterrupted_run(tmp_path):
    torch.manual_seed(0)
    full = run_recipe("daim", {**tiny_daim_dict(max_iterations=3, out_dir=str(tmp_path / "a"), plots=False)})
    run_recipe("daim", {**tiny_daim_dict(max_iterations=1, out_dir=str(tmp_path / "b"), plots=False)})
    resumed = run_recipe(
        "daim", tiny_daim_dict(max_iterations=3, out_dir=str(tmp_path / "b"), plots=False, resume=str(tmp_path / "b" / "resume" / "seed0"))
    )
    rows_a, rows_b = read_rows(full / "metrics.csv"), read_rows(resumed / "metrics.csv")
    assert len(rows_a) == len(rows_b) > 3
    assert rows_a == rows_b
    # the CSV of the resumed run continues the same files, with rising steps
    steps = [s for s, _ in read_scalar(resumed / "resume" / "scalars" / "mainland" / "best_phi_so_far.csv")]
    assert all(b > a for a, b in itertools.pairwise(steps))


def read_rows(path: Path) -> list[dict]:
    """metrics.csv rows without the wall-clock columns (time/...), which no two runs share."""
    with path.open(newline="") as fh:
        return [{k: v for k, v in row.items() if not k.startswith("time/")} for row in csv.DictReader(fh)]


def test_resume_with_a_different_config_is_refused(tmp_path):
    run_recipe("daim", tiny_daim_dict(max_iterations=1, out_dir=str(tmp_path), plots=False))
    changed = tiny_daim_dict(max_iterations=2, out_dir=str(tmp_path), plots=False, resume=str(tmp_path / "resume" / "seed0"))
    changed["generations"] = 2
    with pytest.raises(RunError, match=r"config differs from the saved run's at generations \(saved 1, now 2\)"):
        run_recipe("daim", changed)


def test_a_field_added_after_the_run_resumes_at_its_default_only(tmp_path):
    """A config.json written before a field existed (here: ``island_batching`` taken out of it) resumes when the
    field is at its default, and is refused, naming it, when it is not."""
    import json

    run_recipe("daim", tiny_daim_dict(max_iterations=1, out_dir=str(tmp_path), plots=False))
    run_dir = tmp_path / "resume" / "seed0"
    saved = json.loads((run_dir / "config.json").read_text())
    del saved["config"]["island_batching"]
    (run_dir / "config.json").write_text(json.dumps(saved))
    changed = tiny_daim_dict(max_iterations=1, out_dir=str(tmp_path), plots=False, resume=str(run_dir))
    changed.update(island_batching=True)
    with pytest.raises(RunError, match=r"island_batching \(saved None, now True\)"):
        run_recipe("daim", changed)
    run_recipe("daim", tiny_daim_dict(max_iterations=2, out_dir=str(tmp_path), plots=False, resume=str(run_dir)))
    assert "finished (max_iterations) at iteration 2" in (run_dir / "log.txt").read_text()


def _small_ccea() -> CCEA:
    return CCEA(CCEAConfig(mainland=MainlandConfig(population_size=4, num_elites=1)))


def test_corrupt_checkpoint_is_a_clear_error(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt"):
        load_checkpoint(path, _small_ccea())
    save_checkpoint(path, _small_ccea())

    class Other(CCEA):
        kind = "other"

    with pytest.raises(ValueError, match="algorithm 'ccea', not 'other'"):
        load_checkpoint(path, Other(CCEAConfig(mainland=MainlandConfig(population_size=4, num_elites=1))))
    before = path.read_bytes()
    with pytest.raises(ValueError):
        load_checkpoint(path, Other(CCEAConfig(mainland=MainlandConfig(population_size=4, num_elites=1))))
    assert path.read_bytes() == before  # a refused load leaves the checkpoint intact


KILL_SCRIPT = """
import sys, time, torch
from pathlib import Path
from daim_torchrl.algorithms import CCEA, CCEAConfig, save_checkpoint
from daim_torchrl.mainland import MainlandConfig
algo = CCEA(CCEAConfig(mainland=MainlandConfig(population_size=4, num_elites=1)))
path = Path(sys.argv[1])
save_checkpoint(path, algo)                      # checkpoint 1: iteration 0
algo.step()
real_save = torch.save
def slow_save(obj, fh, *a, **k):
    fh.write(b"partial bytes of checkpoint 2")
    fh.flush()
    Path(sys.argv[2]).write_text("writing")     # tell the parent we are mid-write
    time.sleep(60)
torch.save = slow_save
save_checkpoint(path, algo)
"""


def test_sigkill_during_checkpoint_write_keeps_the_previous_one(tmp_path):
    path, marker = tmp_path / "checkpoint.pt", tmp_path / "marker"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(path), str(marker)])
    try:
        deadline = time.time() + 120
        while not marker.exists():
            assert proc.poll() is None and time.time() < deadline, "writer did not reach the checkpoint write"
            time.sleep(0.1)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    algo = _small_ccea()
    load_checkpoint(path, algo)
    assert algo.iteration == 0 and algo.frames == 0


def test_ctrl_c_leaves_a_valid_checkpoint_and_flushed_csv(tmp_path):
    cmd = [sys.executable, str(ROOT / "recipes" / "ccea_cim.py"), f"out_dir={tmp_path}", "progress=false",
           "threads=1", *TINY_CCEA, "max_iterations=100000", "checkpoint_every=1", "name=stop"]
    # A test runner started as a background job inherits SIGINT as ignored, and Python then installs no
    # KeyboardInterrupt handler: give the child the default disposition, as a terminal would.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "MPLBACKEND": "Agg"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    ckpt = tmp_path / "stop" / "seed0" / "checkpoint.pt"
    try:
        deadline = time.time() + 180
        while not ckpt.exists():
            assert proc.poll() is None and time.time() < deadline, proc.stderr.read() if proc.poll() is not None else "timeout"
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, _err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGINT, _err
    assert "checkpoint written" in _err and "resume=" in _err
    algo = CCEA(CCEAConfig(mainland=MainlandConfig(population_size=6, num_elites=2)))
    load_checkpoint(ckpt, algo)
    assert algo.iteration >= 1
    rows = read_scalar(tmp_path / "stop" / "seed0" / "stop" / "scalars" / "mainland" / "best_phi.csv")
    assert len(rows) == algo.iteration  # the checkpoint holds every logged generation, and no more


def test_presets_compose(tmp_path):
    """`preset=paper` swaps the laptop-scale defaults for the paper's (hydra's --cfg job prints without running);
    the earlier name `preset=laptop` still composes daim_paper."""
    out = {}
    for preset in ("daim_paper", "paper", "laptop"):
        proc = run_script("daim_cim", tmp_path, f"preset={preset}", "--cfg", "job")
        out[preset] = proc.stdout
    assert "generations: 1000" in out["paper"] and "generations: 10\n" in out["daim_paper"]
    assert out["laptop"] == out["daim_paper"]


@pytest.mark.parametrize("recipe", ["daim_cim", "daim_cm"])
def test_daim_recipes_default_to_the_daim_preset(tmp_path, recipe):
    """With no preset= the daim recipes compose ``daim`` (the fixes and MERL's structure)."""
    import yaml

    from daim_torchrl.algorithms.daim import PRESETS
    from daim_torchrl.config import leaves

    cfg = yaml.safe_load(run_script(recipe, tmp_path, "--cfg", "job").stdout)
    for key, value in leaves(PRESETS["daim"]):
        node = cfg
        for part in key.split("."):
            node = node[part]
        assert node == value, key
    assert cfg["island"]["explore"]["rollouts"] > 0 and cfg["mainland"]["crossover"] == "class_blocks"  # not daim_paper's
    assert cfg["learners_team"]["episodes"] == 16  # not daim_fixes'


def test_compile_is_a_recipe_key():
    """`compile=true` reaches both algorithms' configs (it torch.compiles the mainland's env rules and policies)."""
    from daim_torchrl.recipe import parse

    for algorithm in ("ccea", "daim"):
        _, algo, _ = parse(algorithm, {"compile": True})
        assert algo.compile is True
        _, algo, _ = parse(algorithm, {})
        assert algo.compile is False


def test_env_demo_smoke(tmp_path):
    """recipes/env_demo.py: scripted teams refine everything, random ones nothing, and the frames are written."""
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "env_demo.py"), "--num-envs", "16", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = [line.split() for line in proc.stdout.splitlines()]
    rows = {(t[0], t[1]): float(t[2]) for t in table if t and t[0].endswith("_mining")}
    assert rows[("common_interest_mining", "heuristic")] > 0.9 and rows[("common_interest_mining", "random")] < 0.1
    assert sorted(p.name for p in tmp_path.glob("*_heuristic.png")) == ["common_interest_mining_heuristic.png",
                                                                         "cooperative_mining_heuristic.png"]


def test_write_plots_reads_only_the_declared_interface(tmp_path):
    """The recipe's plots and video use Algorithm's declared interface and nothing else of an algorithm."""
    from daim_torchrl.algorithms import DAIM
    from daim_torchrl.recipe import parse, write_plots

    allowed = {"config", "frames", "iteration", "best_phi", "env_config", "behavior_spaces", "best_team"}

    class OnlyTheInterface:
        def __init__(self, algo):
            self._algo = algo

        def __getattr__(self, name):
            if name not in allowed:
                raise AttributeError(f"the recipe read {name!r}, outside Algorithm's declared interface")
            return getattr(self._algo, name)

    algo = DAIM(parse("daim", tiny_daim_dict())[1])
    algo.step()
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.csv").write_text("kind,frames,seed,iteration,generation,mainland/mean_phi\n"
                                         "generation,300,0,0,1,0.0\n")
    paths = write_plots(OnlyTheInterface(algo), "t", run_dir, video=True)
    assert {p.name for p in paths} >= {"fitness.png", "behavior_space.png", "best_team.gif"}
