"""tools/champion_gap.py: the champion's, the elites' mean and the best elite's eval_phi at one frame count."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import champion_gap  # noqa: E402

HEADER = "method,problem,coupling,seed,frames,eval_phi,elite_mean,elite_best"


def _batch(root: Path, rows: list[str], ends: list[str]) -> Path:
    root.mkdir()
    (root / "evals.csv").write_text("\n".join([HEADER, *rows]) + "\n")
    (root / "ends.csv").write_text("\n".join(["method,problem,coupling,seed,end_frames,solved", *ends]) + "\n")
    return root


def test_values_at_the_frames_a_stopped_run_holding_its_last_and_a_short_run_left_out(tmp_path):
    batch = _batch(tmp_path / "b", [
        "daim,cim,3,10,500,0.2,0.1,0.3",
        "daim,cim,3,10,1000,0.5,0.4,0.9",   # seed 10 at 1,000 frames: its first evaluation at or past it
        "daim,cim,3,10,1500,0.0,0.0,0.0",
        "daim,cim,3,11,600,1.0,0.95,1.0",   # stopped solved at 600: holds its last past its end
        "daim,cim,3,12,700,0.7,0.7,0.7",    # ran 700 frames of a 700-frame budget: no value at 1,000
    ], ["daim,cim,3,10,1500,0", "daim,cim,3,11,600,1", "daim,cim,3,12,700,0"])
    found = champion_gap.values([batch], 1000)
    assert list(found) == [("daim", "cim", 3)]
    cols = found["daim", "cim", 3]
    assert cols == {"eval_phi": {10: 0.5, 11: 1.0}, "elite_mean": {10: 0.4, 11: 0.95},
                    "elite_best": {10: 0.9, 11: 1.0}}
    assert champion_gap.values([batch], 1000, methods=["ccea"]) == {}


def test_the_table_gives_the_gaps_and_iqms_that_stay_in_range(tmp_path, capsys):
    seeds = range(10, 15)
    champion = np.array([0.2, 0.4, 0.5, 0.6, 0.9])
    best = champion + np.array([0.0, 0.1, 0.0, 0.3, 0.05])
    rows = [f"daim,cm,3,{s},3000,{c},{c},{b}" for s, c, b in zip(seeds, champion, best, strict=True)]
    batch = _batch(tmp_path / "b", rows, [f"daim,cm,3,{s},3000,0" for s in seeds])
    assert champion_gap.main([str(batch), "--frames", "3k"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("| `daim`"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[:3] == ["`daim`", "cm c=3", "5"]
    # IQM of 5 runs: the mean of the middle 2.5 (rliable's trimmed mean): (0.5*0.4 + 0.5 + 0.5*0.6) / 2 = 0.5
    assert cells[3].startswith("0.500 [")
    for cell in cells[3:6]:
        low, high = (float(v) for v in cell.split("[")[1].rstrip("]").split(","))
        assert 0.0 <= low <= high <= 1.0
    assert cells[6:] == ["0.300", f"{np.mean(best - champion):.3f}"]


def test_no_evaluation_at_the_frames_is_an_error(tmp_path, capsys):
    batch = _batch(tmp_path / "b", ["daim,cm,3,10,500,0.1,0.1,0.1"], ["daim,cm,3,10,500,0"])
    assert champion_gap.main([str(batch), "--frames", "3M"]) == 1
    assert "no run of" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stopped:  # argparse: the usage and one error line naming --frames
        champion_gap.main([str(batch), "--frames", "lots"])
    assert stopped.value.code == 2
    assert "argument --frames: expected a frame count such as 3M or 500k, got 'lots'" in capsys.readouterr().err
