"""docs/algorithm.md names, for every line of the paper, the code that runs it: each named function, class,
method or attribute must exist (an import of each, so a rename without the doc fails here)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

import daim_torchrl

DOC = Path(__file__).resolve().parents[1] / "docs" / "algorithm.md"
_NAME = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*(\(\))?$")


def _modules() -> dict[str, object]:
    out = {}
    for info in pkgutil.walk_packages(daim_torchrl.__path__, "daim_torchrl."):
        out[info.name] = importlib.import_module(info.name)
    return out


MODULES = _modules()


def _has(obj, attr: str) -> bool:
    """``attr`` of a class or module: a member, a dataclass field, or an instance attribute set as ``self.attr``."""
    if hasattr(obj, attr) or attr in getattr(obj, "__dataclass_fields__", {}):
        return True
    if inspect.isclass(obj):
        for klass in obj.__mro__:
            try:
                source = inspect.getsource(klass)
            except (OSError, TypeError):
                continue
            if re.search(rf"self\.{attr}\b\s*(:[^=]*)?=", source):
                return True
    return False


def resolve(name: str, module_hint: str | None) -> bool:
    """Whether a dotted ``name`` of the doc exists: as ``daim_torchrl.<module>.<attr...>``, relative to the
    section's module, or as a top-level name of some module of the package."""
    parts = name.removesuffix("()").split(".")
    starts = []
    for k in range(len(parts), 0, -1):  # the longest module prefix
        mod = MODULES.get("daim_torchrl." + ".".join(parts[:k]))
        if mod is not None:
            starts.append((mod, parts[k:]))
            break
    if module_hint is not None:
        starts.append((MODULES[module_hint], parts))
    starts += [(mod, parts) for mod in MODULES.values() if parts[0] in vars(mod)]
    for obj, rest in starts:
        ok = True
        for attr in rest:
            if not _has(obj, attr):
                ok = False
                break
            obj = getattr(obj, attr, None)
            if obj is None:  # an instance attribute or a field without a default: nothing deeper to check
                ok = attr is rest[-1]
                break
        if ok:
            return True
    return False


def rows() -> list[tuple[str, str | None, str, list[str]]]:
    """(section, its module, paper line, names in the "implemented by" column) of every table row."""
    out, section, hint = [], "", None
    for line in DOC.read_text().splitlines():
        if line.startswith("## "):
            section = line[3:]
            found = re.search(r"\(`([\w/]+)\.py`\)", line)
            hint = "daim_torchrl." + found[1].replace("/", ".") if found else None
        elif line.startswith("|") and not set(line) <= set("|- "):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if cells[-1] in ("implemented by", ""):
                continue
            names = []
            for token in re.findall(r"`([^`]+)`", cells[-1]):
                token = token.split(": ")[-1]  # `envs/mining.py: MiningEnv._observe`
                is_file = re.search(r"\.(png|gif|csv|md|py|json|pt)$", token)
                if _NAME.match(token) and not is_file and ("." in token or token[0].isupper()):
                    names.append(token)
            out.append((section, hint, cells[0], names))
    return out


ROWS = rows()


def test_the_map_covers_every_algorithm_line():
    sections = {s for s, *_ in ROWS}
    assert {"Algorithm 1: ES gradient step (`es.py`)", "Algorithm 2: DA-IM (`algorithms/daim.py`)",
            "Algorithm 3: Mainland (`mainland.py`)", "Algorithm 4: Island (`island/island.py`)"} <= sections
    algorithm3 = [line for s, _, line, _ in ROWS if s.startswith("Algorithm 3")]
    assert algorithm3 == ["2", "3", "4", "5", "6-7", "8", "9", "10-11"]


@pytest.mark.parametrize(("section", "hint", "line", "names"), ROWS, ids=[f"{s[:11]}-{line}" for s, _, line, _ in ROWS])
def test_every_named_function_exists(section, hint, line, names):
    if section.startswith("Algorithm"):
        assert names, f"{section} line {line} names no function"
    missing = [n for n in names if not resolve(n, hint)]
    assert not missing, f"{section} line {line}: {missing} not found in daim_torchrl"


def test_the_resolver_rejects_a_name_that_does_not_exist():
    assert resolve("operators.select_parents", None) and resolve("Mainland.elites", "daim_torchrl.mainland")
    assert not resolve("operators.no_such_function", None)
    assert not resolve("Mainland.no_such_attribute", "daim_torchrl.mainland")


def test_daim_step_runs_algorithm_2_s_lines_in_order():
    """``DAIM._step``'s statements carry their line of Algorithm 2 (``# line N``) and appear in the paper's order,
    10 to 15, each once, in at most 30 lines."""
    from daim_torchrl.algorithms.daim import DAIM

    source = inspect.getsource(DAIM._step)
    lines = [int(m.group(1)) for m in re.finditer(r"# lines? (\d+)", source)]
    assert lines == [11, 10, 11, 12, 13, 14], lines  # line 11 begun beside line 10 under schedule="parallel"
    assert len(source.splitlines()) <= 30
