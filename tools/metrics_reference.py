"""The metrics reference page, generated from ``daim_torchrl.metric_names``: every logged key, its meaning, its x axis.

    python tools/metrics_reference.py                                  # print the page
    python tools/metrics_reference.py --write docs/metrics_reference.md

One table per family (``metric_names.FAMILIES``): key pattern, the rows that carry it, the algorithms, the meaning
(and the option it needs, where the defaults do not log it). ``tests/test_metric_names.py`` fails when the page in
docs/ is not what this prints.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from daim_torchrl.logging import ROW_KINDS
from daim_torchrl.metric_names import ALGORITHM_NAMES, FAMILIES, METRICS, PLACEHOLDERS, MetricDoc

COMMAND = "python tools/metrics_reference.py --write docs/metrics_reference.md"

_KINDS = {
    "generation": "one mainland generation inside an iteration (DA-IM and IM, whose iterations run N generations)",
    "iteration": "one `Algorithm.step` (a DA-IM or IM iteration; one generation of CCEA or MERL; one round of "
                 "episodes and updates of MRL or the learners' team)",
    "eval": "the run's elite teams scored on fresh episodes (`evaluation.ChampionEval`, every `eval_every` frames "
            "and at the end; its episodes are not counted in `frames`)",
}


def _cell(text: str) -> str:
    if "|" in text or "\n" in text:
        raise ValueError(f"a table cell cannot hold '|' or a line break: {text!r}")
    return text


def _row(doc: MetricDoc) -> str:
    algorithms = "all" if set(doc.algorithms) == set(ALGORITHM_NAMES) else ", ".join(doc.algorithms)
    meaning = doc.meaning + (f" **Only with** {doc.condition}." if doc.condition else "")
    return f"| `{doc.pattern}` | {', '.join(doc.rows)} | {algorithms} | {_cell(meaning)} |"


def render() -> str:
    """The page, Markdown."""
    if tuple(_KINDS) != ROW_KINDS:
        raise ValueError(f"row kinds {ROW_KINDS} but the page explains {tuple(_KINDS)}")
    lines = [
        "# Metrics reference",
        "",
        f"<!-- Generated from daim_torchrl/metric_names.py by `{COMMAND}`: edit the module, not this page. -->",
        "",
        "Every key a run logs: one row of a table per key pattern. **The x axis of every row is its `frames` "
        "column**: every env step of every rollout the run plays (mainland teams, learners, islands, ES "
        "candidates, products' evaluations; one frame = one step of one team's episode), counted for every "
        "method alike, as paper 4.4.3 compares methods against environment steps. "
        "The `kind` column says what a row is:",
        "",
        *(f"- `{kind}`: {text};" for kind, text in _KINDS.items()),
        "- (`media`, in the tables: images and videos that only W&B and TensorBoard receive.)",
        "",
        "A key missing from a row is an empty cell of `metrics.csv` (how rows are written: [logging.md](logging.md); "
        "formulas: [metrics.md](metrics.md)). Placeholders stand for one path segment each:",
        "",
        *(f"- `{name}`: {text}." for name, (_, text) in PLACEHOLDERS.items()),
        "",
        "Algorithms: " + ", ".join(f"`{a}`" for a in ALGORITHM_NAMES) + " (`all`: every one). **Only with** names "
        "the option a key needs where a run with the defaults does not log it. In Python, "
        "`daim_torchrl.metric_names.describe(key)` returns a key's entry.",
    ]
    for family, (heading, note) in FAMILIES.items():
        docs = [doc for doc in METRICS if doc.family == family]
        if not docs:
            raise ValueError(f"family {family!r} has no pattern")
        lines += ["", f"## {heading}", ""]
        if note:
            lines += [note, ""]
        lines += ["| key | rows | algorithms | meaning |", "|---|---|---|---|", *map(_row, docs)]
    unlisted = [doc.pattern for doc in METRICS if doc.family not in FAMILIES]
    if unlisted:
        raise ValueError(f"patterns of no family in metric_names.FAMILIES: {unlisted}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, metavar="PATH", help="write the page there instead of printing it")
    args = parser.parse_args(argv)
    page = render()
    if args.write is None:
        sys.stdout.write(page)
    else:
        args.write.write_text(page)
        print(f"wrote {args.write} ({len(METRICS)} key patterns)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
