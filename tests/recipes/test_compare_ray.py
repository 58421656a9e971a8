"""compare.py backend=ray (issue 14): 2 methods x 2 seeds as Ray tasks on a local 2-CPU cluster (loopback, started
and stopped by the comparison) give the runs this process makes of the same configs; bad inputs are one-line
errors."""

from __future__ import annotations

import builtins
import csv
import os
import socket

import pytest

from daim_torchrl.compare import METHODS, compare, make_plan, parse_args, register_method
from daim_torchrl.recipe import run_recipe

TINY = {"mainland": {"population_size": 6, "num_elites": 2}, "plots": False, "logger": "none"}


@pytest.fixture
def methods(monkeypatch):
    saved = dict(METHODS)
    register_method("tiny_a", "ccea", TINY)
    register_method("tiny_b", "ccea", {**TINY, "tie_break": "transitions"})
    monkeypatch.setenv("MPLBACKEND", "Agg")
    yield
    METHODS.clear()
    METHODS.update(saved)


def argv(root, name, *extra):
    return [f"out_dir={root}", f"name={name}", "methods=tiny_a,tiny_b", "problems=cim_c3", "seeds=0,1", "frames=900",
            "milestones=900", "jobs=2", "diversity=false", *extra]


def metrics(run_dir):
    """metrics.csv without its wall-clock columns."""
    with (run_dir / "metrics.csv").open(newline="") as fh:
        return [{k: v for k, v in row.items() if not k.startswith("time/")} for row in csv.DictReader(fh)]


@pytest.mark.slow
def test_ray_backend_runs_2_methods_x_2_seeds_like_the_local_backend(tmp_path, methods, capsys):
    """Each Ray task's run equals the same run made here, in this process, row for row."""
    pytest.importorskip("ray")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    assert compare(argv(tmp_path, "ray", "backend=ray"), progress=False) == 0
    out = capsys.readouterr().out
    assert "4 runs (0 finished, 0 to resume, 4 to start)" in out and "4/4 runs finished" in out
    import ray

    assert not ray.is_initialized()  # the local cluster stopped with the comparison
    plan = make_plan(parse_args(argv(tmp_path, "ray")))
    for k, spec in enumerate(plan.runs):
        here = run_recipe(spec.algorithm, {**spec.config, "out_dir": str(tmp_path / "here"), "name": f"r{k}"})
        # 900 frames, 300 a generation, then the champion's evaluation at 900
        assert metrics(spec.run_dir) == metrics(here) and [r["kind"] for r in metrics(here)] == ["iteration"] * 3 + ["eval"]


def test_ray_backend_without_ray_names_the_extra(tmp_path, methods, monkeypatch, capsys):
    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    assert compare(argv(tmp_path, "noray", "backend=ray"), progress=False) == 2
    assert "daim-torchrl[distributed]" in capsys.readouterr().err
    assert not (tmp_path / "noray" / "runs").exists()


def test_an_unreachable_ray_address_is_a_bounded_clear_error(tmp_path, methods, capsys):
    pytest.importorskip("ray")
    with socket.socket() as sock:  # a loopback port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    assert compare(argv(tmp_path, "far", "backend=ray", f"ray_address=127.0.0.1:{port}"), progress=False) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ray_address: no Ray cluster answers at 127.0.0.1:") and len(err.splitlines()) == 1


def test_backend_and_address_are_checked():
    from daim_torchrl.compare.plan import CompareConfig
    from daim_torchrl.config import ConfigError

    with pytest.raises(ConfigError, match=r"^CompareConfig\.backend: must be one of 'local', 'ray', got 'dask'"):
        CompareConfig(backend="dask")
    with pytest.raises(ConfigError, match=r"^CompareConfig\.ray_address: must be empty under backend='local' \(it is for backend=ray\)"):
        CompareConfig(ray_address="127.0.0.1:6379")
