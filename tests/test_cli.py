"""``python -m daim_torchrl`` lists what a user can run; logger kinds are validated by name."""

from __future__ import annotations

import os

import pytest

from daim_torchrl.__main__ import main
from daim_torchrl.logging import RunLogger
from daim_torchrl.recipe import RECIPES


def test_lists_every_recipe_and_preset(capsys):
    main([])
    out = capsys.readouterr().out
    for name in RECIPES:
        assert name in out
    assert "laptop" in out and "paper" in out
    assert "common_interest_mining" in out and "cooperative_mining" in out


def test_unknown_logger_is_named(tmp_path):
    with pytest.raises(ValueError, match="logger must be one of"):
        RunLogger("mlflowish", tmp_path, exp_name="x", config={}, seed=0)


def test_daim_runs_a_recipe_with_overrides(tmp_path):
    """`daim <recipe> [overrides]` (here `python -m daim_torchrl`) runs the recipe as its script does."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "daim_torchrl", "ccea_cim", f"out_dir={tmp_path}", "mainland.population_size=6",
           "mainland.num_elites=2", "max_iterations=2", "progress=false", "threads=1", "plots=false"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = (tmp_path / "ccea_cim" / "seed0" / "metrics.csv").read_text().splitlines()
    kinds = [row.split(",", 1)[0] for row in rows[1:]]
    assert kinds == ["iteration", "iteration", "eval"]  # the two generations asked for, then the end's evaluation
    bad = subprocess.run([*cmd[:4], "env.bogus=1"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        "error: env.bogus: unknown key; allowed under env: coupling, name, randomize_layout"
    ]


def test_every_preset_has_its_own_description(capsys):
    from daim_torchrl.algorithms import PRESETS
    from daim_torchrl.algorithms.daim import PRESET_DOCS

    assert set(PRESET_DOCS) == set(PRESETS) and len(set(PRESET_DOCS.values())) == len(PRESETS)
    main([])
    out = capsys.readouterr().out
    for name, doc in PRESET_DOCS.items():
        assert f"{name}" in out and doc in out
