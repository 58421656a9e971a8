"""The README's headline and docs/results.md's held-out table are what tools/heldout_table.py computes from the
saved batches in docs/data/ (no number typed by hand)."""

from __future__ import annotations

import json
import re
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
    sources, blocks = heldout_table.render(3_000_000)
    assert sources and all(p.name.startswith("b26") for p in sources)
    assert block((ROOT / "README.md").read_text(), heldout_table.MARKERS["readme"]) == blocks["readme"]
    assert block((ROOT / "docs" / "results.md").read_text(), heldout_table.MARKERS["results"]) == blocks["results"]
    figures = re.findall(r"\]\(img/([^)]+)\)", blocks["results"])
    assert figures and all((ROOT / "docs" / "img" / name).is_file() for name in figures)


def _batch(root: Path, name: str, runs: dict[tuple[str, int], list[tuple[int, float]]]) -> None:
    """A saved batch of CIM c=3 runs: (method, seed) -> [(frames, eval_phi)], none solved."""
    d = root / name
    d.mkdir()
    rows = ["method,problem,coupling,seed,frames,eval_phi,elite_mean,elite_best"]
    ends = ["method,problem,coupling,seed,end_frames,solved"]
    for (method, seed), evals in runs.items():
        rows += [f"{method},cim,3,{seed},{f},{v},{v},{v}" for f, v in evals]
        ends.append(f"{method},cim,3,{seed},{evals[-1][0]},0")
    (d / "evals.csv").write_text("\n".join(rows) + "\n")
    (d / "ends.csv").write_text("\n".join(ends) + "\n")


def test_screen_lists_a_method_whose_first_three_seeds_stay_below_the_bar_at_1m(tmp_path):
    daim = {("daim", s): [(1_000_000, 0.5 + 0.01 * s), (3_000_000, 0.6 + 0.01 * s)] for s in range(10, 15)}
    _batch(tmp_path, "b26_head", daim)
    _batch(tmp_path, "b26_base", {**{("im", s): [(1_000_000, 0.1)] for s in (10, 11, 12)},          # stopped
                                  **{("mrl", s): [(1_000_000, 0.1)] for s in (10, 12)},             # seed 11 missing
                                  ("mrl", 11): [(1_000_000, 0.35)],                                 # passes the screen
                                  **{("merl", s): [(1_000_000, 0.1)] for s in (10, 11)}})           # two seeds only
    held = heldout_table.compute(3_000_000, tmp_path)
    assert [p.name for p in held.sources] == ["b26_base", "b26_head"]
    assert list(held.table[("cim", 3)]) == ["daim"]
    assert held.stopped == {("cim", 3): {"im": {10: 0.1, 11: 0.1, 12: 0.1}}}
    assert held.waiting == {("cim", 3): {"mrl": {10: 0.1, 11: 0.35, 12: 0.1}}}  # passed the screen, no 3 M run
    assert held.daim_at_screen == {("cim", 3): {10: 0.6, 11: 0.61, 12: 0.62}}
    text = heldout_table.results_block(held)
    im_row = next(line for line in text.splitlines() if line.startswith("| `im`"))
    assert "3, stopped at 1 M" in im_row and im_row.endswith("| 3/3 |")  # daim at 1 M beats 0.1 on every seed
    assert "1.000 [1.000, 1.000]" in im_row
    assert "Stopped at the screen (seeds 10-12 all below 0.3 at 1 M): `im`" in text
    assert text.count("| `daim` |") == 1  # daim's 1 M values are the comparison, not a second row
    mrl_row = next(line for line in text.splitlines() if line.startswith("| `mrl`"))
    assert "3, at 1 M, 3 M to run" in mrl_row
    assert "Past the screen, their runs at 3 M still to come: `mrl`." in text
    missing = text.split("No held-out runs yet: ", 1)[1].split(".", 1)[0]
    assert "`merl`" in missing and "`mrl`" not in missing and "`daim`" not in missing  # merl: two seeds only


def test_ablation_rows_share_the_table_but_are_never_the_readme_rival(tmp_path):
    runs = {("daim", s): [(1_000_000, 0.5), (3_000_000, 0.6)] for s in range(10, 15)}
    runs.update({("daim_no_fire", s): [(1_000_000, 0.8), (3_000_000, 0.9)] for s in range(10, 15)})  # above daim
    runs.update({("ccea", s): [(1_000_000, 0.1), (3_000_000, 0.1)] for s in range(10, 15)})
    _batch(tmp_path, "b26_head", runs)
    held = heldout_table.compute(3_000_000, tmp_path)
    assert sorted(held.table[("cim", 3)]) == ["ccea", "daim", "daim_no_fire"]
    text = heldout_table.results_block(held)
    lines = text.splitlines()
    order = [i for i, line in enumerate(lines) if line.startswith(("| `ccea`", "| `daim_no_fire`"))]
    assert len(order) == 2 and lines[order[0]].startswith("| `ccea`")  # the baselines first
    assert "| `daim_no_fire` | 5 |" in text and "| 0/5 |" in text
    readme = heldout_table.readme_block(held.table, 3_000_000)
    assert "strongest rival `ccea`" in readme and "daim_no_fire" not in readme


def test_a_method_with_all_five_seeds_at_the_budget_is_not_screened(tmp_path):
    runs = {("daim", s): [(1_000_000, 0.5), (3_000_000, 0.6)] for s in range(10, 15)}
    runs.update({("im", s): [(1_000_000, 0.1), (3_000_000, 0.4)] for s in range(10, 15)})
    _batch(tmp_path, "b26_head", runs)
    held = heldout_table.compute(3_000_000, tmp_path)
    assert held.stopped == held.waiting == {} and sorted(held.table[("cim", 3)]) == ["daim", "im"]


def test_without_daim_runs_the_blocks_say_so_and_superseded_batches_are_not_read(tmp_path):
    _batch(tmp_path, "b26_base", {("im", s): [(1_000_000, 0.1), (3_000_000, 0.2)] for s in range(10, 13)})
    (tmp_path / "superseded").mkdir()
    _batch(tmp_path / "superseded", "b26_old", {("daim", s): [(1_000_000, 0.5), (3_000_000, 0.6)]
                                                for s in range(10, 15)})
    held = heldout_table.compute(3_000_000, tmp_path)
    assert [p.name for p in held.sources] == ["b26_base"] and "daim" not in held.table[("cim", 3)]
    assert "; `daim` has no held-out runs at 1 M yet." in heldout_table.results_block(held)
    readme = heldout_table.readme_block(held.table, 3_000_000)
    assert "- common_interest_mining, c=3: no held-out runs of `daim` at 3 M yet." in readme


def test_each_problem_at_the_budget_gets_a_profile_figure_named_under_its_table(tmp_path):
    runs = {("daim", s): [(1_000_000, 0.5), (3_000_000, 0.1 * (s - 9))] for s in range(10, 15)}
    runs.update({("ccea", s): [(1_000_000, 0.1), (3_000_000, 0.1)] for s in range(10, 15)})
    _batch(tmp_path, "b26_head", runs)
    held = heldout_table.compute(3_000_000, tmp_path)
    written = heldout_table.write_profiles(held, tmp_path)
    assert [p.name for p in written] == ["heldout_profile_cim_c3.png"] and written[0].stat().st_size > 1000
    assert "](img/heldout_profile_cim_c3.png)" in heldout_table.results_block(held)


def test_a_method_from_batches_of_two_commits_is_merged_and_the_table_says_so(tmp_path):
    _batch(tmp_path, "b26_a", {("ccea", s): [(3_000_000, 0.1)] for s in range(10, 15)})
    _batch(tmp_path, "b26_b", {("ccea", s): [(3_000_000, 0.2)] for s in range(15, 20)})
    for name, commit in (("b26_a", "aaaaaaa"), ("b26_b", "bbbbbbb")):
        (tmp_path / name / "methods.json").write_text(json.dumps({"ccea": {"algorithm": "ccea", "commit": commit,
                                                                           "overrides": {}}}))
    held = heldout_table.compute(3_000_000, tmp_path)
    assert len(held.table[("cim", 3)]["ccea"]) == 10
    assert held.notes == ("method ccea differs between b26_a and b26_b in commit: 'aaaaaaa' against 'bbbbbbb'",)
    assert "Merged although their `methods.json` differ: method ccea differs" in heldout_table.results_block(held)
