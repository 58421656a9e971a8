"""The package's module map from its imports: layers, who imports whom, file sizes (docs/architecture.md).

    python tools/import_graph.py                          # print the map
    python tools/import_graph.py --write docs/architecture.md   # replaces the generated block only

Every ``import`` / ``from ... import`` of ``daim_torchrl`` anywhere in a file counts, function bodies included
(an import inside a function to dodge a cycle is still an edge), and importing ``a.b.c`` also counts as importing
the package ``a.b`` (Python runs its ``__init__`` first). Nodes are the package's modules; a module's
layer is the length of the longest import chain below it, so layer 0 imports nothing of the package. An import
"runs back up" when it closes a cycle; ``cycles()`` lists them (there must be none, tests/test_architecture.py).
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Mapping
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Files longer than this are listed (one idea each is the rule; docs/architecture.md says which).
LONG_FILE = 400
PACKAGE = ROOT / "daim_torchrl"


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports_of(path: Path, names: Mapping[str, Path]) -> set[str]:
    """Package modules that ``path`` imports (resolved to the deepest module named; a package counts as its
    ``__init__``)."""
    tree = ast.parse(path.read_text())
    this = module_name(path)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        for target in targets:
            while target and target not in names:
                target = target.rpartition(".")[0]
            if target and target != this:
                out.add(target)
                break
    # Importing a.b.c runs a.b's __init__ first: an edge to every enclosing package (not the root package, and not
    # this module's own packages, which are running already).
    for target in list(out):
        parent = target.rpartition(".")[0]
        while parent.count("."):
            if not (this == parent or this.startswith(parent + ".")):
                out.add(parent)
            parent = parent.rpartition(".")[0]
    return out


def graph() -> dict[str, set[str]]:
    names = modules()
    return {name: imports_of(path, names) for name, path in names.items()}


def cycles(edges: Mapping[str, set[str]]) -> list[list[str]]:
    """Every elementary cycle found by a depth-first search (each reported once, from its first node)."""
    found, seen = [], set()
    state: dict[str, int] = {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):]
                key = frozenset(cycle)
                if key not in seen:
                    seen.add(key)
                    found.append([*cycle, nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node, [])
    return found


def layers(edges: Mapping[str, set[str]]) -> dict[str, int]:
    """Longest import chain below each module (requires no cycles)."""
    memo: dict[str, int] = {}

    def depth(node: str) -> int:
        if node not in memo:
            memo[node] = 1 + max((depth(d) for d in edges[node]), default=-1)
        return memo[node]

    return {node: depth(node) for node in edges}


def render(edges: Mapping[str, set[str]]) -> str:
    names = modules()
    loops = cycles(edges)
    short = lambda m: m.removeprefix("daim_torchrl.") or "daim_torchrl"  # noqa: E731
    lines = [
        "## The module map",
        "",
        "Generated from the imports by `python tools/import_graph.py --write docs/architecture.md` (every import",
        "in a file counts, function bodies included); `tests/test_architecture.py` fails when this page is out of date",
        "or when an import closes a cycle. A module's layer is the longest chain of package imports below it: layer 0",
        "imports nothing of the package, and every import points to a lower layer, so none runs back up.",
        "",
        f"{len(edges)} modules; cycles: {len(loops) if loops else 'none'}.",
        "",
    ]
    if loops:
        lines += ["Cycles (imports that run back up):", ""] + [f"- {' -> '.join(map(short, c))}" for c in loops] + [""]
        return "\n".join(lines) + "\n"
    by_layer: dict[int, list[str]] = {}
    for node, layer in layers(edges).items():
        by_layer.setdefault(layer, []).append(node)
    lines += ["| layer | module | imports (package modules) |", "|---|---|---|"]
    for layer in sorted(by_layer):
        for node in sorted(by_layer[layer]):
            deps = ", ".join(sorted(map(short, edges[node]))) or "-"
            lines.append(f"| {layer} | `{short(node)}` | {deps} |")
    big = sorted(short(n) for n, path in names.items() if len(path.read_text().splitlines()) > LONG_FILE)
    lines += ["", f"Files over {LONG_FILE} lines: " + ", ".join(f"`{m}`" for m in big) + " (the idea each holds: below)."]
    return "\n".join(lines) + "\n"


def _config_classes(package: Path) -> dict[str, list[tuple[str, str]]]:
    """``{class name: [(field, annotation source)]}`` of every ``@dataclass`` named ``*Config`` in ``package``."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and node.name.endswith("Config") and any(
                    "dataclass" in ast.unparse(d) for d in node.decorator_list):
                out[node.name] = [(item.target.id, ast.unparse(item.annotation)) for item in node.body
                                  if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)]
    return out


def _leaves(name: str, classes: Mapping[str, list[tuple[str, str]]]) -> int:
    return sum(_leaves(kind, classes) if kind in classes else 1 for _, kind in classes[name])


def sizes(package: Path = PACKAGE) -> dict[str, str]:
    """The package's sizes that say how much a reader meets: config dataclasses and fields, ``DAIMConfig``'s leaf
    fields, ``DAIM._step``'s lines, the largest class and the largest file (by lines)."""
    classes = _config_classes(package)
    step, largest = 0, (0, 0, "")
    files = []
    for path in sorted(package.rglob("*.py")):
        text = path.read_text()
        files.append((len(text.splitlines()), str(path.relative_to(package))))
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef):
                methods = sum(isinstance(b, ast.FunctionDef | ast.AsyncFunctionDef) for b in node.body)
                largest = max(largest, (node.end_lineno - node.lineno + 1, methods, f"{path.stem}.{node.name}"))
                if node.name == "DAIM":
                    step = next((b.end_lineno - b.lineno + 1 for b in node.body
                                 if isinstance(b, ast.FunctionDef) and b.name == "_step"), 0)
    lines, file = max(files)
    return {
        "config dataclasses": str(len(classes)),
        "their fields": str(sum(map(len, classes.values()))),
        "`DAIMConfig` leaf fields": str(_leaves("DAIMConfig", classes)),
        "`DAIM._step` lines": str(step),
        "largest class (lines, methods)": f"`{largest[2]}` ({largest[0]}, {largest[1]})",
        "largest file (lines)": f"`{file}` ({lines})",
    }


#: :func:`sizes` of commit 5ad8296, before the refactors that put Algorithm 2 on one screen.
BEFORE = {
    "config dataclasses": "22",
    "their fields": "252",
    "`DAIMConfig` leaf fields": "90",
    "`DAIM._step` lines": "78",
    "largest class (lines, methods)": "`mining.MiningEnv` (568, 28)",
    "largest file (lines)": "`archives.py` (869)",
}


def render_sizes() -> str:
    now = sizes()
    lines = ["", "## Sizes, before and now", "",
             "`tools.import_graph.sizes` of commit 5ad8296 (before) and of this tree (now):", "",
             "| | before | now |", "|---|---|---|"]
    lines += [f"| {key} | {BEFORE[key]} | {now[key]} |" for key in now]
    return "\n".join(lines) + "\n"


BEGIN = "<!-- generated by tools/import_graph.py: do not edit by hand -->"
END = "<!-- end of the generated block -->"


def generated_block(page: str) -> str:
    """The generated part of a page (between :data:`BEGIN` and :data:`END`), or "" if it has none."""
    if BEGIN not in page or END not in page:
        return ""
    return page.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n") + "\n"


def write(path: Path, text: str) -> None:
    """Put ``text`` between the markers of ``path`` (the rest of the page is kept), or write a new page."""
    block = f"{BEGIN}\n{text}{END}\n"
    if path.is_file() and BEGIN in (page := path.read_text()) and END in page:
        head, rest = page.split(BEGIN, 1)
        block = head + block + rest.split(END, 1)[1].lstrip("\n")
    path.write_text(block)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, help="write the map to this file instead of printing it")
    args = parser.parse_args(argv)
    text = render(graph()) + render_sizes()
    if args.write:
        write(args.write, text)
        print(f"wrote {args.write}")
    else:
        print(text, end="")
    return 1 if cycles(graph()) else 0


if __name__ == "__main__":
    sys.exit(main())
