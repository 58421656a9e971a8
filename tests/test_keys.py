"""``daim_torchrl.keys``: every key declared once, and the env really uses the declared keys."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl import keys
from daim_torchrl.envs import make_env


def _constants() -> dict[str, object]:
    return {name: value for name, value in vars(keys).items() if name.isupper() and not name.startswith("_")}


def _key_constants() -> dict[str, object]:
    """Every declared key: root strings and nested tuples of strings (not collections such as STATE_KEYS)."""
    out = {}
    for name, value in _constants().items():
        if isinstance(value, str):
            out[name] = value
        elif isinstance(value, tuple) and value and all(isinstance(v, str) for v in value):
            out[name] = value
    return out


def test_tuple_keys_are_unique():
    tuples = {name: v for name, v in _key_constants().items() if isinstance(v, tuple)}
    assert len(tuples) >= 15
    seen: dict[tuple, str] = {}
    for name, value in tuples.items():
        assert value not in seen, f"{name} and {seen[value]} both declare {value}"
        seen[value] = name


def test_string_keys_are_unique():
    strings = {name: v for name, v in _key_constants().items() if isinstance(v, str)}
    assert len(set(strings.values())) == len(strings), strings


def test_nested_keys_live_under_declared_groups():
    """(group, leaf) with group agents/ores/team, or ("next", *declared key) for the step-output forms."""
    groups = {keys.AGENTS, keys.ORES, keys.TEAM}
    declared = set(_key_constants().values())
    for name, value in _key_constants().items():
        if not isinstance(value, tuple):
            continue
        if value[0] == keys.NEXT:
            rest = value[1:]
            assert (rest[0] if len(rest) == 1 else rest) in declared, name
        else:
            assert len(value) == 2, name
            assert value[0] in groups, name


def test_state_keys_declared_once_and_unique():
    declared = set(_key_constants().values())
    assert len(set(keys.STATE_KEYS)) == len(keys.STATE_KEYS)
    assert all(k in declared for k in keys.STATE_KEYS)
    assert len(keys.STATE_KEYS) == 7


@pytest.mark.parametrize("preset", ["cooperative_mining", "common_interest_mining"])
def test_state_keys_in_reset_and_step_output(preset):
    env = make_env(preset, num_envs=2, seed=0)
    td = env.reset()
    for key in keys.STATE_KEYS:
        assert key in td.keys(True), key
    td = env.step(td.set(keys.ACTION, torch.zeros(2, env.team_size, 3)))
    for key in (*keys.STATE_KEYS, keys.TEAM_FITNESS, keys.CLASS_FITNESS):
        assert (keys.NEXT, *key) in td.keys(True), key


@pytest.mark.parametrize("preset", ["cooperative_mining", "common_interest_mining"])
def test_every_output_key_is_declared(preset):
    """No key string appears in the env output that keys.py does not declare."""
    env = make_env(preset, num_envs=2, seed=0)
    declared = set(_key_constants().values())
    td = env.reset()
    td = env.step(td.set(keys.ACTION, torch.zeros(2, env.team_size, 3)))
    leaves = list(td.keys(True, True))
    assert leaves
    for key in leaves:
        key = (key,) if isinstance(key, str) else key
        if key[0] == keys.NEXT:
            key = key[1:]
        key = key[0] if len(key) == 1 else key
        assert key in declared, key
