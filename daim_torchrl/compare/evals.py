"""A comparison's headline metric: each run's champion scored on fresh episodes (``eval_phi``), with rliable's
statistics.

Every run logs ``eval`` rows (``evaluation.ChampionEval``: its elite teams on fresh episodes, every
``eval_every`` frames and at the end). :func:`write_evals` gathers them into ``evals.csv``; the value of a run at
a milestone m is its first evaluation at or past m (the champion of the iteration that crossed m), and a run
that ended early by ``stop_eval_phi`` holds its last evaluation to any later milestone. :func:`write_stats`
writes ``stats.md`` (per problem and milestone: the IQM and mean of ``eval_phi`` over seeds with stratified
bootstrap 95% intervals; the probability that each method improves on each other at the last milestone) and
one performance-profile figure per problem (``profile_<problem>.png``: the fraction of runs whose final
``eval_phi`` is at least tau).
"""

from __future__ import annotations

import csv
import math
import os
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from daim_torchrl.compare.plan import RunSpec
from daim_torchrl.compare.results import milestone_label
from daim_torchrl.compare.stats import iqm_and_mean, performance_profile, probability_of_improvement
from daim_torchrl.logging import METRICS_CSV, read_metrics

#: The columns of ``evals.csv``: one row per evaluation of every finished run.
EVAL_COLUMNS = ("method", "problem", "coupling", "seed", "frames", "eval_phi", "elite_mean", "elite_best")

#: (method, problem key, coupling, seed) -> [(frames, eval_phi)] in frame order.
Evals = Mapping[tuple[str, str, int, int], Sequence[tuple[int, float]]]


def run_evals(run_dir: Path) -> list[dict[str, float]]:
    """The ``eval`` rows of a run's ``metrics.csv``: frames, eval_phi, elite_mean, elite_best."""
    path = run_dir / METRICS_CSV
    rows = read_metrics(path) if path.exists() else []
    return [{"frames": int(r["frames"]), "eval_phi": r["eval/phi"], "elite_mean": r.get("eval/elite_mean"),
             "elite_best": r.get("eval/elite_best")} for r in rows if r["kind"] == "eval" and "eval/phi" in r]


def write_evals(path: Path, finished: Sequence[RunSpec]) -> Evals:
    """``evals.csv`` of every finished run; returns the evaluations by run."""
    out: dict[tuple[str, str, int, int], list[tuple[int, float]]] = {}
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(EVAL_COLUMNS)
        for spec in finished:
            key = (spec.method, spec.problem.key, spec.problem.coupling, spec.seed)
            rows = run_evals(spec.run_dir)
            out[key] = [(r["frames"], r["eval_phi"]) for r in rows]
            for r in rows:
                writer.writerow([*key, r["frames"], *(("" if r[c] is None else f"{r[c]:.6f}")
                                                      for c in ("eval_phi", "elite_mean", "elite_best"))])
    os.replace(tmp, path)
    return out


def read_evals(path: Path) -> Evals:
    """``evals.csv`` back into :data:`Evals`."""
    out: dict[tuple[str, str, int, int], list[tuple[int, float]]] = defaultdict(list)
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            key = (row["method"], row["problem"], int(row["coupling"]), int(row["seed"]))
            out[key].append((int(row["frames"]), float(row["eval_phi"])))
    return {k: sorted(v) for k, v in out.items()}


def value_at(evals: Sequence[tuple[int, float]], milestone: int, *, end: int | None = None) -> float | None:
    """A run's ``eval_phi`` at ``milestone``: its first evaluation at or past it; past its last evaluation, the
    last one when the run ended early (``end`` < milestone: stopped by ``stop_eval_phi``), else None."""
    for frames, phi in evals:
        if frames >= milestone:
            return phi
    if evals and end is not None and end < milestone:
        return evals[-1][1]
    return None


def milestone_scores(evals: Evals, milestones: Sequence[int], ends: Mapping | None = None
                     ) -> dict[tuple[str, int], dict[str, dict[int, np.ndarray]]]:
    """(problem key, coupling) -> method -> milestone -> (seeds,) eval_phi of the runs that reached it."""
    out: dict = defaultdict(lambda: defaultdict(dict))
    by_group: dict = defaultdict(lambda: defaultdict(list))
    for (method, key, coupling, seed), runs in evals.items():
        by_group[key, coupling][method].append((seed, runs))
    for group, methods in by_group.items():
        for method, runs in methods.items():
            for m in milestones:
                values = [value_at(r, m, end=None if ends is None else ends.get((method, *group, seed)))
                          for seed, r in sorted(runs)]
                values = [v for v in values if v is not None]
                if values:
                    out[group][method][m] = np.array(values)
    return out


def write_stats(directory: Path, evals: Evals, milestones: Sequence[int], *, command: str,
                ends: Mapping | None = None, problems: Mapping[str, str] | None = None) -> list[Path]:
    """``stats.md`` and ``profile_<problem>_c<coupling>.png`` in ``directory``; returns the paths written."""
    scores = milestone_scores(evals, milestones, ends)
    lines = ["# Champion phi on fresh episodes (`eval_phi`)", "", "```", command, "```", "",
             "Each run's champion (the first of its elite teams by its own ranking) scored on fresh episodes of its "
             "problem's map (`daim_torchrl.evaluation`), at the first evaluation at or past each milestone; a run "
             "stopped by `stop_eval_phi` holds its last value. IQM and mean over seeds with stratified bootstrap "
             "95% intervals (rliable; an interval stays in [0, 1]).", ""]
    written = []
    for (key, coupling), methods in sorted(scores.items()):
        title = f"{(problems or {}).get(key, key)}, c={coupling}"
        lines += [f"## {title}", "", "| method | milestone | seeds | IQM | mean |", "|---|---|---|---|---|"]
        for method, by_m in methods.items():
            est = iqm_and_mean({milestone_label(m): v for m, v in by_m.items()})
            for m, v in by_m.items():
                e = est[milestone_label(m)]
                lines.append(f"| {method} | {milestone_label(m)} | {v.size} | {e['iqm']} | {e['mean']} |")
        final = {method: by_m[max(by_m)] for method, by_m in methods.items() if by_m}
        if len(final) > 1:
            names = list(final)
            lines += ["", "Probability that the row's method improves on the column's, at each method's last "
                      "milestone (95% interval):", "", "| method | " + " | ".join(names) + " |",
                      "|---|" + "---|" * len(names)]
            for a in names:
                cells = [("" if a == b else str(probability_of_improvement(final[a], final[b]))) for b in names]
                lines.append(f"| {a} | " + " | ".join(cells) + " |")
        lines.append("")
        written.append(plot_profiles(final, directory / f"profile_{key}_c{coupling}.png", title=title))
    path = directory / "stats.md"
    path.write_text("\n".join(lines) + "\n")
    return [path, *written]


def plot_profiles(final: Mapping[str, np.ndarray], path: Path, *, title: str) -> Path:
    """Performance profiles: per method the fraction of runs with ``eval_phi >= tau``, with a 95% band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    taus = np.linspace(0.0, 1.0, 41)
    profiles, bands = performance_profile({m: v for m, v in final.items()}, taus)
    fig, ax = plt.subplots(figsize=(6, 4))
    for method in final:
        ax.plot(taus, profiles[method], label=f"{method} (n={final[method].size})")
        ax.fill_between(taus, bands[method][0], bands[method][1], alpha=0.2)
    ax.set_xlabel("tau (champion phi on fresh episodes)")
    ax.set_ylabel("fraction of runs with eval_phi >= tau")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def eval_every(milestones: Sequence[int]) -> int:
    """The evaluation period of a comparison: the greatest common divisor of its milestones."""
    return math.gcd(*[int(m) for m in milestones])


__all__ = ["EVAL_COLUMNS", "eval_every", "milestone_scores", "read_evals", "run_evals", "value_at", "write_evals",
           "write_stats"]
