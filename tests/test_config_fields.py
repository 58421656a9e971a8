"""docs/config.md lists every leaf field of ``DAIMConfig`` once, with its default and one of the named kinds, and
its counts line is the count of its table."""

from __future__ import annotations

import dataclasses
import re
from collections import Counter
from pathlib import Path

from daim_torchrl.algorithms.daim import DAIMConfig

PAGE = Path(__file__).resolve().parents[1] / "docs" / "config.md"
KINDS = {"paper", "paper, value ours", "deviation", "baseline", "component", "execution"}


def leaves(config: type, prefix: str = "") -> dict[str, object]:
    out = {}
    for f in dataclasses.fields(config):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            out.update(leaves(type(default), f"{prefix}{f.name}."))
        else:
            out[prefix + f.name] = default
    return out


def rows() -> list[list[str]]:
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in PAGE.read_text().splitlines()
            if line.startswith("| `")]


def test_every_field_is_listed_once_with_its_default_and_a_kind():
    fields, table = leaves(DAIMConfig), rows()
    names = [r[0].strip("`") for r in table]
    assert sorted(names) == sorted(fields) and len(names) == len(set(names))
    for name, default, kind, _ in table:
        assert default == f"`{fields[name.strip('`')]!r}`", name
        assert kind in KINDS, (name, kind)


def test_the_counts_line_counts_the_table():
    counts = Counter(r[2] for r in rows())
    line = next(x for x in PAGE.read_text().splitlines() if x.startswith("Counts: "))
    stated = dict((m.group(1), int(m.group(2))) for m in re.finditer(r"([a-z][a-z, ]*?) (\d+)(?:,|\.)", line[8:]))
    assert stated == dict(counts)
    assert f"({len(rows())})" in PAGE.read_text()
