"""recipes/compare.py (daim_torchrl.compare): methods x problems x seeds, one process per run, summaries."""

from __future__ import annotations

import copy
import csv
import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from daim_torchrl import compare as cmp
from daim_torchrl.algorithms import ALGORITHMS, PRESETS, base
from daim_torchrl.compare import (
    METHODS,
    SUMMARY_COLUMNS,
    compare,
    register_method,
    run_state,
    running,
    t_quantile_975,
)
from daim_torchrl.recipe import run_recipe

ROOT = Path(__file__).resolve().parents[2]

#: A tiny DA-IM (tests/recipes/test_run_shell.py's): 6 teams x 50 steps = 300 frames a generation.
TINY_DAIM = {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 2, "eav_states": 16,
             "island": {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
                        "product_episodes": 1},
             "replay": {"capacity": 2000, "episode_capacity": 64}, "plots": False, "logger": "none"}
TINY_CCEA = {"mainland": {"population_size": 6, "num_elites": 2}, "plots": False, "logger": "none"}

CRASHING = textwrap.dedent('''
    from daim_torchrl.algorithms import ALGORITHMS, CCEA, CCEAConfig
    from daim_torchrl.compare import METHODS, register_method

    class Crashing(CCEA):
        kind = "crashing"

        def _step(self):
            raise RuntimeError("boom: this algorithm always fails")

    ALGORITHMS["crashing"] = (Crashing, CCEAConfig)
    if "crashing" not in METHODS:
        register_method("crashing", "crashing", {"mainland": {"population_size": 6, "num_elites": 2}, "plots": False})
''')

INTERRUPTING = textwrap.dedent('''
    import os, signal
    from daim_torchrl.algorithms import base

    AT = int(os.environ.get("COMPARE_TEST_SIGINT_AT", "0"))
    if AT:
        init = base.Algorithm.__init__

        def patched(self):
            init(self)
            self.generation_hooks.append(lambda a, m: os.kill(os.getpid(), signal.SIGINT) if a.generation == AT else None)

        base.Algorithm.__init__ = patched
''')

SOLVING = textwrap.dedent('''
    from daim_torchrl.algorithms import ALGORITHMS, CCEA, CCEAConfig
    from daim_torchrl.compare import METHODS, register_method

    class Solving(CCEA):
        """CCEA whose best team reads phi 1.0 from its third generation on, with seed 0 (a stand-in for a solve)."""

        kind = "solving"

        def _step(self):
            metrics = super()._step()
            if self.config.seed == 0 and self.iteration >= 2:
                self.best_phi = metrics["mainland/best_phi"] = 1.0
            return metrics

    ALGORITHMS["solving"] = (Solving, CCEAConfig)

    import torch
    import daim_torchrl.evaluation as evaluation

    original = evaluation.evaluate_elites

    def champion_scores(algorithm, **kwargs):  # a stand-in for the fresh episodes: seed 0's champion solves them
        if not isinstance(algorithm, Solving):  # this module stays imported in the test process
            return original(algorithm, **kwargs)
        solved = algorithm.config.seed == 0 and algorithm.iteration >= 3
        return torch.tensor([1.0, 0.5]) if solved else torch.tensor([0.25, 0.125])

    evaluation.evaluate_elites = champion_scores
    if "solving" not in METHODS:
        register_method("solving", "solving", {"mainland": {"population_size": 6, "num_elites": 2}, "plots": False,
                                               "logger": "none"})
''')


@pytest.fixture
def registries(monkeypatch, tmp_path):
    """Test methods tiny_daim and tiny_ccea; plugins importable from tmp_path here and in the run processes;
    the registries and Algorithm.__init__ as they were afterwards."""
    import daim_torchrl.evaluation as evaluation

    methods, algorithms, init = dict(METHODS), dict(ALGORITHMS), base.Algorithm.__init__
    evaluate = evaluation.evaluate_elites
    register_method("tiny_daim", "daim", TINY_DAIM)
    register_method("tiny_ccea", "ccea", TINY_CCEA)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    yield
    METHODS.clear()
    METHODS.update(methods)
    ALGORITHMS.clear()
    ALGORITHMS.update(algorithms)
    base.Algorithm.__init__ = init
    evaluation.evaluate_elites = evaluate
    for name in ("compare_crashing_plugin", "compare_interrupting_plugin", "compare_solving_plugin"):
        sys.modules.pop(name, None)


def metrics_rows(run_dir: Path) -> list[dict[str, str]]:
    """The mainland generation rows of a run's metrics.csv, read with csv alone: generation rows, or iteration
    rows for CCEA (whose iteration is a generation)."""
    with (run_dir / "metrics.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r.get("mainland/best_phi")]
    gen = [r for r in rows if r["kind"] == "generation"]
    return gen or [r for r in rows if r["kind"] == "iteration"]


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), list(reader)


def files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def table_row(table: str, method: str) -> list[str]:
    line = next(line for line in table.splitlines() if line.startswith(f"| {method} | cim | 3 |"))
    return [c.strip() for c in line.strip("|").split("|")]


@pytest.mark.slow
def test_two_methods_two_seeds_summary_table_and_a_repeat_that_runs_nothing(tmp_path, registries, capsys):
    argv = [f"out_dir={tmp_path}", "name=c", "methods=tiny_daim,tiny_ccea", "problems=cim_c3", "seeds=0,1",
            "frames=2400", "milestones=900,1800,2400,100000", "jobs=2"]
    assert compare(argv, progress=False) == 0
    out = capsys.readouterr()
    assert "4 runs (0 finished, 0 to resume, 4 to start)" in out.out
    assert (out.out + out.err).count(": finished, ") == 4  # one line per finished run
    root = tmp_path / "c"
    columns, summary = read_csv(root / "summary.csv")
    assert columns == list(SUMMARY_COLUMNS)
    for method in ("tiny_daim", "tiny_ccea"):
        for seed in (0, 1):
            run_dir = root / "runs" / method / "cim_c3" / f"seed{seed}"
            expected = metrics_rows(run_dir)
            got = [r for r in summary if r["method"] == method and r["seed"] == str(seed)]
            assert len(got) == len(expected) > 3
            assert {(r["problem"], r["coupling"]) for r in got} == {("cim", "3")}
            assert [int(r["frames"]) for r in got] == [int(float(r["frames"])) for r in expected]
            assert [float(r["best_phi"]) for r in got] == [float(r["mainland/best_phi"]) for r in expected]
            assert [r["mean_phi"] and float(r["mean_phi"]) for r in got] == [
                r["mainland/mean_phi"] and float(r["mainland/mean_phi"]) for r in expected]
            running = np.maximum.accumulate([float(r["mainland/best_phi"]) for r in expected]).tolist()
            assert [float(r["best_phi_so_far"]) for r in got] == running
            logged = [(float(g["best_phi_so_far"]), float(e["mainland/best_phi_so_far"])) for g, e in zip(got, expected, strict=True)
                      if e.get("mainland/best_phi_so_far")]
            assert all(a == b for a, b in logged)
            state, end = run_state(run_dir, 2400)
            assert state == "finished" and end >= 2400 and int(got[-1]["frames"]) <= end
    assert (root / "fitness_cim_c3.png").stat().st_size > 1000

    table = (root / "table.md").read_text()
    assert table.splitlines()[2:5] == ["```", "python recipes/compare.py " + " ".join(argv), "```"]
    from scipy.stats import t

    for method in ("tiny_daim", "tiny_ccea"):
        cells = table_row(table, method)
        assert cells[:4] == [method, "cim", "3", "2/2"]
        for at, cell in zip((900, 1800, 2400), cells[4:7], strict=True):
            values = []
            for seed in (0, 1):
                rows = metrics_rows(root / "runs" / method / "cim_c3" / f"seed{seed}")
                values.append(max(float(r["mainland/best_phi"]) for r in rows if float(r["frames"]) <= at))
            mean = sum(values) / 2
            half = t.ppf(0.975, 1) * math.sqrt(sum((v - mean) ** 2 for v in values)) / math.sqrt(2)
            assert cell == f"{mean:.3f} ± {half:.3f}"
        assert cells[7] == ""  # 100 k frames: beyond the budget
    assert "None: every run finished." in table
    eav = (root / "eav.md").read_text()  # Table 1: both methods, 2 seeds each (daim_torchrl.compare.diversity)
    assert "## cim_c3" in eav and "| tiny_daim | 2 |" in eav and "| tiny_ccea | 2 |" in eav
    with open(root / "eav.csv") as f:  # the table's data: one row per problem, method, seed and class
        eav_rows = list(csv.DictReader(f))
    assert {(r["method"], r["seed"]) for r in eav_rows} == {(m, s) for m in ("tiny_daim", "tiny_ccea") for s in ("0", "1")}
    for line in (ln for ln in eav.splitlines() if ln.startswith("| tiny_")):
        method, _, *cells = (c.strip() for c in line.strip("|").split("|"))
        for name, cell in zip(sorted({r["class"] for r in eav_rows}, key=[r["class"] for r in eav_rows].index), cells,
                              strict=True):
            got = [float(r["eav"]) for r in eav_rows if r["method"] == method and r["class"] == name and r["eav"]]
            if not got:
                assert cell == ""
                continue
            assert cell.startswith(f"{sum(got) / len(got):.3f}")
            if len(got) == 2:  # the bootstrap interval of the mean stays inside the values' range, so in [0, 1]
                low, high = (float(x) for x in cell.split("[")[1].rstrip("]").split(","))
                assert min(got) - 1e-3 <= low <= high <= max(got) + 1e-3
    assert (root / "behavior_cim_c3.png").stat().st_size > 1000  # Figure 6, in tiny_daim's space
    assert (root / "phylogeny_cim_c3.png").stat().st_size > 1000  # Figure 5, tiny_daim's driller island

    before = files(root)
    assert compare(argv, progress=False) == 0
    out = capsys.readouterr()
    assert "4 runs (4 finished, 0 to resume, 0 to start)" in out.out and ": finished, " not in out.err + out.out
    after = files(root)
    changed = {k for k in before.keys() | after.keys() if before.get(k) != after.get(k)}
    assert changed <= {"fitness_cim_c3.png", "behavior_cim_c3.png", "phylogeny_cim_c3.png"}, changed  # no run touched; the tables the same

    register_method("tiny_daim", "daim", {**TINY_DAIM, "generations": 3}, replace=True)
    assert compare(argv, progress=False) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "holds another run than tiny_daim" in err and "generations (saved 2, now 3)" in err


@pytest.mark.slow
def test_an_interrupted_run_resumes_and_a_larger_budget_continues_it(tmp_path, registries, monkeypatch, capsys):
    (tmp_path / "compare_interrupting_plugin.py").write_text(INTERRUPTING)
    common = [f"out_dir={tmp_path}", "methods=tiny_daim", "problems=cim_c3", "seeds=0", "jobs=1",
              "imports=compare_interrupting_plugin"]
    (spec,) = cmp.make_plan(cmp.parse_args([*common, "name=ref", "frames=3600"])).runs
    ref = metrics_rows(run_recipe(spec.algorithm, spec.config))  # the uninterrupted run, in this process

    cut = tmp_path / "cut" / "runs" / "tiny_daim" / "cim_c3" / "seed0"
    monkeypatch.setenv("COMPARE_TEST_SIGINT_AT", "3")  # inside iteration 2: the run checkpoints and exits 130
    assert compare([*common, "name=cut", "frames=1800"], progress=False) == 1
    out = capsys.readouterr()
    assert "tiny_daim cim_c3 seed0: interrupted" in out.err
    assert run_state(cut, 1800)[0] == "resume"
    assert "- tiny_daim cim_c3 seed0: interrupted" in (tmp_path / "cut" / "table.md").read_text()

    monkeypatch.delenv("COMPARE_TEST_SIGINT_AT")
    assert compare([*common, "name=cut", "frames=1800"], progress=False) == 0  # the same command again
    assert "1 to resume" in capsys.readouterr().out
    assert run_state(cut, 1800)[0] == "finished" and run_state(cut, 3600)[0] == "resume"
    assert compare([*common, "name=cut", "frames=3600"], progress=False) == 0  # a larger budget continues it
    assert "1 to resume" in capsys.readouterr().out
    assert (cut / "log.txt").read_text().count("resumed ") == 2

    def plain(rows):
        return [(r["frames"], r["mainland/best_phi"], r["mainland/mean_phi"]) for r in rows]

    assert plain(metrics_rows(cut)) == plain(ref)  # exactly the uninterrupted run


@pytest.mark.slow
def test_a_crashing_run_is_reported_and_the_others_finish(tmp_path, registries, capsys):
    (tmp_path / "compare_crashing_plugin.py").write_text(CRASHING)
    argv = [f"out_dir={tmp_path}", "name=x", "methods=crashing,tiny_ccea", "problems=cim_c3", "seeds=0,1",
            "frames=900", "jobs=2", "imports=compare_crashing_plugin"]
    assert compare(argv, progress=False) == 1
    err = capsys.readouterr().err
    for seed in (0, 1):
        assert f"crashing cim_c3 seed{seed}: FAILED (exit 1: RuntimeError: boom: this algorithm always fails)" in err
        assert run_state(tmp_path / "x" / "runs" / "tiny_ccea" / "cim_c3" / f"seed{seed}", 900)[0] == "finished"
    assert err.count("    RuntimeError: boom: this algorithm always fails") == 2  # the run's traceback, shown
    assert err.count('in _step\n        raise RuntimeError("boom') == 2
    table = (tmp_path / "x" / "table.md").read_text()
    for seed in (0, 1):
        assert f"- crashing cim_c3 seed{seed}: crashed (exit 1: RuntimeError: boom: this algorithm always fails)" in table
    assert table_row(table, "crashing")[3] == "0/2" and table_row(table, "tiny_ccea")[3] == "2/2"
    _, summary = read_csv(tmp_path / "x" / "summary.csv")
    assert {r["method"] for r in summary} == {"tiny_ccea"}


@pytest.mark.slow
def test_stop_solved_ends_a_run_at_phi_one_and_its_running_max_holds_to_the_budget(tmp_path, registries, capsys):
    (tmp_path / "compare_solving_plugin.py").write_text(SOLVING)
    argv = [f"out_dir={tmp_path}", "name=x", "methods=solving", "problems=cim_c3", "seeds=0,1", "frames=1800",
            "jobs=2", "milestones=300,900,1800", "stop_solved=true", "diversity=false", "imports=compare_solving_plugin"]
    assert compare(argv, progress=False) == 0
    out = capsys.readouterr().out
    # the run that stopped solved before its budget is reported finished, not failed
    assert re.search(r"solving cim_c3 seed0: finished, 900 frames", out), out
    assert "FAILED" not in out, out
    runs = tmp_path / "x" / "runs" / "solving" / "cim_c3"
    # seed 0's champion scores 1.0 on fresh episodes at its third generation's evaluation (900 frames) and the run
    # stops there; seed 1 runs the whole budget
    assert run_state(runs / "seed0", 1800, 0.99) == ("finished", 900)
    assert run_state(runs / "seed0", 1800) == ("resume", 900)  # without stop_solved it is a run to continue
    assert ("finished (stop_eval_phi) at iteration 3, generation 3, 900 frames: champion phi 1.000 on 64 fresh "
            "episodes >= stop_eval_phi=0.99") in (runs / "seed0" / "log.txt").read_text()
    assert run_state(runs / "seed1", 1800, 0.99) == ("finished", 1800)
    evals = (tmp_path / "x" / "evals.csv").read_text().splitlines()
    assert evals[0] == "method,problem,coupling,seed,frames,eval_phi,elite_mean,elite_best"
    assert [r.split(",")[4:6] for r in evals[1:4]] == [["300", "0.250000"], ["600", "0.250000"], ["900", "1.000000"]]
    assert len(evals) == 1 + 3 + 6  # seed 0: three evaluations, seed 1: one per 300 frames
    stats = (tmp_path / "x" / "stats.md").read_text()
    # at 1,800 frames seed 0 holds its last evaluation (1.0) and seed 1 has 0.25: the mean is 0.625
    assert any(line.startswith("| solving | 1.8 k | 2 |") and line.endswith("| 0.625 [0.250, 1.000] |")
               for line in stats.splitlines()), stats
    assert (tmp_path / "x" / "profile_cim_c3.png").is_file()
    seed1 = [float(r["mainland/best_phi"]) for r in metrics_rows(runs / "seed1")]
    assert len(seed1) == 6 and max(seed1) < 1.0
    table = (tmp_path / "x" / "table.md").read_text()
    cells = table_row(table, "solving")
    assert cells[3] == "2/2"
    seed0 = [float(r["mainland/best_phi"]) for r in metrics_rows(runs / "seed0")]
    assert len(seed0) == 3 and seed0[2] == 1.0
    for cell, at in zip(cells[4:7], (300, 900, 1800), strict=True):  # seed 0 holds 1.0 from 900 frames to the budget
        mean, half = cmp.t_interval([max(seed0[:at // 300]), max(seed1[:at // 300])])
        assert cell == f"{mean:.3f} ± {half:.3f}", (cell, at)
    assert "- solving cim_c3 seed0: at 900 frames" in table and "None: every run finished." in table
    ends = (tmp_path / "x" / "ends.csv").read_text().splitlines()
    assert ends == ["method,problem,coupling,seed,end_frames,solved", "solving,cim,3,0,900,1", "solving,cim,3,1,1800,0"]
    # the saved results, merged on their own (tools/merge_comparisons.py), give the same cells
    from daim_torchrl.compare.merge import merge_comparisons

    merge_comparisons([tmp_path / "x"], tmp_path / "merged", budget=1800, milestones=[300, 900, 1800])
    assert table_row((tmp_path / "merged" / "table.md").read_text(), "solving")[4:7] == cells[4:7]
    assert compare(argv, progress=False) == 0  # the same command again: both runs finished
    assert "2 runs (2 finished, 0 to resume, 0 to start)" in capsys.readouterr().out


@pytest.mark.parametrize("argv,message", [
    (["methods=daim,nope"], r"methods: unknown method 'nope'; methods: daim, daim_paper, ccea, ccea_paper"),
    (["problems=cim_c3,xyz_c3"], r"problems: unknown problem 'xyz_c3'; expected <problem>_c<coupling>"),
    (["problems=cim"], r"problems: unknown problem 'cim'"),
    (["problems=cim_c0"], r"method daim on cim_c0: env.coupling: "),
    (["variant=v:daim:island.bogus=1"], r"variant v: island.bogus: unknown key; allowed under island: "),
    (["variant=v:daim:generations=20,bogus=1"], r"variant v: bogus: unknown key"),
    (["variant=v:daim:generations=zero"], r"variant v: generations: expected an integer, got 'zero'"),
    (["variant=v:nope:generations=2"], r"variant v: unknown method 'nope'"),
    (["variant=daim:ccea:seed=1"], r"variant: 'daim' is a method already"),
    (["variant=v:daim:seed=3"], r"variant v: seed: set by compare.py \(seeds=\)"),
    (["variant=v:daim:env.coupling=6"], r"variant v: env.coupling: set by compare.py \(problems=\)"),
    (["variant=v:daim:stop_phi=0.5"], r"variant v: stop_phi: set by compare.py \(stop_solved=\)"),
    (["stop_solved=true"], r"stop_solved: must be false with diversity=true \(stopped runs end at different frame "
                           r"counts, .* add diversity=false\), got True"),
    (["common=bogus=1"], r"common: bogus: unknown key"),
    (["seeds=0,1", "seeds=2"], r"seeds: given twice"),
    (["seeds=0-2,1"], r"seeds: must be distinct values, got 1 twice"),
    (["frames=99"], r"frames: 99 is below one generation of daim \(\d+ teams x 50 steps = [\d,]+ frames\)"),
    (["methods=ccea", "frames=0.09k"], r"frames: 90 is below one generation of ccea"),
    (["frames=lots"], r"frames: expected an integer, got 'lots'"),
    (["jobs=0"], r"jobs: must be an integer >= 1, got 0"),
    (["bogus=1"], r"bogus: unknown key; allowed: "),
    (["daim"], r"expected key=value, got 'daim'"),
    (["imports=no_such_module_here"], r"imports: cannot import 'no_such_module_here'"),
])
def test_bad_inputs_are_one_line_errors_before_any_run(tmp_path, capsys, argv, message):
    assert compare([f"out_dir={tmp_path}", "name=x", *argv], progress=False) == 2
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.err
    import re

    assert re.search(message, lines[0]), lines[0]
    assert out.out == "" and not (tmp_path / "x").exists()


def test_the_script_prints_one_line_errors_and_its_help(tmp_path):
    script = [sys.executable, str(ROOT / "recipes" / "compare.py")]
    bad = subprocess.run([*script, f"out_dir={tmp_path}", "methods=nope"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [bad.stderr.strip()]
    assert bad.stderr.startswith("error: methods: unknown method 'nope'")
    shown = subprocess.run([*script, "--help"], capture_output=True, text=True, timeout=300)
    assert shown.returncode == 0
    for text in ("variant=", "seeds=0-9", "frames=3000000", "  daim ", "  ccea ", "cim (common_interest_mining)"):
        assert text in shown.stdout


def test_run_state_reads_the_last_status_line(tmp_path):
    run_dir = tmp_path / "seed0"
    assert run_state(run_dir, 100) == ("new", None)
    run_dir.mkdir()
    (run_dir / "log.txt").write_text("2026-01-01 00:00:00 new run in x\n")
    assert run_state(run_dir, 100) == ("stale", None)  # files, no checkpoint: moved aside before a new start
    (run_dir / "checkpoint.pt").write_bytes(b"")
    assert run_state(run_dir, 100) == ("resume", None)  # interrupted or killed: no end-of-run line
    with (run_dir / "log.txt").open("a") as fh:
        fh.write("2026-01-01 00:01:00 max_frames=1,000 reached inside an iteration: stopped at iteration 1, "
                 "generation 4, 1,200 frames, a generation boundary (resume with a larger max_frames ...)\n")
    assert run_state(run_dir, 1000) == ("finished", 1200) and run_state(run_dir, 2000) == ("resume", 1200)
    with (run_dir / "log.txt").open("a") as fh:
        fh.write("2026-01-01 00:02:00 resumed x at iteration 1, 1,200 frames\n")
    assert run_state(run_dir, 1000) == ("resume", None)  # a resume that did not end
    with (run_dir / "log.txt").open("a") as fh:
        fh.write("2026-01-01 00:03:00 finished (max_frames) at iteration 2, generation 8, 2,400 frames\n")
    assert run_state(run_dir, 2000) == ("finished", 2400)
    assert running._move_aside(run_dir).name == "seed0.failed1" and not run_dir.exists()


def test_t_quantiles_and_interval():
    from scipy.stats import t

    # textbook t_{0.975, df} (3 decimals): the quantile, not scipy's call, is what must be right
    for df, value in ((1, 12.706), (2, 4.303), (4, 2.776), (9, 2.262), (29, 2.045), (1000, 1.962)):
        assert t_quantile_975(df) == pytest.approx(value, abs=5e-4), df
    mean, half = cmp.t_interval([0.1, 0.2, 0.4])
    assert mean == pytest.approx(0.7 / 3)
    assert half == pytest.approx(t.ppf(0.975, 2) * np.std([0.1, 0.2, 0.4], ddof=1) / math.sqrt(3))
    assert math.isnan(cmp.t_interval([0.5])[1])
    assert cmp.step_value(np.array([300.0, 600.0]), np.array([0.1, 0.3]), np.array([0, 300, 599, 600, 10**6])).tolist()[1:] \
        == [0.1, 0.1, 0.3, 0.3]


def test_table_cells_are_the_t_interval_of_the_running_max_over_seeds(tmp_path):
    from scipy.stats import t

    plan = cmp.make_plan(cmp.parse_args([f"out_dir={tmp_path}", "methods=daim,ccea", "problems=cim_c3", "seeds=0-2",
                                         "frames=3000", "milestones=1000,2000,2900,5000"]))
    best = {0: [0.1, 0.0, 0.3, 0.2], 1: [0.0, 0.5, 0.1, 0.1], 2: [0.2, 0.2, 0.2, 0.6]}  # per generation, frames 500k
    rows = [{"method": "daim", "problem": "cim", "coupling": 3, "seed": seed, "frames": 500 * (g + 1),
             "best_phi": v, "best_phi_so_far": max(values[: g + 1]), "mean_phi": None}
            for seed, values in best.items() for g, v in enumerate(values)]
    ends = {("daim", "cim", 3, 0): 3000, ("daim", "cim", 3, 1): 3000, ("daim", "cim", 3, 2): 2000}  # seed 2 ended early
    cmp.write_table(tmp_path / "table.md", plan, cmp._curves(rows, ends), [], "python recipes/compare.py x=1")
    table = (tmp_path / "table.md").read_text()
    assert table.splitlines()[2:5] == ["```", "python recipes/compare.py x=1", "```"]
    assert "| method | problem | coupling | seeds | 1 k | 2 k | 2.9 k | 5 k |" in table
    cells = table_row(table, "daim")
    assert cells[:4] == ["daim", "cim", "3", "3/3"]

    def hand(values):
        mean = sum(values) / len(values)
        sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
        return f"{mean:.3f} ± {t.ppf(0.975, len(values) - 1) * sd / math.sqrt(len(values)):.3f}"

    assert cells[4] == hand([0.1, 0.5, 0.2])  # 1000 frames: the running max of generations at 500 and 1000
    assert cells[5] == hand([0.3, 0.5, 0.6])  # 2000 frames: all four generations
    assert cells[6] == hand([0.3, 0.5]) + " (n=2)"  # 2900 frames: seed 2 ended at 2000
    assert cells[7] == ""  # beyond every run's end
    assert table_row(table, "ccea")[3:] == ["0/3", "", "", "", ""]  # no finished run


def test_register_method_and_variants(registries, tmp_path):
    with pytest.raises(ValueError, match="registered already"):
        register_method("daim", "daim", {})
    with pytest.raises(ValueError, match="method name"):
        register_method("a b", "daim", {})
    # ccea: daim's mainland and ranking, islands off; the paper-scale pair likewise
    assert METHODS["ccea"].overrides == {"mainland": PRESETS["daim_fixes"]["mainland"],
                                         "tie_break": PRESETS["daim_fixes"]["tie_break"]}
    assert METHODS["daim"].overrides["mainland"] == METHODS["ccea"].overrides["mainland"]
    assert METHODS["daim"].overrides["tie_break"] == METHODS["ccea"].overrides["tie_break"]
    assert METHODS["ccea_paper"].overrides == {"mainland": PRESETS["daim_paper"]["mainland"]}
    assert METHODS["daim_paper"].overrides == PRESETS["daim_paper"] and METHODS["daim"].overrides == PRESETS["daim"]
    # the old names of the saved data stand for the new ones
    assert METHODS["daim_learners"].overrides == METHODS["daim"].overrides
    assert METHODS["ccea_fixes"].overrides == METHODS["ccea"].overrides
    # each ablation is daim with one part changed
    for name, part in (("daim_no_diversity", ("island", "es_steps")), ("daim_no_bonus", ("island", "reward", "transition_bonus")),
                       ("daim_no_fire", ("island", "reward", "fire_bonus")), ("daim_no_team", ("learners_team", "episodes")),
                       ("daim_no_alignment", ("alignment", "alpha"))):
        ablation, default = METHODS[name].overrides, METHODS["daim"].overrides

        def without(d, path):
            d = copy.deepcopy(d)
            node = d
            for key in path[:-1]:
                node = node.setdefault(key, {})
            node.pop(path[-1], None)
            if path[0] == "alignment":
                d.get("alignment", {}).pop("init", None)
            return {k: v for k, v in d.items() if v != {}}

        assert without(ablation, part) == without(default, part), name
        assert ablation != default
    plan = cmp.make_plan(cmp.parse_args(["methods=ccea", "variant=n20:daim:generations=20,island.es.sigma=0.05",
                                         "problems=cm_c6", "seeds=3", "common=logger=none", f"out_dir={tmp_path}"]))
    assert list(plan.methods) == ["ccea", "n20"]
    (spec,) = [s for s in plan.runs if s.method == "n20"]
    assert spec.algorithm == "daim" and spec.run_dir == tmp_path / "compare" / "runs" / "n20" / "cm_c6" / "seed3"
    assert spec.config["generations"] == 20 and spec.config["island"]["es"]["sigma"] == 0.05
    assert spec.config["island"]["num_updates"] == PRESETS["daim_paper"]["island"]["num_updates"]  # the preset's, kept
    assert spec.config["env"] == {"name": "cooperative_mining", "coupling": 6} and spec.config["logger"] == "none"
    assert (spec.config["seed"], spec.config["resume"], spec.config["threads"], spec.config["progress"]) == (3, "auto", 1, False)


@pytest.mark.slow
def test_ctrl_c_checkpoints_the_running_runs_and_says_so(tmp_path):
    """SIGINT to compare.py: forwarded once to each run, which checkpoints and stops; exit 130."""
    import signal
    import time

    run_dir = tmp_path / "i" / "runs" / "ccea" / "cim_c3" / "seed0"
    argv = [sys.executable, str(ROOT / "recipes" / "compare.py"), f"out_dir={tmp_path}", "name=i", "methods=ccea",
            "problems=cim_c3", "seeds=0", "frames=1000M", "common=plots=false,logger=none"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    def generations() -> int:  # rows in metrics.csv: the run is inside its loop, where signals checkpoint
        path = run_dir / "metrics.csv"
        return len(path.read_text().splitlines()) - 1 if path.is_file() else 0

    deadline = time.monotonic() + 240
    while generations() < 1 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert generations() >= 1, proc.communicate(timeout=60)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 130, err
    assert "interrupted: asking the running runs to checkpoint" in err and "ccea cim_c3 seed0: interrupted" in err
    assert run_state(run_dir, 10**9)[0] == "resume"  # its checkpoint is there, no end-of-run line
    assert "checkpoint written" in (tmp_path / "i" / "logs" / "ccea" / "cim_c3" / "seed0.log").read_text()
    assert "- ccea cim_c3 seed0: interrupted" in (tmp_path / "i" / "table.md").read_text()
