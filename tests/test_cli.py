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
    assert all(name in out for name in ("daim", "daim_fixes", "daim_paper", "paper"))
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


def test_the_recipes_configs_ship_inside_the_package():
    """``daim <recipe>`` must run from a plain ``pip install .``: every recipe's YAML is package data."""
    from pathlib import Path

    import tomllib

    import daim_torchrl
    from daim_torchrl.launch import CONFIGS_DIR

    package = Path(daim_torchrl.__file__).resolve().parent
    assert CONFIGS_DIR.resolve().parent == package
    globs = tomllib.loads((package.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    shipped = {p.relative_to(package).as_posix() for g in globs["daim_torchrl"] for p in package.glob(g)}
    for name in RECIPES:
        assert f"configs/{name}.yaml" in shipped, name


def test_recipe_help_shows_the_values_that_will_run(capsys):
    """``--help`` composes the recipe's YAML, its preset and the overrides, names the preset, and shows each value
    that differs from the dataclass default with that default."""
    from daim_torchrl.launch import help_for

    text = help_for("daim_cim", [])
    assert "preset=daim, daim_cim.yaml" in text
    assert "  generations=10 [1000]  N mainland generations" in text
    assert "  max_frames=3000000 [1000000]  Frame budget" in text and "  name=daim_cim  " in text
    paper = help_for("daim_cim", ["preset=paper", "env.coupling=6"])
    assert "preset=paper, daim_cim.yaml, these overrides" in paper
    assert "  generations=1000  N mainland" in paper and "  env.coupling=6 [3]  " in paper
    ccea = help_for("ccea_cim", [])  # no preset group: the YAML alone
    assert "(ccea_cim.yaml)" in ccea and "  max_frames=1000000  " in ccea and "  name=ccea_cim  " in ccea


def test_the_version_has_one_source():
    """pyproject reads the version from ``daim_torchrl.__version__``; CITATION.cff cites the same one."""
    import re
    from pathlib import Path

    import tomllib

    import daim_torchrl

    root = Path(daim_torchrl.__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())
    assert "version" in project["project"]["dynamic"] and "version" not in project["project"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "daim_torchrl.__version__"}
    cited = re.search(r"^version: (\S+)$", (root / "CITATION.cff").read_text(), re.M)
    assert cited is not None and cited[1] == daim_torchrl.__version__
