"""tools/split_batch.py keeps exactly the named methods' rows, unchanged, and refuses bad arguments."""

from __future__ import annotations

import gzip
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import split_batch  # noqa: E402


def _source(root: Path) -> Path:
    src = root / "src"
    src.mkdir()
    (src / "methods.json").write_text(json.dumps({"ccea": {"commit": "a"}, "daim": {"commit": "a"}}))
    summary = "method,problem,coupling,seed,frames,best_phi\nccea,cim,3,10,1000,0.25\ndaim,cim,3,10,1000,0.5\n"
    (src / "summary.csv.gz").write_bytes(gzip.compress(summary.encode()))
    (src / "ends.csv").write_text("method,problem,coupling,seed,end_frames,solved\ndaim,cim,3,10,1000,0\n"
                                  "ccea,cim,3,10,1000,0\n")
    return src


def test_the_named_methods_rows_are_kept_unchanged_and_nothing_else(tmp_path):
    src = _source(tmp_path)
    written = split_batch.split_batch(src, tmp_path / "dest", ["ccea"])
    dest = tmp_path / "dest"
    assert sorted(p.name for p in written) == ["ends.csv", "methods.json", "summary.csv.gz"]
    assert json.loads((dest / "methods.json").read_text()) == {"ccea": {"commit": "a"}}
    summary = gzip.decompress((dest / "summary.csv.gz").read_bytes()).decode()
    assert summary == "method,problem,coupling,seed,frames,best_phi\nccea,cim,3,10,1000,0.25\n"
    assert (dest / "ends.csv").read_text() == "method,problem,coupling,seed,end_frames,solved\nccea,cim,3,10,1000,0\n"


def test_an_unknown_method_and_an_existing_destination_are_refused(tmp_path, capsys):
    src = _source(tmp_path)
    assert split_batch.main([str(src), str(tmp_path / "d"), "--methods", "merl"]) == 2
    assert "--methods: merl not in" in capsys.readouterr().err and not (tmp_path / "d").exists()
    (tmp_path / "d").mkdir()
    with pytest.raises(FileExistsError):
        split_batch.split_batch(src, tmp_path / "d", ["ccea"])
