"""benchmarks/_report.py: every benchmark's ``--json PATH`` writes the markdown tables it printed."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _report():
    spec = importlib.util.spec_from_file_location("_report", ROOT / "benchmarks" / "_report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


TEXT = """threads=1, median of 3

| learners | loop (s) | ratio |
|---|---|---|
| ddpg x3 | 0.696 | 2.45x |
| td3 x3 | 1.157 | 1.71x |

a note
| a | b |
|:--|--:|
| 1 | 2 |
"""


def test_tables_parses_each_markdown_table_with_its_caption():
    tables = _report().tables(TEXT)
    assert tables == [
        {"caption": "threads=1, median of 3", "columns": ["learners", "loop (s)", "ratio"],
         "rows": [["ddpg x3", "0.696", "2.45x"], ["td3 x3", "1.157", "1.71x"]]},
        {"caption": "a note", "columns": ["a", "b"], "rows": [["1", "2"]]},
    ]


def test_a_pipe_line_without_separator_is_not_a_table():
    assert _report().tables("| just | text |\nmore\n") == []


def test_run_writes_json_and_strips_the_option(tmp_path, capsys):
    report, seen = _report(), []

    def main():
        seen.append(list(argv))
        print(TEXT)

    path = tmp_path / "out" / "r.json"
    argv = ["bench.py", "--repeats", "3", "--json", str(path)]
    report.run(main, argv)
    assert seen == [["bench.py", "--repeats", "3"]]
    written = json.loads(path.read_text())
    assert written["script"] == "bench.py" and written["argv"] == ["--repeats", "3"]
    assert written["tables"][0]["rows"][1] == ["td3 x3", "1.157", "1.71x"]
    assert "ddpg x3" in capsys.readouterr().out  # still printed


def test_run_without_json_only_runs_main(tmp_path):
    calls = []
    _report().run(lambda: calls.append(1), ["bench.py"])
    assert calls == [1] and list(tmp_path.iterdir()) == []


def test_json_without_path_is_refused():
    with pytest.raises(SystemExit, match="--json needs a file path"):
        _report().run(lambda: None, ["bench.py", "--json"])


def test_every_benchmark_ends_with_run():
    scripts = sorted((ROOT / "benchmarks").glob("[a-z]*.py"))
    assert len(scripts) >= 15
    for script in scripts:
        assert script.read_text().rstrip().endswith("run(main)"), script.name
