"""Config dataclasses <-> plain dicts (what hydra/YAML gives), with errors that name the bad field.

Defaults live in the dataclasses; recipes register ``to_dict(DefaultConfig())`` as hydra's schema so every key
can be overridden from the command line. :func:`from_dict` checks every value against its field's type hint
and the dataclass's own validation, and reports the first bad one as a :class:`ConfigError` whose message is one
line: ``env.coupling: must be an integer >= 1, got 0``. Presets are override dicts applied by
:func:`apply_overrides`; :func:`field_docs` reads the field docstrings for ``--help``.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import inspect
import itertools
import re
import textwrap
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

#: A decimal float literal (``1e-3``, ``-2.5E+4``, ``.5``): hydra and YAML 1.1 pass exponents without a dot as strings.
_FLOAT_LITERAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")

T = TypeVar("T")


#: A frame count with an optional suffix: ``3000000``, ``3M``, ``2.5M``, ``500k``.
_FRAMES = re.compile(r"\s*(\d+(?:\.\d+)?)\s*([kKmM]?)\s*")


def parse_frames(key: str, text: str) -> int | None:
    """``"3M"`` -> 3_000_000, ``"500k"`` -> 500_000, ``"2.5M"``, ``"60000"``; None: not a frame count.

    Raises:
        ConfigError: a count that is not a whole number of frames (``"1.5k5"`` is None, ``"0.0005k"`` raises).
    """
    match = _FRAMES.fullmatch(text)
    if not match:
        return None
    value = float(match[1]) * {"": 1, "k": 1e3, "m": 1e6}[match[2].lower()]
    if value != int(value):
        raise ConfigError(key, f"expected a whole number of frames, got {text!r}")
    return int(value)


class ConfigError(ValueError):
    """A bad config value, named by its dotted field path (``island.es.sigma``).

    ``str(err)`` is one line, ``"<field>: <message>"``, fit to print as is instead of a traceback.

    Examples:
        >>> str(ConfigError("seed", "expected an integer, got 'abc'"))
        "seed: expected an integer, got 'abc'"
        >>> ConfigError("coupling", "must be >= 1").within("env").field
        'env.coupling'
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)

    def within(self, prefix: str) -> ConfigError:
        """The same error for a field one level down: ``prefix.field``."""
        prefix = prefix.rstrip(".")
        field = f"{prefix}.{self.field}" if prefix and self.field else prefix or self.field
        return ConfigError(field, self.message)

    def __reduce__(self):
        return type(self), (self.field, self.message)


def to_dict(obj: Any) -> Any:
    """Dataclass tree -> nested dict of plain values (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def from_dict(cls: type[T], data: Mapping[str, Any] | None, *, path: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; missing keys take the dataclass defaults.

    A nested dict fills its missing keys from the enclosing field's default (``IslandConfig.es``'s centred ranks
    and antithetic pairs survive ``{"es": {"num_perturbations": 8}}``), as :func:`apply_overrides` and the
    recipes' hydra schema do.

    Every value is checked against its field's type hint (``int``, ``float``, ``bool``, ``str``,
    ``Literal[...]``, ``tuple[...]``, ``X | None``, nested dataclasses) before the dataclass is built; ints are
    accepted for floats, nothing else is coerced (a bool is not an int, ``2.5`` is not an int).

    Args:
        cls: the dataclass to build.
        data: its fields as plain values (nested dicts for nested dataclasses).
        path: dotted prefix of ``cls`` in the whole config (``"island.es."``), used in error messages.

    Raises:
        ConfigError: a key that is not a field of ``cls``, a value of the wrong type, or a value that the
            dataclass's own validation rejects, named by its full dotted path.
    """
    if data is not None and not isinstance(data, Mapping):
        raise ConfigError(path.rstrip("."), f"expected a mapping of {cls.__name__} fields, got {data!r}")
    data = dict(data or {})
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields), key=str)
    if unknown:
        where = path.rstrip(".") or "the top level"
        also = f" (also unknown: {', '.join(f'{path}{k}' for k in unknown[1:])})" if len(unknown) > 1 else ""
        raise ConfigError(f"{path}{unknown[0]}", f"unknown key{also}; allowed under {where}: {', '.join(sorted(fields))}")
    hints = typing.get_type_hints(cls)
    kwargs = {name: _convert(hints[name], _onto_default(fields[name], value), f"{path}{name}")
              for name, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:
        own = f"{cls.__name__}."
        if err.field.startswith(own):  # the dataclass's own validation names the class: name the path instead
            raise ConfigError(f"{path}{err.field[len(own):]}", err.message) from None
        raise err.within(path) from None
    except (TypeError, ValueError) as err:
        raise _field_error(str(err), cls, fields, path) from None


def _onto_default(f: dataclasses.Field, value: Any) -> Any:
    """A mapping given for a nested-dataclass field, its missing keys filled from that field's own default.

    ``IslandConfig.es`` defaults to ``ESConfig(rank_normalize=True, antithetic=True)``: ``{"num_perturbations": 8}``
    keeps those two, where ``ESConfig(num_perturbations=8)`` would reset them to ESConfig's defaults.
    """
    if not isinstance(value, Mapping):
        return value
    if f.default is not dataclasses.MISSING:
        default = f.default
    elif f.default_factory is not dataclasses.MISSING:
        default = f.default_factory()
    else:
        return value
    return merge(to_dict(default), value) if dataclasses.is_dataclass(default) else value


def apply_overrides(cfg: T, overrides: Mapping[str, Any]) -> T:
    """A new config: ``cfg`` with the leaves named in ``overrides`` (nested dicts) replaced, the rest kept.

    A nested dict changes only the fields it names (``{"island": {"es": {"num_perturbations": 8}}}`` keeps the
    island's other ES settings); a dataclass value replaces that whole sub-config. Validated by
    :func:`from_dict`, so an unknown or bad key raises :class:`ConfigError`.
    """
    return from_dict(type(cfg), merge(to_dict(cfg), to_dict(overrides)))


def check_device(value: Any, field: str = "device") -> str:
    """Check that ``value`` names a device torch can use here; returns it unchanged.

    Raises:
        ConfigError: not a device string, an unknown device type, or CUDA/MPS (or a CUDA index) that this
            machine does not have; the message lists the devices that are available.
    """
    import torch

    available = available_devices()
    if not isinstance(value, str):
        raise ConfigError(field, f"expected a device string ({', '.join(available)}), got {value!r}")
    try:
        device = torch.device(value)
    except (RuntimeError, ValueError):
        raise ConfigError(field, f"unknown device {value!r}; available here: {', '.join(available)}") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = "torch is built without CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
            raise ConfigError(field, f"{value!r} is not available ({why}); available here: {', '.join(available)}")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(field, f"{value!r} is not available; available here: {', '.join(available)}")
    elif device.type == "mps":
        if not torch.backends.mps.is_available():
            raise ConfigError(field, f"{value!r} is not available; available here: {', '.join(available)}")
    elif device.type != "cpu":
        raise ConfigError(field, f"device type {device.type!r} is not supported; available here: {', '.join(available)}")
    return value


def available_devices() -> list[str]:
    """The device strings :func:`check_device` accepts on this machine (``cpu``, ``cuda``, ``cuda:0``, ...)."""
    import torch

    out = ["cpu"]
    if torch.cuda.is_available():
        out += ["cuda", *(f"cuda:{i}" for i in range(torch.cuda.device_count()))]
    if torch.backends.mps.is_available():
        out.append("mps")
    return out


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of dataclass ``cls``: dotted field name -> text, nested dataclasses included.

    A field's docstring is the string literal right after it in the class body (as CleanRL's ``Args``).
    Fields without one are left out. Inherited fields are read from the base class that defines them.

    Examples:
        >>> from daim_torchrl.algorithms import DAIMConfig
        >>> field_docs(DAIMConfig)["env.coupling"]
        'c, agents of a class needed at an ore (paper: 3 and 6).'
    """
    out: dict[str, str] = {}
    own = _own_field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in own:
            out[f.name] = own[f.name]
        hint = _strip_optional(hints.get(f.name))
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            out.update({f"{f.name}.{k}": v for k, v in field_docs(hint).items()})
    return out


# ---------------------------------------------------------------------------------------------------- helpers
def _own_field_docs(cls: type) -> dict[str, str]:
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):
            continue
        body = next((n.body for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == klass.__name__), [])
        for node, nxt in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def merge(*trees: Mapping[str, Any]) -> dict[str, Any]:
    """Nested dicts merged left to right: a later tree's leaves replace earlier ones, sub-dicts merge key by key.

    The result shares no mutable value with the inputs (leaves are deep-copied).

    Examples:
        >>> merge({"island": {"es_steps": 5, "num_updates": 100}}, {"island": {"es_steps": 2}})
        {'island': {'es_steps': 2, 'num_updates': 100}}
    """
    out: dict[str, Any] = {}
    for tree in trees:
        for key, value in tree.items():
            if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
                out[key] = merge(out[key], value)
            else:
                out[key] = copy.deepcopy(value)
    return out


def leaves(tree: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """``(dotted name, value)`` of every leaf of a nested dict (an empty sub-dict is a leaf).

    Examples:
        >>> leaves({"mainland": {"num_elites": 5}, "generations": 10})
        [('mainland.num_elites', 5), ('generations', 10)]
    """
    out = []
    for key, value in tree.items():
        if isinstance(value, Mapping) and value:
            out += leaves(value, f"{prefix}{key}.")
        else:
            out.append((f"{prefix}{key}", value))
    return out


def _strip_optional(hint: Any) -> Any:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return hint


_LEADING_FIELD = re.compile(r"^(?:[A-Z]\w*\.)?([a-z_]\w*)(?::\s*|\s+)(.*)$", re.DOTALL)


def _field_error(message: str, cls: type, fields: Mapping[str, Any], path: str) -> ConfigError:
    """A dataclass's own ``ValueError`` as a ConfigError: "[Cls.]field must be ..." -> "path.field: must be ..."."""
    message = " ".join(message.split())
    match = _LEADING_FIELD.match(message)
    if match and match.group(1) in fields:
        return ConfigError(f"{path}{match.group(1)}", match.group(2))
    return ConfigError(path.rstrip(".") or cls.__name__, message)


_TYPE_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if hint in _TYPE_NAMES:
        return _TYPE_NAMES[hint]
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(hint))
    if origin in (typing.Union, types.UnionType):
        parts = [_describe(a) for a in typing.get_args(hint) if a is not type(None)]
        if type(None) in typing.get_args(hint):
            parts.append("null")
        return " or ".join(parts)
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0])}s"
        return f"a list of {len(args)} values ({', '.join(_describe(a) for a in args)})"
    if dataclasses.is_dataclass(hint):
        return f"a mapping of {hint.__name__} fields"
    return getattr(hint, "__name__", repr(hint))


def _convert(hint: Any, value: Any, path: str) -> Any:
    """Check ``value`` against ``hint`` (converting int -> float and list -> tuple); ConfigError if it does not fit."""
    origin = typing.get_origin(hint)
    if hint is Any or hint is object:
        return value
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if isinstance(value, hint):
            return value
        if isinstance(value, Mapping):
            return from_dict(hint, value, path=path + ".")
        raise ConfigError(path, f"expected {_describe(hint)}, got {value!r}")
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        for arg in (a for a in args if a is not type(None)):
            try:
                return _convert(arg, value, path)
            except ConfigError as err:
                if err.field != path:  # a bad value inside a nested config or list: report that one
                    raise
        raise ConfigError(path, f"expected {_describe(hint)}, got {value!r}")
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if any(value == a and type(value) is type(a) for a in allowed):
            return value
        raise ConfigError(path, f"expected {_describe(hint)}, got {value!r}")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple) or (not (len(args) == 2 and args[1] is Ellipsis) and len(value) != len(args)):
            raise ConfigError(path, f"expected {_describe(hint)}, got {value!r}")
        items = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        return tuple(_convert(h, v, f"{path}[{i}]") for i, (h, v) in enumerate(zip(items, value, strict=True)))
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str) and _FLOAT_LITERAL.fullmatch(value.strip()):  # YAML 1.1 reads `1e-3` as a string
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
        if isinstance(value, int | float) and not isinstance(value, bool):  # hydra parses `name=2024` as an int
            return str(value)
    else:
        return value
    raise ConfigError(path, f"expected {_describe(hint)}, got {value!r}")


__all__ = ["ConfigError", "apply_overrides", "available_devices", "check_device", "field_docs", "from_dict", "parse_frames", "to_dict"]
