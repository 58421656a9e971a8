"""``MiningConfig``: preset values, derived sizes, validation, ``replace`` and ``from_name``."""

from __future__ import annotations

import dataclasses

import pytest

from daim_torchrl.envs import MiningConfig, make_env
from daim_torchrl.envs.config import CLASS_NAMES, ORE_KIND_NAMES, mining_rules


@pytest.mark.parametrize("build", [MiningConfig.cooperative, MiningConfig.common_interest])
def test_paper_values_shared_by_both_presets(build):
    cfg = build()
    assert cfg.world_size == 100.0
    assert cfg.max_steps == 50
    assert tuple(cfg.observation_radius_range) == (8.0, 12.0)
    assert cfg.coupling == 3
    assert cfg.team_size == 12
    assert cfg.randomize_layout is False
    assert cfg.default_classes == tuple(s % 3 for s in range(12))


def test_cooperative_preset():
    cfg = MiningConfig.cooperative()
    assert cfg.problem == "cooperative_mining"
    assert cfg.class_names == ("rover", "excavator", "refiner")
    assert cfg.num_kinds == 1
    assert cfg.num_stages == 3
    assert cfg.obs_dim == 16
    assert len(cfg.ore_values) == 1 and cfg.ore_values[0] > 0
    assert cfg.num_ores == sum(cfg.ore_counts) >= 1


def test_common_interest_preset():
    cfg = MiningConfig.common_interest()
    assert cfg.problem == "common_interest_mining"
    assert cfg.class_names == ("excavator", "driller", "refiner")
    assert cfg.ore_kind_names == ("iron", "calcite", "gold")
    assert tuple(cfg.ore_values) == (5.0, 5.0, 20.0)
    assert cfg.num_kinds == 3
    assert cfg.num_stages == 2
    assert cfg.obs_dim == 24
    assert len(cfg.ore_counts) == 3 and all(n >= 1 for n in cfg.ore_counts)


@pytest.mark.parametrize("coupling", [1, 2, 3, 6])
def test_team_size_follows_coupling(coupling):
    assert MiningConfig.cooperative(coupling=coupling).team_size == 4 * coupling
    assert MiningConfig.common_interest(coupling).team_size == 4 * coupling
    assert MiningConfig.cooperative(coupling=coupling, team_size=coupling).team_size == coupling


def test_overrides_are_applied():
    cfg = MiningConfig.common_interest(coupling=2, max_speed=3.0, randomize_layout=True, ore_counts=(1, 1, 3))
    assert (cfg.coupling, cfg.max_speed, cfg.randomize_layout) == (2, 3.0, True)
    assert cfg.num_ores == 5
    assert tuple(cfg.ore_values) == (5.0, 5.0, 20.0)  # untouched preset value


def test_config_is_frozen():
    cfg = MiningConfig.cooperative()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.coupling = 6  # type: ignore[misc]


@pytest.mark.parametrize("field", ["problem", "class_names", "ore_kind_names"])
def test_preset_fixed_fields_cannot_be_overridden(field):
    value = "common_interest_mining" if field == "problem" else ("a", "b", "c")
    with pytest.raises(ValueError, match=field):
        MiningConfig.cooperative(**{field: value})


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"coupling": 0}, "coupling"),
        ({"coupling": 2.5}, "coupling"),
        ({"team_size": 2}, "team_size"),
        ({"interaction_radius": 0.0}, "interaction_radius"),
        ({"observation_radius_range": (0.0, 4.0)}, "observation_radius_range"),
        ({"observation_radius_range": (12.0, 8.0)}, "observation_radius_range"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_speed": 0.0}, "max_speed"),
        ({"world_size": -1.0}, "world_size"),
        ({"ore_counts": (1, 2)}, "ore_counts"),
        ({"ore_counts": (0, 0, 0)}, "ore_counts"),
        ({"ore_values": (5.0, 0.0, 20.0)}, "ore_values"),
        ({"classes": (0, 1)}, "classes"),
        ({"classes": (3,) * 12}, "classes"),
        ({"ore_distance_range": (0.0, 60.0)}, "ore_distance_range"),
        ({"not_a_field": 1}, "not_a_field"),
    ],
)
def test_invalid_values_rejected_by_name(overrides, match):
    with pytest.raises((ValueError, TypeError), match=match):
        MiningConfig.common_interest(**overrides)


def test_replace():
    cfg = MiningConfig.cooperative()
    new = cfg.replace(max_speed=1.5)
    assert new.max_speed == 1.5 and cfg.max_speed == 2.0
    assert new.problem == cfg.problem and new.class_names == cfg.class_names
    # a default team size follows a new coupling; an explicit one is kept
    assert cfg.replace(coupling=6).team_size == 24
    assert MiningConfig.cooperative(team_size=10).replace(coupling=2).team_size == 10
    assert cfg.replace(coupling=2, team_size=5).team_size == 5


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"bogus": 1}, "bogus"),
        ({"coupling": 0}, "coupling"),
        ({"team_size": 1}, "team_size"),
        ({"interaction_radius": -2.0}, "interaction_radius"),
        ({"observation_radius_range": (-1.0, 3.0)}, "observation_radius_range"),
    ],
)
def test_replace_validates(overrides, match):
    with pytest.raises((ValueError, TypeError), match=match):
        MiningConfig.cooperative().replace(**overrides)


def test_from_name():
    assert MiningConfig.from_name("cooperative_mining") == MiningConfig.cooperative()
    assert MiningConfig.from_name("common_interest_mining", coupling=6) == MiningConfig.common_interest(coupling=6)
    with pytest.raises(ValueError, match="unknown_mining"):
        MiningConfig.from_name("unknown_mining")
    with pytest.raises(ValueError, match="bogus"):
        MiningConfig.from_name("cooperative_mining", bogus=3)


def test_one_table_of_problems_by_name():
    """make_env, MiningConfig.from_name and EnvConfig read one table: a problem added there reaches all three."""
    from daim_torchrl.envs import ENVS, EnvConfig, make_env
    from daim_torchrl.envs.config import PROBLEMS

    PROBLEMS["tiny_mining"] = lambda **kw: MiningConfig.cooperative(**{"coupling": 1, **kw})
    try:
        assert "tiny_mining" in ENVS
        assert make_env("tiny_mining", num_envs=2).config == MiningConfig.cooperative(coupling=1)
        assert EnvConfig(name="tiny_mining", coupling=1).mining_config().coupling == 1
    finally:
        del PROBLEMS["tiny_mining"]
    with pytest.raises(ValueError, match=r"unknown env 'tiny_mining'; registered: \['common_interest_mining'"):
        make_env("tiny_mining")
    assert MiningConfig.common_interest().num_classes == len(MiningConfig.common_interest().class_names) == 3


def test_make_env_passes_overrides():
    env = make_env("common_interest_mining", num_envs=3, seed=0, coupling=2, max_speed=1.0)
    assert env.config == MiningConfig.common_interest(coupling=2, max_speed=1.0)
    assert env.team_size == 8
    assert env.batch_size == (3,)


def test_mining_rules_tables():
    cm = mining_rules("cooperative_mining")
    assert cm.required.shape == (1, 3, 3)
    # CM: stage s is advanced by class s alone
    for stage in range(3):
        assert cm.required[0, stage].tolist() == [c == stage for c in range(3)]
    cim = mining_rules("common_interest_mining")
    assert cim.required.shape == (3, 2, 3)
    assert cim.required[2, 0].tolist() == [True, True, False]  # gold needs excavators and drillers
    assert cim.required[:, 1, 2].all() and not cim.required[:, 1, :2].any()  # refiners refine any kind
    # fresh gold is excluded from every dense reward (the misalignment); extracted gold is a refiner target
    assert not cim.rewarded[:, 2, 0].any()
    assert cim.rewarded[2, 2, 1] and not cim.rewarded[:2, :, 1].any()
    assert cim.rewarded[0, 0, 0] and cim.rewarded[1, 1, 0] and cim.rewarded[2, :, 1].all()
    assert cim.act_stage.tolist() == [0, 0, 1]
    with pytest.raises(ValueError, match="problem"):
        mining_rules("nope")


def test_names_tables():
    assert CLASS_NAMES["cooperative_mining"] == ("rover", "excavator", "refiner")
    assert ORE_KIND_NAMES["common_interest_mining"] == ("iron", "calcite", "gold")
