"""Declarative validation of the config dataclasses: each field's constraint lives in its metadata.

A config class derives from :class:`Validated`; its fields are plain dataclass fields, or :func:`param` fields
that add a range. On construction :func:`validate` checks every field against its type hint (``int`` is an
integer and not a bool, ``float`` any real number, ``bool``, ``str``, ``Literal[...]`` its choices, ``X | None``,
``tuple[...]``, nested configs) and its range, then the class's :meth:`Validated.check` runs the constraints
between fields. Every failure is one :class:`~daim_torchrl.config.ConfigError` in one format,
``<Class>.<field>: must be <what>, got <value>``; :func:`~daim_torchrl.config.from_dict` renames the class to the
field's dotted path (``island.es.sigma: must be a finite number > 0, got 0.0``).

Examples:
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Demo(Validated):
    ...     steps: int = param(10, ge=1)
    ...     rate: float = param(0.1, gt=0)
    >>> try:
    ...     Demo(steps=0)
    ... except ConfigError as err:
    ...     print(err)
    Demo.steps: must be an integer >= 1, got 0
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

from daim_torchrl.config import ConfigError

_MISSING = dataclasses.MISSING


@dataclass(frozen=True)
class Range:
    """A field's numeric range: ``ge``/``gt`` below, ``le``/``lt`` above (None: no bound); numbers must be finite
    unless ``finite`` is False."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    finite: bool = True

    def problem(self, value: Any) -> str | None:
        """What is wrong with ``value`` (a real number), or None."""
        if self.finite and not math.isfinite(value):
            return "finite"
        if self.ge is not None and not value >= self.ge:
            return f">= {_number(self.ge)}"
        if self.gt is not None and not value > self.gt:
            return f"> {_number(self.gt)}"
        if self.le is not None and not value <= self.le:
            return f"<= {_number(self.le)}"
        if self.lt is not None and not value < self.lt:
            return f"< {_number(self.lt)}"
        return None

    def describe(self) -> str:
        """The range in words: ``">= 1"``, ``"in [0, 1)"``."""
        low = (f"[{_number(self.ge)}" if self.ge is not None else f"({_number(self.gt)}") if (
            self.ge is not None or self.gt is not None) else None
        high = (f"{_number(self.le)}]" if self.le is not None else f"{_number(self.lt)})") if (
            self.le is not None or self.lt is not None) else None
        if low and high:
            return f"in {low}, {high}"
        if low:
            return f">= {_number(self.ge)}" if self.ge is not None else f"> {_number(self.gt)}"
        if high:
            return f"<= {_number(self.le)}" if self.le is not None else f"< {_number(self.lt)}"
        return ""


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)


def param(default: Any = _MISSING, *, default_factory: Any = _MISSING, ge: float | None = None,
          gt: float | None = None, le: float | None = None, lt: float | None = None, finite: bool = True,
          choices: Collection[Any] | None = None) -> Any:
    """A dataclass field with a numeric range (:class:`Range`) in its metadata, checked by :func:`validate`.

    ``steps: int = param(10, ge=1)`` is ``field(default=10)`` that must be an integer >= 1. ``choices`` is a
    registry that can grow (``envs.ENVS``): the value must be one of its entries as they stand when checked,
    which replaces the check of the field's hint.
    """
    metadata: dict[str, Any] = {"range": Range(ge=ge, gt=gt, le=le, lt=lt, finite=finite)}
    if choices is not None:
        metadata["choices"] = choices
    return dataclasses.field(default=default, default_factory=default_factory, metadata=metadata)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


_KIND = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _kind_problem(hint: Any, value: Any) -> str | None:
    """The expected kind in words if ``value`` does not fit ``hint``, else None."""
    origin = typing.get_origin(hint)
    if hint is Any or hint is object:
        return None
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return None if isinstance(value, hint) else f"{'an' if hint.__name__[0] in 'AEIOU' else 'a'} {hint.__name__}"
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        kinds = [a for a in args if a is not type(None)]
        if any(_kind_problem(a, value) is None for a in kinds):
            return None
        words = " or ".join(_kind_problem(a, object()) or "" for a in kinds)
        return words + (" or None" if type(None) in args else "")
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if any(value == a and type(value) is type(a) for a in allowed):
            return None
        return "one of " + ", ".join(repr(a) for a in allowed)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, tuple | list):
            return "a tuple"
        items = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if len(items) != len(value) or any(_kind_problem(h, v) for h, v in zip(items, value, strict=True)):
            return f"a tuple of {len(items)}" if items else "a tuple"
        return None
    if hint is bool:
        return None if isinstance(value, bool) else _KIND[bool]
    if hint is int:
        return None if isinstance(value, numbers.Integral) and not isinstance(value, bool) else _KIND[int]
    if hint is float:
        return None if isinstance(value, numbers.Real) and not isinstance(value, bool) else _KIND[float]
    if hint is str:
        return None if isinstance(value, str) else _KIND[str]
    return None


def _range_words(hint: Any, rule: Range) -> str:
    kind = "an integer" if hint is int else ("a finite number" if rule.finite else "a number")
    return f"{kind} {rule.describe()}".strip()


def validate(obj: Any) -> None:
    """Check every field of the dataclass instance ``obj`` against its type hint and :func:`param` range.

    Raises:
        ConfigError: the first field that does not fit, ``<Class>.<field>: must be <what>, got <value>``.
    """
    cls = type(obj)
    hints = _hints(cls)
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        choices = f.metadata.get("choices")
        if choices is not None:
            if value not in tuple(choices):
                raise ConfigError(f"{cls.__name__}.{f.name}",
                                  f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
            continue
        hint = hints.get(f.name, Any)
        kind = _kind_problem(hint, value)
        rule = f.metadata.get("range")
        if kind is not None:
            if rule is not None and typing.get_origin(hint) is None:
                kind = _range_words(hint, rule)
            raise ConfigError(f"{cls.__name__}.{f.name}", f"must be {kind}, got {value!r}")
        if rule is not None and value is not None and isinstance(value, numbers.Real) and rule.problem(value):
            number = hint if hint in (int, float) else next(
                (a for a in typing.get_args(hint) if a in (int, float)), float)
            raise ConfigError(f"{cls.__name__}.{f.name}", f"must be {_range_words(number, rule)}, got {value!r}")


class Validated:
    """Base of the config dataclasses: :func:`validate` on construction, then :meth:`check`."""

    def __post_init__(self) -> None:
        validate(self)
        self.check()

    def check(self) -> None:
        """Constraints between fields (none here); raise with :meth:`fail`."""

    def fail(self, field: str, must: str) -> typing.NoReturn:
        """Raise the :class:`ConfigError` ``<Class>.<field>: must be <must>, got <value>``."""
        raise ConfigError(f"{type(self).__name__}.{field}", f"must be {must}, got {getattr(self, field)!r}")


__all__ = ["Range", "Validated", "param", "validate"]
