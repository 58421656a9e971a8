"""``--json PATH`` for every benchmark: the markdown tables it prints, written as JSON as well.

Each script ends with ``run(main)``. Without ``--json`` that is ``main()``. With it, ``run`` takes ``--json PATH``
off the command line before ``main`` parses it, copies everything ``main`` prints, and writes::

    {"script": "learner_update.py", "argv": [...], "tables": [{"caption": ..., "columns": [...], "rows": [[...]]}],
     "output": "<all printed text>"}

``tables`` holds every markdown table of the output in order (:func:`tables`), its cells as printed (strings);
``caption`` is the last non-empty line printed before the table.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
from collections.abc import Callable
from pathlib import Path

HELP = "  --json PATH           also write the printed tables as JSON to PATH (benchmarks/_report.py)"


def _cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def tables(text: str) -> list[dict]:
    """Every markdown table in ``text``: ``{"caption", "columns", "rows"}``, rows as lists of cell strings."""
    out, caption, current = [], "", None
    lines = text.splitlines()
    for i, line in enumerate(lines):
        stripped = line.strip()
        is_row = stripped.startswith("|") and stripped.endswith("|")
        if is_row and current is None:
            following = lines[i + 1].strip() if i + 1 < len(lines) else ""
            if following.startswith("|") and set(following.replace("|", "").strip()) <= set("-: "):
                current = {"caption": caption, "columns": _cells(stripped), "rows": []}
                continue
        if is_row and current is not None:
            if set(stripped.replace("|", "").strip()) <= set("-: "):
                continue  # the separator row
            current["rows"].append(_cells(stripped))
            continue
        if current is not None:
            out.append(current)
            current = None
        if stripped:
            caption = stripped
    if current is not None:
        out.append(current)
    return out


class _Tee(io.TextIOBase):
    def __init__(self, stream) -> None:
        self.stream, self.copy = stream, io.StringIO()

    def write(self, text: str) -> int:
        self.copy.write(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


def run(main: Callable[[], object], argv: list[str] | None = None) -> None:
    """Run a benchmark's ``main``; with ``--json PATH`` in ``argv`` (default ``sys.argv``), also write its tables.

    Raises:
        SystemExit: ``--json`` without a path.
    """
    argv = sys.argv if argv is None else argv
    if "-h" in argv or "--help" in argv:
        try:
            main()
        finally:
            print(HELP)
    if "--json" not in argv:
        main()
        return
    at = argv.index("--json")
    if at + 1 >= len(argv) or argv[at + 1].startswith("-"):
        raise SystemExit("--json needs a file path, e.g. --json out.json")
    path = Path(argv[at + 1])
    del argv[at : at + 2]
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        main()
    text = tee.copy.getvalue()
    report = {"script": Path(argv[0]).name, "argv": argv[1:], "tables": tables(text), "output": text}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {path}")
