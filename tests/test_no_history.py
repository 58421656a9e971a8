"""The package says what the code does today: no issue numbers in its sources, the recipes or any ``--help`` page
(history and measurements live in docs/notebook.md, docs/deviations.md and CHANGELOG.md)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import daim_torchrl
from daim_torchrl import compare
from daim_torchrl.recipe import RECIPES, help_text

ROOT = Path(__file__).resolve().parents[1]
ISSUE = re.compile(r"\bissues?\s*#?\d+", re.IGNORECASE)


def _hits(text: str) -> list[str]:
    return [m.group(0) for m in ISSUE.finditer(text)]


def test_the_pattern_finds_what_it_should():
    assert _hits("the fix of issue 11; Issue #14 and issues 3") == ["issue 11", "Issue #14", "issues 3"]
    assert _hits("an issue with 3 agents, tissue 4") == []


def test_no_issue_numbers_in_the_package_or_the_recipes():
    files = [*Path(daim_torchrl.__file__).parent.rglob("*.py"), *(ROOT / "recipes").rglob("*.py"),
             *(ROOT / "recipes").rglob("*.yaml")]
    assert len(files) > 50
    found = {str(f.relative_to(ROOT)): _hits(f.read_text()) for f in files}
    assert {f: h for f, h in found.items() if h} == {}


@pytest.mark.parametrize("algorithm", sorted({algorithm for algorithm, _ in RECIPES.values()}))
def test_no_issue_numbers_in_help(algorithm):
    text = help_text(algorithm)
    assert len(text) > 200
    assert _hits(text) == []


def test_no_issue_numbers_in_compare_help():
    assert _hits(compare.help_text()) == []
