"""The README's headline and docs/results.md's held-out table are what tools/heldout_table.py computes from the
saved batches in docs/data/ (no number typed by hand)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import heldout_table  # noqa: E402


def block(text: str, markers: tuple[str, str]) -> str:
    start, end = markers
    assert start in text and end in text, f"markers {markers} missing"
    return text.split(start, 1)[1].split(end, 1)[0].lstrip("\n")


def test_the_readme_and_results_hold_the_table_computed_from_the_saved_data():
    sources = heldout_table.batches(frames=3_000_000)
    table = heldout_table.scores(sources, 3_000_000)
    assert all(p.name.startswith("b26_") and "abl1M" not in p.name for p in sources)
    assert table, "no held-out batch with evals.csv in docs/data/"
    assert block((ROOT / "README.md").read_text(), heldout_table.MARKERS["readme"]) == \
        heldout_table.readme_block(table, 3_000_000)
    assert block((ROOT / "docs" / "results.md").read_text(), heldout_table.MARKERS["results"]) == \
        heldout_table.results_block(table, 3_000_000, sources)
