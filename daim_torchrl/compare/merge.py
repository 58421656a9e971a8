"""Several comparisons' saved results as one: best-phi curves, plots and a table from their ``summary.csv`` and
``ends.csv`` (``recipes/compare.py``'s outputs; ``.csv.gz`` read too), so that runs made at different times, by
different commands or on different machines, are plotted and tabled together without being rerun.

    python tools/merge_comparisons.py docs/data/b13 docs/data/glB --budget 3M --out runs/merged
"""

from __future__ import annotations

import csv
import gzip
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from daim_torchrl.compare.evals import EVAL_COLUMNS, write_stats
from daim_torchrl.compare.plan import PROBLEMS
from daim_torchrl.compare.results import (
    ENDS_COLUMNS,
    SUMMARY_COLUMNS,
    _curves,
    milestone_cell,
    milestone_label,
    plot_fitness,
)

#: (problem, coupling) -> method -> seed -> (frames, best phi running max) step curve, as ``results._curves``.
Curves = dict[tuple[str, int], dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]]


def _open_csv(directory: Path, name: str, columns: Sequence[str]) -> list[dict[str, str]] | None:
    """Rows of ``directory/name`` (or ``name.gz``); None when neither is there."""
    for path in (directory / name, directory / f"{name}.gz"):
        if path.is_file():
            raw = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
            reader = csv.DictReader(io.StringIO(raw.decode()))
            lacking = [c for c in columns if c not in (reader.fieldnames or ())]
            if lacking:
                raise ValueError(f"{path}: lacks the column(s) {lacking}; compare.py writes {list(columns)}")
            return list(reader)
    return None


def read_comparisons(directories: Sequence[Path], budget: int) -> Curves:
    """The curves of every run in ``directories`` (each a compare output: ``summary.csv`` and ``ends.csv``).

    A run's curve holds its last value to its end-of-run frames (``ends.csv``), and to ``budget`` when
    ``stop_solved`` ended it (its running max is 1.0, the maximum). A directory without ``ends.csv`` ends each
    curve at its last logged generation.

    Raises:
        FileNotFoundError: a directory has no ``summary.csv`` (named).
        ValueError: the same (method, problem, coupling, seed) in two directories (both named), or a missing column.
    """
    rows, ends, where = [], {}, {}
    for directory in map(Path, directories):
        summary = _open_csv(directory, "summary.csv", SUMMARY_COLUMNS)
        if summary is None:
            raise FileNotFoundError(f"{directory}: no summary.csv (or summary.csv.gz); is it a compare.py output?")
        runs = set()
        for r in summary:
            key = (r["method"], r["problem"], int(r["coupling"]), int(r["seed"]))
            if key in where and where[key] != directory:
                raise ValueError(f"run {key[0]} {key[1]}_c{key[2]} seed{key[3]} is in both {where[key]} and {directory}; "
                                 "merge each run once")
            runs.add(key)
            rows.append({"method": key[0], "problem": key[1], "coupling": key[2], "seed": key[3],
                         "frames": int(r["frames"]), "best_phi_so_far": float(r["best_phi_so_far"])})
        where.update(dict.fromkeys(runs, directory))
        for r in _open_csv(directory, "ends.csv", ENDS_COLUMNS) or []:
            key = (r["method"], r["problem"], int(r["coupling"]), int(r["seed"]))
            end = int(r["end_frames"])
            ends[key] = max(end, budget) if int(r["solved"]) else end
    return _curves(rows, ends)


def read_evals_of(directories: Sequence[Path], column: str = "eval_phi") -> tuple[dict, dict]:
    """Every run's evaluations (``evals.csv``, or ``.gz``) and the end frames of the runs that ``stop_solved`` ended
    (``ends.csv``) of ``directories``: ``(evals {(method, problem, coupling, seed): [(frames, value)]}, ends {run:
    end frames})``, the value from ``column`` (``eval_phi``, the champion's; ``elite_mean`` or ``elite_best``, of
    the elite teams on the same episodes). Only a solved run holds its last value past its end
    (:func:`~daim_torchrl.compare.evals.value_at`); a run of a smaller budget has no value past it."""
    evals: dict = {}
    ends: dict = {}
    for directory in map(Path, directories):
        for r in _open_csv(directory, "evals.csv", EVAL_COLUMNS) or []:
            key = (r["method"], r["problem"], int(r["coupling"]), int(r["seed"]))
            evals.setdefault(key, []).append((int(r["frames"]), float(r[column])))
        for r in _open_csv(directory, "ends.csv", ENDS_COLUMNS) or []:
            if int(r["solved"]):
                ends[(r["method"], r["problem"], int(r["coupling"]), int(r["seed"]))] = int(r["end_frames"])
    return {k: sorted(v) for k, v in evals.items()}, ends


def _first_difference(a, b, path: str = "") -> str | None:
    """The first key path where two nested dicts differ, or None."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                return f"{path}{key}"
            found = _first_difference(a[key], b[key], f"{path}{key}.")
            if found is not None:
                return found
        return None
    return None if a == b else path.rstrip(".") or "(value)"


def check_methods(directories: Sequence[Path], *, force: bool = False) -> list[str]:
    """Refuse to merge one method run on different commits or configs (``methods.json`` of each compare output).

    Returns the notes of what differs (empty when nothing does); with ``force`` the notes are returned instead of
    raising.

    Raises:
        ValueError: a method whose algorithm, overrides or commit differ between two directories (the field
            named), unless ``force``.
    """
    seen: dict[str, tuple[Path, dict]] = {}
    notes = []
    for directory in map(Path, directories):
        path = directory / "methods.json"
        if not path.is_file():
            continue
        for method, entry in json.loads(path.read_text()).items():
            if method not in seen:
                seen[method] = (directory, entry)
                continue
            first, before = seen[method]
            field = _first_difference(before, entry)
            if field is not None:
                note = (f"method {method} differs between {first} and {directory} in {field}: "
                        f"{_get(before, field)!r} against {_get(entry, field)!r}")
                if not force:
                    raise ValueError(note + " (merge anyway with --force; the table then says so)")
                notes.append(note)
    return notes


def _get(d, field: str):
    for key in field.split("."):
        if not isinstance(d, Mapping) or key not in d:
            return None
        d = d[key]
    return d


def merged_table(curves: Curves, milestones: Sequence[int], sources: Sequence[Path], command: str) -> str:
    """Markdown: the command, the sources, and best phi (running max) at ``milestones``, mean ± 95% t half-width
    over seeds, one row per (method, problem, coupling)."""
    lines = ["# Merged comparisons", "", "```", command, "```", "",
             "From: " + ", ".join(f"`{s}`" for s in sources) + ".", "",
             "Best team phi, running maximum over generations: mean ± the half-width of the 95% t-interval over seeds; "
             "`(n=k)` when only k of the seeds reached that frame count.", "",
             "| method | problem | coupling | seeds | " + " | ".join(milestone_label(m) for m in milestones) + " |",
             "|---|---|---|---|" + "---|" * len(milestones)]
    for (problem, coupling), methods in sorted(curves.items()):
        for method, seeds in methods.items():
            cells = [milestone_cell(seeds, m) for m in milestones]
            lines.append(f"| {method} | {problem} | {coupling} | {len(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def merge_comparisons(directories: Sequence[Path], out: Path, *, budget: int, milestones: Sequence[int],
                      command: str = "", methods: Sequence[str] | None = None, force: bool = False,
                      seeds: Sequence[int] | None = None) -> list[Path]:
    """Write ``fitness_<problem>_c<c>.png`` (one line per method, 95% bands) and ``table.md`` to ``out`` from the
    runs of ``directories``, and, where they hold ``evals.csv``, ``stats.md`` and ``profile_*.png`` (the champion
    on fresh episodes, rliable); ``methods``: only these, in this order (None: all, in the order first read);
    ``seeds``: only the runs of these seeds (None: all), so that methods run on more seeds compare on the same ones.

    Raises:
        ValueError: as :func:`read_comparisons`, or a method run on different commits or configs
            (:func:`check_methods`) unless ``force``.
    """
    notes = check_methods(directories, force=force)
    curves = read_comparisons(directories, budget)
    if methods is not None:
        known = {m for by_method in curves.values() for m in by_method}
        unknown = [m for m in methods if m not in known]
        if unknown:
            raise ValueError(f"methods {unknown} are in none of the comparisons; they hold {sorted(known)}")
        curves = {k: {m: v[m] for m in methods if m in v} for k, v in curves.items()}
        curves = {k: v for k, v in curves.items() if v}
    if seeds is not None:
        keep = set(seeds)
        curves = {k: {m: {s: c for s, c in v.items() if s in keep} for m, v in by_method.items()}
                  for k, by_method in curves.items()}
        curves = {k: {m: v for m, v in by_method.items() if v} for k, by_method in curves.items()}
        curves = {k: v for k, v in curves.items() if v}
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for (problem, coupling), by_method in sorted(curves.items()):
        title = f"{PROBLEMS.get(problem, problem)}, c={coupling}: best phi (running max), mean and 95% CI over seeds"
        written.append(plot_fitness(by_method, out / f"fitness_{problem}_c{coupling}.png", budget=budget, title=title))
    table = out / "table.md"
    text = merged_table(curves, milestones, list(directories), command)
    if notes:
        text += "\n**Merged despite differences** (`--force`):\n\n" + "".join(f"- {n}\n" for n in notes)
    table.write_text(text)
    evals, ends = read_evals_of(directories)
    if methods is not None:
        evals = {k: v for k, v in evals.items() if k[0] in methods}
    if seeds is not None:
        evals = {k: v for k, v in evals.items() if k[3] in set(seeds)}
    if evals:
        written += write_stats(out, evals, milestones, command=command + (" (--force)" if notes else ""), ends=ends,
                               problems=PROBLEMS)
    return [*written, table]


__all__ = ["check_methods", "merge_comparisons", "merged_table", "read_comparisons", "read_evals_of"]
