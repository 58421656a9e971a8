"""Copy some methods' rows of a saved batch into a batch of their own (the other methods' runs were superseded).

    python tools/split_batch.py docs/data/superseded/b26_cim_c3 docs/data/b26_ccea_cim_c3 --methods ccea

Reads ``<src>/summary.csv`` (or ``.gz``), ``ends.csv``, ``evals.csv`` and ``methods.json``, keeps the rows and
entries whose method is named, and writes them unchanged to ``<dest>/`` (``summary.csv.gz`` compressed as the source
was); ``tools/merge_comparisons.py <dest>`` then makes its ``table.md`` and ``stats.md``. Refuses a ``dest`` that
exists and a method the batch does not hold.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import json
import sys
from pathlib import Path

TABLES = ("summary.csv", "ends.csv", "evals.csv")


def _read(path: Path) -> str | None:
    if path.is_file():
        return path.read_text()
    packed = path.with_name(path.name + ".gz")
    return gzip.decompress(packed.read_bytes()).decode() if packed.is_file() else None


def _keep(text: str, methods: set[str]) -> str:
    rows = list(csv.reader(io.StringIO(text)))
    column = rows[0].index("method")
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows([rows[0]] + [r for r in rows[1:] if r[column] in methods])
    return out.getvalue()


def split_batch(src: Path, dest: Path, methods: list[str]) -> list[Path]:
    """Write the rows of ``methods`` from batch ``src`` into the new directory ``dest``; return the files written.

    Raises:
        FileExistsError: ``dest`` exists.
        ValueError: a method that ``src/methods.json`` does not name.
    """
    entries = json.loads((src / "methods.json").read_text())
    missing = [m for m in methods if m not in entries]
    if missing:
        raise ValueError(f"--methods: {', '.join(missing)} not in {src / 'methods.json'} "
                         f"(it holds {', '.join(sorted(entries))})")
    dest.mkdir(parents=True, exist_ok=False)
    written = [dest / "methods.json"]
    (dest / "methods.json").write_text(json.dumps({m: entries[m] for m in methods}, indent=1, sort_keys=True) + "\n")
    for name in TABLES:
        text = _read(src / name)
        if text is None:
            continue
        kept = _keep(text, set(methods))
        if (src / name).is_file():
            (dest / name).write_text(kept)
            written.append(dest / name)
        else:
            (dest / f"{name}.gz").write_bytes(gzip.compress(kept.encode(), mtime=0))
            written.append(dest / f"{name}.gz")
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("src", type=Path)
    parser.add_argument("dest", type=Path)
    parser.add_argument("--methods", required=True, help="comma-separated method names to keep")
    args = parser.parse_args(argv)
    try:
        written = split_batch(args.src, args.dest, [m for m in args.methods.split(",") if m])
    except (ValueError, FileExistsError) as err:
        print(f"split_batch: {err}", file=sys.stderr)
        return 2
    print("\n".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
