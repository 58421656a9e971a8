"""Comparing methods: methods x problems x seeds at one frame budget, one process per run.

``recipes/compare.py key=value ...`` (:func:`main`) plans every run, checks every input before any work, runs
``jobs=`` run processes at a time and summarizes the finished runs. Everything goes to ``<out_dir>/<name>/``::

    runs/<method>/<problem>_c<coupling>/seed<k>/    each run's own directory (``run_recipe``, resume="auto")
    logs/<method>/<problem>_c<coupling>/seed<k>.log  the run process's stdout and stderr, every attempt appended
    summary.csv                                      one row per mainland generation of every finished run
    fitness_<problem>_c<coupling>.png                mean best phi (running max) and its 95% CI over seeds
    table.md                                         the command, the methods, the CI table, the missing runs
    eav.md, behavior_<problem>_c<coupling>.png       Table 1 (EAV per class and method), Figure 6 and
    phylogeny_<problem>_c<coupling>.png               Figure 5 (``diversity=true``, ``compare.diversity``)

A run is **finished** when its ``log.txt``'s last status line is ``run_recipe``'s end of run ("finished (...)
at ..., N frames" or "max_frames=... reached inside an iteration: stopped at ..., N frames"), with N >= the
budget and a ``checkpoint.pt`` beside it: that line is written after the final checkpoint, so a run killed
after its last metrics row is not taken for finished. Repeating the command skips finished runs and resumes
the others (``resume="auto"``); a larger ``frames=`` continues finished runs to the new budget. A run directory
that holds files but no checkpoint (a run that failed before its first checkpoint) is moved aside to
``seed<k>.failed<n>/`` and the run starts anew. A run that another live process holds (its
:class:`~daim_torchrl.rundir.RunLock`: a second ``compare.py`` on the same batch) is skipped, neither moved nor
started, and listed as missing.

Methods are :data:`METHODS` entries, ``name -> Method(algorithm, overrides)``; :func:`register_method` adds
one (a module named in ``imports=`` can register algorithms and methods, in this process and in every run's).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import shlex
import sys
from collections.abc import Sequence

from daim_torchrl.compare.evals import write_evals, write_stats
from daim_torchrl.compare.methods import METHODS, Method, register_method
from daim_torchrl.compare.plan import (
    PROBLEMS,
    CompareConfig,
    Plan,
    Problem,
    RunSpec,
    _seed_text,
    _show,
    frame_count,
    make_plan,
    parse_args,
    parse_problem,
)
from daim_torchrl.compare.results import (
    SUMMARY_COLUMNS,
    _curves,
    milestone_label,
    plot_fitness,
    step_value,
    t_interval,
    t_quantile_975,
    write_ends,
    write_summary,
    write_table,
)
from daim_torchrl.compare.running import BUSY_EXIT, execute, run_rows, run_state, stop_at
from daim_torchrl.config import ConfigError, field_docs
from daim_torchrl.rundir import RunBusy, RunError


def compare(argv: Sequence[str], *, prog: str = "python recipes/compare.py", progress: bool = True) -> int:
    """Run a comparison from ``key=value`` items; returns the exit code.

    0: every run finished; 1: some run failed (the others ran; table.md lists it); 2: bad input, one line
    ``error: ...`` and nothing run; 130: interrupted (the running runs checkpointed).
    """
    argv = list(argv)
    if any(a in ("-h", "--help") for a in argv):
        print(help_text())
        return 0
    try:
        plan = make_plan(parse_args(argv))
    except (ConfigError, RunError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    s = plan.settings
    budget = s.frames
    states = {spec: run_state(spec.run_dir, budget, stop_at(spec))[0] for spec in plan.runs}
    todo = [spec for spec in plan.runs if states[spec] != "finished"]
    counts = {k: sum(v == k for v in states.values()) for k in ("finished", "resume", "new", "stale")}
    print(f"{s.name}: {len(plan.runs)} runs ({counts['finished']} finished, {counts['resume']} to resume, "
          f"{counts['new'] + counts['stale']} to start), {min(s.jobs, max(len(todo), 1))} at a time, in {plan.root}/")
    if s.dry_run:
        for spec in todo:
            print(f"  {states[spec]:<8} {spec.title}  ->  {spec.run_dir}")
        return 0
    if s.backend == "ray" and todo:
        from daim_torchrl.compare import ray_backend

        try:
            s.jobs = ray_backend.connect(s.ray_address, s.jobs)
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        try:
            outcomes, interrupted = execute(plan, todo, progress=progress)
        finally:
            ray_backend.shutdown()
    else:
        outcomes, interrupted = execute(plan, todo, progress=progress)
    by_spec = {o.spec: o for o in outcomes}
    finished, missing, last = [], [], {}  # last: the frames of each finished run's end-of-run line
    for spec in plan.runs:
        state, frames = run_state(spec.run_dir, budget, stop_at(spec))
        if state == "finished":
            finished.append(spec)
            last[spec] = frames
            continue
        outcome = by_spec.get(spec)
        if outcome is not None and outcome.status == "crashed":
            why = f"crashed ({outcome.detail})"
        elif outcome is not None and outcome.status == "interrupted":
            why = "interrupted (checkpoint kept: repeat the command to continue)"
        elif outcome is not None and outcome.status == "busy":
            why = f"skipped: {outcome.detail}"
        else:
            why = "not run"
        missing.append((spec, why))
    plan.root.mkdir(parents=True, exist_ok=True)
    rows = write_summary(plan.root / "summary.csv", plan, finished)
    write_ends(plan.root / "ends.csv", finished, last, budget)
    solved = [(spec, last[spec]) for spec in finished if last[spec] < budget]  # stop_solved: phi 1.0 to the budget
    ends = {(spec.method, spec.problem.key, spec.problem.coupling, spec.seed): max(last[spec], budget)
            for spec in finished}
    curves = _curves(rows, ends)
    for (key, coupling), by_method in curves.items():
        plot_fitness(by_method, plan.root / f"fitness_{key}_c{coupling}.png", budget=budget,
                     title=f"{s.name}: {PROBLEMS[key]}, c={coupling}: best phi (running max), mean and 95% CI over seeds")
    command = f"{prog} {shlex.join(argv)}".strip()
    write_table(plan.root / "table.md", plan, curves, missing, command, solved)
    write_methods(plan.root / "methods.json", plan)
    evals = write_evals(plan.root / "evals.csv", finished)
    run_ends = {(spec.method, spec.problem.key, spec.problem.coupling, spec.seed): last[spec] for spec in finished}
    if any(evals.values()):
        write_stats(plan.root, evals, sorted({*s.milestones, budget}), command=command, ends=run_ends,
                    problems=PROBLEMS)
    written = "summary.csv, ends.csv, evals.csv, table.md, stats.md, fitness_*.png, profile_*.png"
    if s.diversity and finished:
        from daim_torchrl.compare.diversity import write_diversity

        extra = write_diversity(plan, finished)
        written += "".join(f", {p.name}" for p in extra)
    print(f"{len(finished)}/{len(plan.runs)} runs finished; {written} in {plan.root}/")
    if missing:
        print(f"missing: {', '.join(spec.title for spec, _ in missing)} (see table.md)", file=sys.stderr)
    return 130 if interrupted else (1 if missing else 0)


def write_methods(path, plan: Plan) -> None:
    """``methods.json``: each method's algorithm, overrides and the commit of the code that ran it (merging saved
    comparisons refuses a method whose entries differ: ``compare.merge.check_methods``)."""
    commit = source_commit()
    entries = {name: {"algorithm": m.algorithm, "overrides": m.overrides, "commit": commit}
               for name, m in plan.methods.items()}
    if path.is_file():  # an earlier command on the same directory: keep its methods
        entries = {**json.loads(path.read_text()), **entries}
    path.write_text(json.dumps(entries, indent=1, sort_keys=True, default=str) + "\n")


def source_commit() -> str:
    """The git commit of the package's checkout (``+dirty`` with uncommitted changes), or "unknown"."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{commit}+dirty" if dirty else commit


def help_text() -> str:
    """``--help``: usage, every key with its default and docstring, the methods and problems."""
    docs = field_docs(CompareConfig)
    lines = [
        "recipes/compare.py: methods x problems x seeds at a frame budget, one process per run (daim-torchrl).",
        "",
        "usage: python recipes/compare.py [key=value ...]      (lists as a,b or [a,b]; seeds also as 0-9)",
        "  python recipes/compare.py name=c3 seeds=0-4 frames=3M",
        "  python recipes/compare.py name=n20 methods=daim variant=daim_n20:daim:generations=20",
        "",
        "keys:",
    ]
    for f in dataclasses.fields(CompareConfig):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else _show(default)
        if f.name == "seeds":
            shown = _seed_text(default)
        lines.append(f"  {f.name}={shown}\n      {docs.get(f.name, '').replace('``', '`')}")
    lines += ["", "methods (METHODS; register_method adds one):"]
    for name, method in METHODS.items():
        lines.append(f"  {name:<8} {method.algorithm:<5} {method.doc}")
    lines += ["", "problems: " + ", ".join(f"{k} ({v})" for k, v in PROBLEMS.items()) + "; e.g. cim_c3, cm_c6",
              "", "Writes <out_dir>/<name>/: runs/<method>/<problem>_c<coupling>/seed<k>/, logs/, summary.csv,",
              "fitness_<problem>_c<coupling>.png, table.md, eav.md, behavior_*.png, phylogeny_*.png. Repeating the",
              "command skips finished runs and resumes the others. docs/results.md#comparing-methods-recipescomparepy"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """``recipes/compare.py``: :func:`compare` on ``sys.argv[1:]``, exiting with its code."""
    sys.exit(compare(sys.argv[1:] if argv is None else argv))


def run_one(payload: str) -> int:
    """The body of one run's process: import ``imports``, then ``run_recipe`` (resume="auto" is in the config).
    Exits :data:`~daim_torchrl.compare.running.BUSY_EXIT` when another process holds the run directory."""
    from daim_torchrl.recipe import RunInterrupted, run_recipe

    spec = json.loads(payload)
    for module in spec.get("imports", []):
        importlib.import_module(module)
    try:
        run_dir = run_recipe(spec["algorithm"], spec["config"])
    except RunBusy as err:
        print(f"error: {err}", file=sys.stderr)
        return BUSY_EXIT
    except (ConfigError, RunError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except RunInterrupted as err:
        print(str(err), file=sys.stderr)
        return err.exit_code
    print(f"run written to {run_dir}/")
    return 0


__all__ = ["METHODS", "PROBLEMS", "SUMMARY_COLUMNS", "CompareConfig", "Method", "Plan", "Problem", "RunSpec",
           "compare", "frame_count", "main", "make_plan", "milestone_label", "parse_args", "parse_problem", "register_method",
           "run_one", "run_rows", "run_state", "step_value", "t_interval", "t_quantile_975"]
