"""Declarative config validation (``daim_torchrl.validation``): types from the hints, ranges from the metadata,
one error type and one message format, renamed to the dotted path by ``from_dict``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import pytest

from daim_torchrl.config import ConfigError, from_dict
from daim_torchrl.validation import Range, Validated, param, validate


@dataclass
class Inner(Validated):
    rate: float = param(0.1, gt=0)


@dataclass
class Outer(Validated):
    steps: int = param(10, ge=1)
    limit: int | None = param(None, ge=0)
    share: float = param(0.5, ge=0, le=1)
    mode: Literal["a", "b"] = "a"
    flag: bool = False
    betas: tuple[float, float] = (0.9, 0.99)
    inner: Inner = field(default_factory=Inner)

    def check(self) -> None:
        if self.mode == "b" and self.steps % 2:
            self.fail("steps", "even when mode='b'")


def message(**kwargs) -> str:
    with pytest.raises(ConfigError) as info:
        Outer(**kwargs)
    return str(info.value)


def test_defaults_and_good_values_pass():
    Outer()
    Outer(steps=2, limit=0, share=1, mode="b", flag=True, betas=[0.0, 0.5])


@pytest.mark.parametrize(("kwargs", "expected"), [
    ({"steps": 0}, "Outer.steps: must be an integer >= 1, got 0"),
    ({"steps": True}, "Outer.steps: must be an integer >= 1, got True"),
    ({"steps": 2.0}, "Outer.steps: must be an integer >= 1, got 2.0"),
    ({"limit": -1}, "Outer.limit: must be an integer >= 0, got -1"),
    ({"limit": "x"}, "Outer.limit: must be an integer or None, got 'x'"),
    ({"share": 1.5}, "Outer.share: must be a finite number in [0, 1], got 1.5"),
    ({"share": math.nan}, "Outer.share: must be a finite number in [0, 1], got nan"),
    ({"mode": "c"}, "Outer.mode: must be one of 'a', 'b', got 'c'"),
    ({"flag": 1}, "Outer.flag: must be true or false, got 1"),
    ({"betas": (0.9,)}, "Outer.betas: must be a tuple of 2, got (0.9,)"),
    ({"inner": {"rate": 1}}, "Outer.inner: must be an Inner, got {'rate': 1}"),
    ({"mode": "b", "steps": 3}, "Outer.steps: must be even when mode='b', got 3"),
])
def test_each_bad_value_names_its_field_in_one_format(kwargs, expected):
    assert message(**kwargs) == expected


def test_from_dict_names_the_dotted_path_instead_of_the_class():
    with pytest.raises(ConfigError) as info:
        from_dict(Outer, {"inner": {"rate": 0.0}})
    assert str(info.value) == "inner.rate: must be a finite number > 0, got 0.0"
    assert info.value.field == "inner.rate"
    with pytest.raises(ConfigError) as info:
        from_dict(Outer, {"mode": "b", "steps": 3})
    assert str(info.value) == "steps: must be even when mode='b', got 3"


def test_range_words_and_problems():
    assert Range(ge=0, lt=1).describe() == "in [0, 1)"
    assert Range(gt=0).describe() == "> 0"
    assert Range(ge=0, lt=1).problem(1) == "< 1" and Range(ge=0, lt=1).problem(0) is None
    assert Range(finite=False, ge=0).problem(math.inf) is None


REGISTRY = {"a": 1}


@dataclass
class Pick(Validated):
    name: Literal["a"] = param("a", choices=REGISTRY)


def test_choices_are_the_registry_as_it_stands_when_checked():
    REGISTRY["b"] = 2
    try:
        assert Pick(name="b").name == "b"
    finally:
        del REGISTRY["b"]
    with pytest.raises(ConfigError) as info:
        Pick(name="b")
    assert str(info.value) == "Pick.name: must be one of 'a', got 'b'"


def test_validate_checks_a_changed_instance_again():
    outer = Outer()
    outer.steps = -3
    with pytest.raises(ConfigError, match=r"Outer\.steps"):
        validate(outer)


def test_every_config_dataclass_of_the_package_validates_declaratively():
    """No config dataclass keeps its own ``__post_init__`` body: each derives from ``Validated``."""
    import dataclasses
    import importlib
    import pkgutil

    import daim_torchrl

    own = []
    for info in pkgutil.walk_packages(daim_torchrl.__path__, "daim_torchrl."):
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if (isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == info.name
                    and name.endswith("Config") and "__post_init__" in vars(obj)):
                own.append(f"{info.name}.{name}")
    assert own == [], own
