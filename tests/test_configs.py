"""Config dicts -> dataclasses: every bad field is one ConfigError naming it; presets change only what they name."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest
import torch
import yaml

from daim_torchrl.algorithms import ALGORITHMS, PRESET_ALIASES, PRESETS, CCEAConfig, DAIMConfig, EnvConfig
from daim_torchrl.config import ConfigError, apply_overrides, check_device, field_docs, from_dict, to_dict
from daim_torchrl.envs import ENVS
from daim_torchrl.es import ESConfig
from daim_torchrl.island import IslandConfig
from daim_torchrl.recipe import RunConfig, help_text, parse

ROOT = Path(__file__).resolve().parents[1]

BAD = [
    # (algorithm, flat recipe dict, dotted field the message must start with, text the message must contain)
    ("daim", {"seed": "abc"}, "seed", "expected an integer, got 'abc'"),
    ("ccea", {"seed": "abc"}, "seed", "expected an integer"),
    ("daim", {"seed": True}, "seed", "expected an integer, got True"),  # a bool is not an int
    ("daim", {"generations": 2.5}, "generations", "expected an integer, got 2.5"),
    ("daim", {"env": {"coupling": 0}}, "env.coupling", "must be an integer >= 1, got 0"),
    ("ccea", {"env": {"coupling": 0}}, "env.coupling", "must be an integer >= 1, got 0"),
    ("daim", {"env": {"name": "moon_mining"}}, "env.name", "'common_interest_mining', 'cooperative_mining'"),
    ("daim", {"island": {"es": {"sigma": "abc"}}}, "island.es.sigma", "expected a number, got 'abc'"),
    ("daim", {"island": {"es": {"sigma": -1.0}}}, "island.es.sigma", "got -1.0"),
    ("daim", {"island": {"es": {"optimizer": "rmsprop"}}}, "island.es.optimizer", "expected one of 'sgd', 'adam'"),
    ("ccea", {"tie_break": "coin"}, "tie_break", "'none', 'transitions', 'transitions_dense'"),
    ("daim", {"island": {"es_steps": "many"}}, "island.es_steps", "expected an integer or null"),
    ("daim", {"island": {"es": {"adam_betas": [0.9]}}}, "island.es.adam_betas", "a list of 2 values"),
    ("daim", {"island": {"bogus": 1}}, "island.bogus", "unknown key; allowed under island: "),
    ("daim", {"env": 3}, "env", "expected a mapping of EnvConfig fields"),
    ("daim", {"bogus": 1}, "bogus", "unknown key"),
    ("ccea", {"mainland": {"num_elites": 500}}, "mainland.num_elites", "got 500"),
    ("daim", {"mainland": {"num_elites": 0}}, "mainland.num_elites", "must be >= 1 for DA-IM"),
    ("daim", {"compile": 1}, "compile", "expected true or false, got 1"),
    ("daim", {"device": "gpu"}, "device", "unknown device 'gpu'; available here: cpu"),
    ("ccea", {"device": "quantum:0"}, "device", "available here: cpu"),
    ("daim", {"logger": "mlflow"}, "logger", "'csv'"),
    ("daim", {"threads": 0}, "threads", "must be an integer >= 1, got 0"),
    ("ccea", {"max_frames": "1Mi"}, "max_frames", "expected an integer or null, got '1Mi'"),
    ("ccea", {"max_frames": "0.5k5"}, "max_frames", "expected an integer or null, got '0.5k5'"),
    ("ccea", {"max_frames": "2.0005k"}, "max_frames", "expected a whole number of frames, got '2.0005k'"),
    ("ccea", {"max_frames": None, "max_iterations": None}, "max_frames", "must be set when max_iterations is null"),
    ("ccea", {"stop_phi": 0}, "stop_phi", "must be a finite number in (0, 1], got 0"),
    ("daim", {"stop_phi": 1.5}, "stop_phi", "must be a finite number in (0, 1], got 1.5"),
]


@pytest.mark.parametrize("text,value", [("1e-3", 1e-3), ("+2.5E+2", 250.0), (".5", 0.5), ("3", 3.0)])
def test_a_float_written_as_yaml_reads_a_string_is_a_float(text, value):
    """`alignment.alpha=1e-3` on the command line: YAML 1.1 (hydra) hands `1e-3` over as a string."""
    _, config, _ = parse("daim", {"alignment": {"alpha": text}})
    assert config.alignment.alpha == value and isinstance(config.alignment.alpha, float)


@pytest.mark.parametrize("algorithm,data,field,text", BAD, ids=[f"{a}-{f}-{i}" for i, (a, _, f, _) in enumerate(BAD)])
def test_bad_field_is_one_line_naming_it(algorithm, data, field, text):
    with pytest.raises(ConfigError) as info:
        parse(algorithm, data)
    err = info.value
    message = str(err)
    assert err.field == field, message
    assert message.startswith(f"{field}: "), message
    assert text in message, message
    assert "\n" not in message
    assert not message.startswith(f"{field}: {field.split('.')[-1]}"), message  # the path appears once
    assert ".:" not in message and ": :" not in message, message


@pytest.mark.parametrize("device", ["cuda", "cuda:0", "mps"])
@pytest.mark.parametrize("algorithm", ["daim", "ccea"])
def test_accelerator_that_is_not_there_names_the_field(monkeypatch, algorithm, device):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=rf"^device: '{device}' is not available.*available here: cpu$"):
        parse(algorithm, {"device": device})


def test_cuda_index_past_the_visible_gpus(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert check_device("cuda:0") == "cuda:0"
    with pytest.raises(ConfigError, match=r"^gpu: 'cuda:1' is not available; available here: cpu, cuda, cuda:0"):
        check_device("cuda:1", field="gpu")


@pytest.mark.parametrize(("text", "frames"), [("3M", 3_000_000), ("500k", 500_000), ("2.5M", 2_500_000),
                                             ("60000", 60_000), (" 7K ", 7_000)])
def test_max_frames_takes_the_suffixes_compare_takes(text, frames):
    _, _, run_cfg = parse("ccea", {"max_frames": text})
    assert run_cfg.max_frames == frames


def test_config_error_is_a_value_error_and_keeps_its_field():
    err = ConfigError("coupling", "must be >= 1").within("env")
    assert isinstance(err, ValueError)
    assert (err.field, err.message, str(err)) == ("env.coupling", "must be >= 1", "env.coupling: must be >= 1")


@pytest.mark.parametrize("algorithm", sorted(ALGORITHMS))
def test_valid_configs_still_build(algorithm):
    _, config_cls = ALGORITHMS[algorithm]
    name, algo, run_cfg = parse(algorithm, {})
    assert (name, algo, run_cfg) == (algorithm, config_cls(), RunConfig())
    # the full default tree (lists for tuples, as YAML gives it) round-trips
    assert from_dict(config_cls, to_dict(config_cls())) == config_cls()
    # ints are accepted for floats; hydra's unquoted numbers for strings; null for optional fields
    # a float sub-field given as an int: the mainland's mutation std, or PPO's lr for MRL (no mainland)
    group, key = (("mainland", "mutation_std") if hasattr(config_cls(), "mainland") else ("ppo", "lr")
                  if hasattr(config_cls(), "ppo") else ("learner", "actor_lr"))
    _, algo, run_cfg = parse(algorithm, {"env": {"coupling": 6, "name": "cooperative_mining"}, "seed": 3,
                                         group: {key: 1}, "resume": None, "out_dir": 2024})
    assert algo.env.coupling == 6 and algo.seed == 3 and algo.env.name == "cooperative_mining"
    value = getattr(getattr(algo, group), key)
    assert value == 1.0 and isinstance(value, float)
    assert run_cfg.out_dir == "2024"


def test_env_name_literal_matches_the_env_registry():
    hint = typing.get_type_hints(EnvConfig)["name"]
    assert set(typing.get_args(hint)) == set(ENVS)


def test_direct_construction_checks_the_device():
    with pytest.raises(ConfigError, match=r"^CCEAConfig\.device: unknown device"):
        CCEAConfig(device="gpu")
    with pytest.raises(ConfigError, match=r"^DAIMConfig\.device: unknown device"):
        DAIMConfig(device="gpu")


# ------------------------------------------------------------------------------------------------ presets
def _leaves(tree: dict, prefix: str = "") -> dict[str, object]:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_leaves(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_preset_changes_exactly_the_leaves_it_names(preset):
    overrides = _leaves(PRESETS[preset])
    default = _leaves(to_dict(DAIMConfig()))
    built = _leaves(to_dict(DAIMConfig.preset(preset)))
    assert set(built) == set(default)
    changed = {k for k in default if built[k] != default[k]}
    assert changed == set(overrides)
    for key, value in overrides.items():
        assert built[key] == value, key
    assert getattr(DAIMConfig, preset)() == DAIMConfig.preset(preset)


def test_daim_paper_keeps_the_islands_es_settings():
    """The daim_paper preset changes Z only: the island ES's centred ranks and antithetic pairs stay."""
    es = DAIMConfig.daim_paper().island.es
    assert es.num_perturbations == 8
    assert (es.rank_normalize, es.antithetic) == (IslandConfig().es.rank_normalize, IslandConfig().es.antithetic)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_a_preset_as_a_flat_dict_builds_the_presets_config(preset):
    """``compare.py`` passes a method's preset to ``parse`` as a dict: it must build what ``DAIMConfig.preset``
    and the recipes build, the island ES's centred ranks and antithetic pairs kept."""
    _, algo, _ = parse("daim", PRESETS[preset])
    assert algo == DAIMConfig.preset(preset)
    assert algo.island.es.rank_normalize is True and algo.island.es.antithetic is True


def test_a_nested_dict_fills_its_gaps_from_the_fields_default():
    island = from_dict(IslandConfig, {"es": {"num_perturbations": 6}})
    assert island.es == dataclasses.replace(IslandConfig().es, num_perturbations=6)
    assert from_dict(IslandConfig, {"es": {"antithetic": False}}).es.antithetic is False  # a named key still wins
    assert from_dict(IslandConfig, {"es": ESConfig(num_perturbations=6)}).es == ESConfig(num_perturbations=6)


def test_apply_overrides_changes_only_the_named_fields():
    cfg = DAIMConfig.daim_paper(generations=3, island={"num_updates": 7})
    assert (cfg.generations, cfg.island.num_updates) == (3, 7)
    assert cfg.island.es_steps == 5 and cfg.mainland.population_size == 50
    base = DAIMConfig()
    assert apply_overrides(base, {}) == base and apply_overrides(base, {}) is not base
    with pytest.raises(ConfigError, match=r"^island\.es\.bogus: unknown key"):
        apply_overrides(base, {"island": {"es": {"bogus": 1}}})
    with pytest.raises(ConfigError, match=r"^preset: expected one of 'daim_paper', 'paper', 'daim_fixes', 'daim', got 'desktop'"):
        DAIMConfig.preset("desktop")


@pytest.mark.parametrize(("alias", "preset"), sorted(PRESET_ALIASES.items()))
def test_the_presets_earlier_names_build_the_same_config(alias, preset):
    assert DAIMConfig.preset(alias) == DAIMConfig.preset(preset)
    assert preset in PRESETS and alias not in PRESETS


def _recipe(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "recipes" / "daim_cim.py"), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=cwd)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


def test_hydra_preset_is_an_override_and_keeps_the_islands_es(tmp_path):
    cfg = yaml.safe_load(_recipe("preset=daim_paper", "--cfg", "job", cwd=tmp_path).stdout)
    assert cfg["island"]["es"] == {**to_dict(IslandConfig().es), "num_perturbations": 8}
    assert cfg["island"]["es"]["rank_normalize"] is True and cfg["island"]["es"]["antithetic"] is True
    assert cfg["mainland"]["population_size"] == 50 and cfg["generations"] == 10


# --------------------------------------------------------------------------------------------------- help
def test_field_docs_reads_attribute_docstrings_of_nested_dataclasses():
    docs = field_docs(DAIMConfig)
    assert docs["env.coupling"] == "c, agents of a class needed at an ore (paper: 3 and 6)."
    assert docs["generations"].startswith("N mainland generations per DA-IM iteration")
    assert docs["island.es.sigma"].startswith("Fixed standard deviation of the perturbations")
    assert "island.es" in docs  # a nested config's own field docstring
    assert field_docs(RunConfig)["max_frames"].startswith("Frame budget (team-environment steps).")


def test_help_text_lists_every_field_with_default_and_doc():
    text = help_text("daim")
    assert "  env.coupling=3  c, agents of a class needed at an ore (paper: 3 and 6)." in text
    assert "  max_frames=1000000  Frame budget (team-environment steps)." in text
    assert "island.es.rank_normalize=true" in text
    for key in _leaves(to_dict(DAIMConfig())):
        assert f"  {key}=" in text, key
    assert "daim_paper:" in text and "island.es.num_perturbations=8" in text
    assert "(also preset=laptop_learners)" in text


def test_recipe_help_prints_the_field_docs(tmp_path):
    out = _recipe("--help", cwd=tmp_path).stdout
    assert "env.coupling=3  c, agents of a class needed at an ore (paper: 3 and 6)." in out
    assert "max_frames=3000000 [1000000]  Frame budget (team-environment steps)." in out  # the YAML's, then the default
    for preset in PRESETS:
        assert f"\n  {preset}:  " in out  # every preset with the fields it changes
    for alias in PRESET_ALIASES:
        assert f"preset={alias}" in out
    assert not (tmp_path / "runs").exists()
