"""docs/components.md: every Python block runs as written (each in a fresh namespace)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

PAGE = Path(__file__).resolve().parents[1] / "docs" / "components.md"
BLOCKS = re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)


def _title(block: str) -> str:
    text = PAGE.read_text()
    heading = [h for h in re.findall(r"^## (.+)$", text[: text.index(block)], flags=re.M)][-1]
    return re.sub(r"\W+", "_", heading.lower()).strip("_")


def test_the_page_has_examples():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("block", BLOCKS, ids=[_title(b) for b in BLOCKS])
def test_example_runs(block):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        exec(compile(block, str(PAGE), "exec"), {"__name__": "components_example"})
    finally:
        torch.set_num_threads(threads)
