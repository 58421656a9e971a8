"""tools/diag_at.py (the last iteration row at or below a frame count, keys by pattern, means per method) and
tools/layouts.py (the map of each run seed)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import diag_at  # noqa: E402


def _run(root: Path, method: str, seed: int, rows: list[tuple[str, int, float, float]]) -> None:
    d = root / "runs" / method / "cm_c3" / f"seed{seed}"
    d.mkdir(parents=True)
    lines = ["kind,frames,seed,iteration,generation,diag/fire/rover/pg,diag/reach/rover/share,mainland/best_phi"]
    lines += [f"{kind},{frames},{seed},0,0,{fire},{reach},0.5" for kind, frames, fire, reach in rows]
    (d / "metrics.csv").write_text("\n".join(lines) + "\n")


def test_the_row_at_or_below_the_frames_and_the_means(tmp_path, capsys):
    _run(tmp_path, "daim", 10, [("iteration", 500, 1.0, 0.1), ("generation", 900, 9.0, 9.0),
                                ("iteration", 1000, 0.8, 0.3), ("iteration", 1500, 0.0, 0.0)])
    _run(tmp_path, "daim", 11, [("iteration", 900, 0.6, 0.5)])
    _run(tmp_path, "daim", 12, [("iteration", 2000, 0.6, 0.5)])  # no row that early: left out
    (tmp_path / "runs" / "daim" / "cm_c3" / "seed10").rename(tmp_path / "runs" / "daim" / "cm_c3" / "seed10.failed1")
    _run(tmp_path, "daim", 10, [("iteration", 500, 1.0, 0.1), ("generation", 900, 9.0, 9.0),
                                ("iteration", 1000, 0.8, 0.3), ("iteration", 1500, 0.0, 0.0)])
    out = tmp_path / "d.csv"
    assert diag_at.main([str(tmp_path), "--methods", "daim", "--frames", "1k", "--keys", "diag/fire/*",
                         "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines == ["method,problem,seed,frames,diag/fire/rover/pg", "daim,cm_c3,10,1000,0.8", "daim,cm_c3,11,900,0.6"]
    table = capsys.readouterr().out
    assert "| cm_c3 | `daim` | 2 | 900-1,000 | 0.700 |" in table and "reach" not in table
    assert diag_at.main([str(tmp_path), "--methods", "daim", "--frames", "1k", "--keys", "diag/reach/*",
                         "--seeds", "11-12"]) == 0
    assert "| cm_c3 | `daim` | 1 | 900-900 | 0.500 |" in capsys.readouterr().out


def test_bad_frames_are_refused_by_name(tmp_path, capsys):
    with pytest.raises(SystemExit):
        diag_at.main([str(tmp_path), "--methods", "daim", "--frames", "soon", "--keys", "x"])
    assert "--frames: expected a frame count" in capsys.readouterr().err
    assert diag_at.main([str(tmp_path), "--methods", "daim", "--frames", "1M", "--keys", "x"]) == 1


def test_layouts_depend_on_the_seed_only_and_the_near_pairs_are_found():
    import layouts
    import torch

    c3, c6 = layouts.layout("cim_c3", 13), layouts.layout("cim_c6", 13)
    assert all(torch.equal(c3[k], c6[k]) for k in ("position", "kind", "value"))  # the coupling draws no map
    maps = {s: layouts.layout("cim_c3", s) for s in (12, 13, 14)}
    pairs = layouts.near_pairs(maps, 5.0)
    assert [(a, b) for a, b, _ in pairs] == [(13, 14)] and 4.0 < pairs[0][2] < 5.0
    assert layouts.near_pairs(maps, 4.0) == []
    for m in maps.values():  # the distance from the world centre (50, 50), by a slow reference
        expected = [((x - 50.0) ** 2 + (y - 50.0) ** 2) ** 0.5 for x, y in m["position"].tolist()]
        assert m["distance"].tolist() == pytest.approx(expected, abs=1e-5)
        assert all(5.0 - 1e-5 <= d <= 10.0 + 1e-5 for d in expected)  # ore_distance_range
