"""The module map (docs/architecture.md) is generated from the imports and stays true: no cycles, page current."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _graph_module():
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "tools" / "import_graph.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("import_graph", module)
    spec.loader.exec_module(module)
    return module


GRAPH = _graph_module()


def test_no_import_closes_a_cycle():
    assert GRAPH.cycles(GRAPH.graph()) == []


def test_the_cycle_finder_finds_a_planted_cycle():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert GRAPH.cycles(edges) == [["a", "b", "c", "a"]]
    assert GRAPH.layers({"a": set(), "b": {"a"}, "c": {"a", "b"}}) == {"a": 0, "b": 1, "c": 2}


def test_an_import_inside_a_function_and_a_package_init_count(tmp_path):
    names = {"daim_torchrl.x": None, "daim_torchrl.pkg": None, "daim_torchrl.pkg.mod": None}
    source = tmp_path / "y.py"
    source.write_text("def f():\n    from daim_torchrl.pkg.mod import thing\n    import daim_torchrl.x\n")
    GRAPH.ROOT = tmp_path  # module_name() relative to tmp_path: y.py is "y"
    try:
        assert GRAPH.imports_of(source, names) == {"daim_torchrl.x", "daim_torchrl.pkg", "daim_torchrl.pkg.mod"}
    finally:
        GRAPH.ROOT = ROOT


def test_architecture_page_is_current():
    page = ROOT / "docs" / "architecture.md"
    block = GRAPH.generated_block(page.read_text())
    want = GRAPH.render(GRAPH.graph()) + GRAPH.render_sizes()
    assert block == want, "run: python tools/import_graph.py --write docs/architecture.md"


def test_sizes_count_config_fields_and_leaves(tmp_path):
    """``sizes`` on a hand-made package: 2 config dataclasses with 3 fields, one nested (2 + 1 = 3 leaves of
    DAIMConfig), ``DAIM._step`` of 3 lines, the largest class and file."""
    package = tmp_path / "pkg"
    package.mkdir()
    text = (
        "from dataclasses import dataclass, field\n\n\n@dataclass\nclass SubConfig:\n    x: int = 1\n    y: int = 2\n\n\n"
        "@dataclass\nclass DAIMConfig:\n    sub: SubConfig = field(default_factory=SubConfig)\n\n\n"
        "class DAIM:\n    def _step(self):\n        a = 1\n        return a\n")
    (package / "a.py").write_text(text)
    got = GRAPH.sizes(package)
    assert got["config dataclasses"] == "2" and got["their fields"] == "3"
    assert got["`DAIMConfig` leaf fields"] == "2" and got["`DAIM._step` lines"] == "3"
    assert got["largest class (lines, methods)"] == "`a.DAIM` (4, 1)" and got["largest file (lines)"] == f"`a.py` ({len(text.splitlines())})"
