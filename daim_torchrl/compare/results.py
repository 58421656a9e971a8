"""A comparison's results: ``summary.csv``, the best-phi curves with 95% CIs over seeds, the plots and ``table.md``."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from daim_torchrl.compare.plan import Plan, RunSpec, _seed_text, _show
from daim_torchrl.compare.running import run_rows
from daim_torchrl.config import leaves

#: The columns of ``summary.csv``, in this order (later code reads them by name).
SUMMARY_COLUMNS = ("method", "problem", "coupling", "seed", "frames", "best_phi", "best_phi_so_far", "mean_phi")
#: The columns of ``ends.csv``: one row per finished run, its end-of-run frames and whether ``stop_solved`` ended
#: it (then its running max, 1.0, holds to any budget).
ENDS_COLUMNS = ("method", "problem", "coupling", "seed", "end_frames", "solved")


def write_summary(path: Path, plan: Plan, finished: Sequence[RunSpec]) -> list[dict[str, Any]]:
    """``summary.csv``: :data:`SUMMARY_COLUMNS`, one row per generation of every finished run."""
    rows = []
    for spec in finished:
        for r in run_rows(spec.run_dir):
            rows.append({"method": spec.method, "problem": spec.problem.key, "coupling": spec.problem.coupling,
                         "seed": spec.seed, **r})
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(SUMMARY_COLUMNS)
        for r in rows:
            writer.writerow([_cell(r[c]) for c in SUMMARY_COLUMNS])
    os.replace(tmp, path)
    return rows


def write_ends(path: Path, finished: Sequence[RunSpec], last: Mapping[RunSpec, int], budget: int) -> Path:
    """``ends.csv``: :data:`ENDS_COLUMNS` for every finished run (``last``: its end-of-run frames)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(ENDS_COLUMNS)
        for spec in finished:
            writer.writerow([spec.method, spec.problem.key, spec.problem.coupling, spec.seed, last[spec],
                             int(last[spec] < budget)])
    os.replace(tmp, path)
    return path


def _cell(value: Any) -> str:
    if value is None:
        return ""
    return repr(float(value)) if isinstance(value, float) else str(value)


def t_quantile_975(df: int) -> float:
    """t_{0.975, df}, the two-sided 95% quantile of Student's t (scipy)."""
    from scipy.stats import t

    return float(t.ppf(0.975, df))


def t_interval(values: Sequence[float]) -> tuple[float, float]:
    """(mean, half-width) of the 95% t-interval: mean +- t_{0.975, n-1} * sd / sqrt(n); half-width nan for n < 2."""
    x = np.asarray(values, dtype=float)
    if x.size < 2:
        return (float(x.mean()) if x.size else math.nan), math.nan
    return float(x.mean()), t_quantile_975(x.size - 1) * float(x.std(ddof=1)) / math.sqrt(x.size)


def step_value(frames: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """A step curve's value at ``at``: the value of the last row with frames <= at (nan before the first)."""
    idx = np.searchsorted(frames, at, side="right") - 1
    return np.where(idx >= 0, values[np.clip(idx, 0, None)], np.nan)


def _curves(rows: Sequence[dict[str, Any]], ends: Mapping[tuple[str, str, int, int], int] | None = None
            ) -> dict[tuple[str, int], dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]]:
    """(problem, coupling) -> method -> seed -> (frames, best_phi_so_far) step curve.

    ``ends[(method, problem, coupling, seed)]``: the run's final frame count (log.txt's end-of-run line). A curve
    holds its last value until then: a DA-IM run ends with an island phase, past its last generation row.
    """
    grouped: dict = {}
    for r in rows:
        grouped.setdefault((r["problem"], r["coupling"]), {}).setdefault(r["method"], {}).setdefault(r["seed"], []).append(
            (r["frames"], r["best_phi_so_far"]))
    for (problem, coupling), methods in grouped.items():
        for method, seeds in methods.items():
            for seed, pts in seeds.items():
                end = (ends or {}).get((method, problem, coupling, seed))
                if end is not None and end > pts[-1][0]:
                    pts.append((end, pts[-1][1]))
    return {k: {m: {s: (np.array([p[0] for p in pts], float), np.array([p[1] for p in pts], float))
                    for s, pts in seeds.items()} for m, seeds in methods.items()} for k, methods in grouped.items()}


def plot_fitness(curves: Mapping[str, Mapping[int, tuple[np.ndarray, np.ndarray]]], path: Path, *, title: str,
                 budget: int, points: int = 300) -> Path:
    """Figures 3 and 4: per method the mean over seeds of best phi (running max) against frames, with the 95%
    t-interval as a band; each seed's step curve is read on a common grid (from the latest first generation to
    the earliest end, at most ``budget``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for method, seeds in curves.items():
        lo = max(f[0] for f, _ in seeds.values())
        hi = min(min(f[-1], budget) for f, _ in seeds.values())
        grid = np.linspace(lo, max(lo, hi), points)
        values = np.stack([step_value(f, v, grid) for f, v in seeds.values()])  # (seeds, points)
        stats = [t_interval(values[:, i]) for i in range(points)]
        mean = np.array([s[0] for s in stats])
        half = np.array([s[1] for s in stats])
        (line,) = ax.plot(grid, mean, label=f"{method} (n={len(seeds)})")
        if len(seeds) > 1:
            ax.fill_between(grid, mean - half, mean + half, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xlabel("frames (team-environment steps)")
    ax.set_ylabel("best phi (running max)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def milestone_label(frames: int) -> str:
    """``500000`` -> ``500 k``, ``3000000`` -> ``3 M``, ``2500`` -> ``2.5 k``."""
    for unit, size in (("M", 1e6), ("k", 1e3)):
        if frames >= size:
            return f"{frames / size:g} {unit}"
    return str(frames)


def milestone_cell(seeds: Mapping[int, tuple[np.ndarray, np.ndarray]], at: int) -> str:
    """``mean ± half-width`` of best phi (running max) at ``at`` frames over the seeds that reached it."""
    values = [float(step_value(f, v, np.array([at]))[0]) for f, v in seeds.values() if f[-1] >= at]
    values = [v for v in values if not math.isnan(v)]
    if not values:
        return ""
    mean, half = t_interval(values)
    cell = f"{mean:.3f}" if math.isnan(half) else f"{mean:.3f} ± {half:.3f}"
    return cell if len(values) == len(seeds) else f"{cell} (n={len(values)})"


def write_table(path: Path, plan: Plan, curves: Mapping[tuple[str, int], Mapping[str, Any]],
                missing: Sequence[tuple[RunSpec, str]], command: str,
                solved: Sequence[tuple[RunSpec, int]] = ()) -> Path:
    """``table.md``: the command, the methods, best phi (running max) at the milestones, the missing runs.

    ``curves``: what :func:`_curves` returns for the finished runs; ``solved``: (run, frames) of the runs that
    ``stop_solved`` ended before the budget."""
    s = plan.settings
    lines = [
        f"# Comparison `{s.name}`", "",
        "```", command, "```", "",
        f"{len(plan.runs)} runs: {', '.join(plan.methods)} on {', '.join(p.label for p in plan.problems)}, seeds "
        f"{_seed_text(s.seeds)}, {s.frames:,} frames each.", "",
        "| method | algorithm | overrides |", "|---|---|---|",
    ]
    for name, method in plan.methods.items():
        overrides = " ".join(f"{k}={_show(v)}" for k, v in leaves(method.overrides)) or "(the defaults)"
        lines.append(f"| {name} | {method.algorithm} | `{overrides}` |")
    lines += [
        "",
        "Best team phi, running maximum over generations (the paper's metric), at each frame count: mean ± the "
        "half-width of the 95% t-interval over seeds (mean ± t_{0.975, n-1} sd / sqrt(n)). A cell is empty beyond "
        "the runs' budget; `(n=k)` when only k of the finished seeds reached it.", "",
        "| method | problem | coupling | seeds | " + " | ".join(milestone_label(m) for m in s.milestones) + " |",
        "|---|---|---|---|" + "---|" * len(s.milestones),
    ]
    for problem in plan.problems:
        for name in plan.methods:
            seeds = curves.get((problem.key, problem.coupling), {}).get(name, {})
            cells = [milestone_cell(seeds, m) if seeds else "" for m in s.milestones]
            lines.append(f"| {name} | {problem.key} | {problem.coupling} | {len(seeds)}/{len(s.seeds)} | "
                         + " | ".join(cells) + " |")
    if solved:
        lines += ["", "## Runs stopped solved (`stop_solved=true`)", "",
                  "Their best team refined every ore (phi 1.0, the maximum), so their running max is 1.0 from there to "
                  "the budget, as the table and the plots show it.", ""]
        lines += [f"- {spec.title}: at {frames:,} frames" for spec, frames in solved]
    lines += ["", "## Missing runs", ""]
    if missing:
        lines += [f"- {spec.title}: {why} (`{spec.log_path}`)" for spec, why in missing]
    else:
        lines.append("None: every run finished.")
    path.write_text("\n".join(lines) + "\n")
    return path
