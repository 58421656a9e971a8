"""Comparing methods: methods x problems x seeds at one frame budget, one process per run (issue 11).

``recipes/compare.py key=value ...`` (:func:`main`) plans every run, checks every input before any work, runs
``jobs=`` run processes at a time and summarizes the finished runs. Everything goes to ``<out_dir>/<name>/``::

    runs/<method>/<problem>_c<coupling>/seed<k>/    each run's own directory (``run_recipe``, resume="auto")
    logs/<method>/<problem>_c<coupling>/seed<k>.log  the run process's stdout and stderr, every attempt appended
    summary.csv                                      one row per mainland generation of every finished run
    fitness_<problem>_c<coupling>.png                mean best phi (running max) and its 95% CI over seeds
    table.md                                         the command, the methods, the CI table, the missing runs

A run is **finished** when its ``log.txt``'s last status line is ``run_recipe``'s end of run ("finished (...)
at ..., N frames" or "max_frames=... reached inside an iteration: stopped at ..., N frames"), with N >= the
budget and a ``checkpoint.pt`` beside it: that line is written after the final checkpoint, so a run killed
after its last metrics row is not taken for finished. Repeating the command skips finished runs and resumes
the others (``resume="auto"``); a larger ``frames=`` continues finished runs to the new budget. A run directory
that holds files but no checkpoint (a run that failed before its first checkpoint) is moved aside to
``seed<k>.failed<n>/`` and the run starts anew.

Methods are :data:`METHODS` entries, ``name -> Method(algorithm, overrides)``; :func:`register_method` adds
one (a module named in ``imports=`` can register algorithms and methods, in this process and in every run's).
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import importlib
import json
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from tqdm.auto import tqdm

from daim_torchrl.algorithms import PRESETS
from daim_torchrl.algorithms.base import CHECKPOINT_NAME
from daim_torchrl.config import ConfigError, field_docs, from_dict, leaves, merge, to_dict
from daim_torchrl.logging import METRICS_CSV, read_metrics
from daim_torchrl.recipe import parse
from daim_torchrl.rundir import CONFIG_NAME, RunError, check_same_run

#: The columns of ``summary.csv``, in this order (later code reads them by name).
SUMMARY_COLUMNS = ("method", "problem", "coupling", "seed", "frames", "best_phi", "best_phi_so_far", "mean_phi")

#: Short problem names (``problems=cim_c3``) -> ``env.name``.
PROBLEMS = {"cim": "common_interest_mining", "cm": "cooperative_mining"}

#: Run fields compare.py sets itself, and the option that sets them: a method, variant or ``common=`` that
#: names one is refused.
RESERVED = {
    "seed": "seeds=",
    "max_frames": "frames=",
    "max_iterations": "frames=",
    "out_dir": "out_dir= and name=",
    "name": "the run directory's layout",
    "resume": "resume='auto', always",
    "env.name": "problems=",
    "env.coupling": "problems=",
}

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")
_START = re.compile(r"\d\d:\d\d:\d\d (new run in |resumed )")
_FINISH = re.compile(
    r"\d\d:\d\d:\d\d (?:finished \(\w+\)|max_frames=[\d,]+ reached inside an iteration: stopped)"
    r" at iteration \d+, generation \d+, (?P<frames>[\d,]+) frames"
)


# ---------------------------------------------------------------------------------------------------- methods
@dataclass(frozen=True)
class Method:
    """A method to compare: an algorithm of ``daim_torchrl.algorithms.ALGORITHMS`` and its config overrides.

    ``overrides`` is a nested dict of recipe fields (``{"mainland": {"population_size": 50}}``), applied to the
    algorithm's defaults as a recipe's preset is; the problem, seed and budget come from the comparison.
    """

    algorithm: str
    overrides: dict[str, Any] = field(default_factory=dict)
    doc: str = ""


#: Method registry: name -> :class:`Method`. Later baselines (MERL, IM, MRL) add theirs with :func:`register_method`.
METHODS: dict[str, Method] = {}


def register_method(name: str, algorithm: str, overrides: Mapping[str, Any] | None = None, *, doc: str = "",
                    replace: bool = False) -> Method:
    """Add method ``name``: ``algorithm`` run with ``overrides`` (a nested dict of recipe fields).

    Raises:
        ValueError: ``name`` is not a plain name (letters, digits, ``_.+-``) or is registered already (pass
            ``replace=True`` to redefine it).

    Examples:
        >>> m = register_method("ccea_p100", "ccea", {"mainland": {"population_size": 100}}, doc="CCEA's defaults")
        >>> METHODS["ccea_p100"].overrides["mainland"]
        {'population_size': 100}
        >>> del METHODS["ccea_p100"]
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(f"method name must be letters, digits and _.+- (starting with a letter or digit), got {name!r}")
    if name in METHODS and not replace:
        raise ValueError(f"method {name!r} is registered already (replace=True redefines it)")
    method = Method(algorithm, copy.deepcopy(to_dict(dict(overrides or {}))), doc)
    METHODS[name] = method
    return method


register_method("daim", "daim", PRESETS["laptop"],
                doc="DA-IM, laptop preset: population 50, 5 elites, N = 10 generations per iteration")
# The mainland alone at DA-IM's own mainland settings (not CCEA's defaults, population 100 and 10 elites), so
# that the pair is the "DA-IM without islands" ablation: same population, elites, mutation, ranking and actor.
register_method("ccea", "ccea", {"mainland": copy.deepcopy(PRESETS["laptop"]["mainland"])},
                doc="the mainland alone (CCEA) at the daim method's mainland settings: population 50, 5 elites")
register_method("daim_fixes", "daim", PRESETS["laptop_fixes"],
                doc="DA-IM, laptop preset with issue 11's fixes (PRESETS['laptop_fixes'])")
register_method("ccea_fixes", "ccea", {"mainland": copy.deepcopy(PRESETS["laptop_fixes"]["mainland"]),
                                       "tie_break": PRESETS["laptop_fixes"]["tie_break"]},
                doc="the mainland alone at the daim_fixes method's mainland settings and ranking")


# ---------------------------------------------------------------------------------------------------- settings
@dataclass
class CompareConfig:
    """The settings of ``recipes/compare.py``, given as ``key=value`` (lists as ``a,b`` or ``[a,b]``)."""

    name: str = "compare"
    """The comparison's name: it writes to ``<out_dir>/<name>/``."""
    methods: tuple[str, ...] = ("daim", "ccea")
    """Methods to run: registered methods (``METHODS``) or variants; every ``variant=`` is added when not named."""
    variant: tuple[str, ...] = ()
    """``NAME:METHOD:key=value,key=value``: METHOD with more overrides, run as NAME (repeat ``variant=`` for more)."""
    problems: tuple[str, ...] = ("cim_c3", "cm_c3")
    """``<problem>_c<coupling>``, problem one of cim (common interest mining), cm (cooperative mining)."""
    seeds: tuple[int, ...] = tuple(range(10))
    """Seeds of every method and problem (``0-9`` is a range; the paper runs 10)."""
    frames: int = 3_000_000
    """Frame budget of every run (``3M``, ``500k`` also read); the paper's Figures 3 and 4 run 3 M."""
    jobs: int = field(default_factory=lambda: os.cpu_count() or 1)
    """Run processes at a time (default: this machine's cores; each run uses ``threads=1``)."""
    milestones: tuple[int, ...] = (500_000, 1_000_000, 2_000_000, 3_000_000)
    """Frames at which table.md gives best phi (running max)."""
    out_dir: str = "runs"
    """The comparison goes to ``<out_dir>/<name>/``."""
    common: tuple[str, ...] = ()
    """``key=value`` recipe fields for every run (``common=device=cuda,logger=none``)."""
    imports: tuple[str, ...] = ()
    """Python modules imported here and in every run's process first: where other algorithms and methods register."""
    dry_run: bool = False
    """Print the runs that would start or resume and stop."""

    def __post_init__(self) -> None:
        if not _NAME.fullmatch(self.name):
            raise ConfigError("name", f"expected letters, digits and _.+- (a directory name), got {self.name!r}")
        for key in ("methods", "problems", "seeds"):
            values = getattr(self, key)
            if not values:
                raise ConfigError(key, "needs at least one value")
            seen = set()
            for v in values:
                if v in seen:
                    raise ConfigError(key, f"{v!r} given twice")
                seen.add(v)
        if any(s < 0 for s in self.seeds):
            raise ConfigError("seeds", f"must be integers >= 0, got {list(self.seeds)}")
        for key in ("frames", "jobs"):
            if getattr(self, key) < 1:
                raise ConfigError(key, f"must be an integer >= 1, got {getattr(self, key)}")
        if any(m < 1 for m in self.milestones):
            raise ConfigError("milestones", f"must be frame counts >= 1, got {list(self.milestones)}")


_LISTS = {"methods", "problems", "seeds", "milestones", "common", "imports"}


def parse_args(argv: Sequence[str]) -> CompareConfig:
    """``key=value`` items -> :class:`CompareConfig`; ``variant=`` may repeat, any other key only once.

    Raises:
        ConfigError: an item that is not ``key=value``, an unknown key, a key given twice, a bad value.
    """
    keys = {f.name for f in dataclasses.fields(CompareConfig)}
    data: dict[str, Any] = {}
    variants: list[str] = []
    for item in argv:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError("", f"expected key=value, got {item!r} (--help lists the keys)")
        if key not in keys:
            raise ConfigError(key, f"unknown key; allowed: {', '.join(sorted(keys))}")
        if key == "variant":
            variants.append(value)
            continue
        if key in data:
            raise ConfigError(key, "given twice")
        if key in _LISTS:
            data[key] = _list_value(key, value)
        elif key == "frames":
            data[key] = frame_count(key, value)
        else:
            data[key] = _scalar(value)
    if variants:
        data["variant"] = variants
    return from_dict(CompareConfig, data)


def _scalar(text: str) -> Any:
    """A value as YAML reads it (``20`` -> 20, ``true`` -> True, ``null`` -> None), else the text itself."""
    try:
        return yaml.safe_load(text) if text.strip() else text
    except yaml.YAMLError:
        return text


def _split(text: str) -> list[str]:
    """Split at the commas outside brackets: ``a=1,b=[2,3]`` -> ``["a=1", "b=[2,3]"]``."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts if p.strip()]


def _list_value(key: str, text: str) -> list[Any]:
    text = text.strip()
    if text.startswith("[") and text.endswith("]"):
        text = text[1:-1]
    items = _split(text)
    if key == "seeds":
        out: list[Any] = []
        for item in items:
            match = re.fullmatch(r"(\d+)-(\d+)", item)
            if match:
                lo, hi = int(match[1]), int(match[2])
                if lo > hi:
                    raise ConfigError(key, f"empty range {item!r}")
                out.extend(range(lo, hi + 1))
            else:
                out.append(_scalar(item))
        return out
    if key == "milestones":
        return [frame_count(key, item) for item in items]
    return items


def frame_count(key: str, text: str) -> Any:
    """A frame count: ``3000000``, ``3M``, ``2.5M``, ``500k``."""
    match = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([kKmM]?)\s*", text)
    if not match:
        return _scalar(text)  # from_dict names the field and the expected type
    value = float(match[1]) * {"": 1, "k": 1e3, "m": 1e6}[match[2].lower()]
    if value != int(value):
        raise ConfigError(key, f"expected a whole number of frames, got {text!r}")
    return int(value)


def parse_assignments(items: Sequence[str] | str, where: str) -> dict[str, Any]:
    """``["island.es.sigma=0.02", "generations=20"]`` (or the same comma-separated) -> a nested dict.

    Raises:
        ConfigError: an item that is not ``key=value``, a key given twice, a key compare.py sets itself; the
            error is named ``where`` (``variant daim_n20``).
    """
    if isinstance(items, str):
        items = _split(items)
    out: dict[str, Any] = {}
    seen: set[str] = set()
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(where, f"expected key=value, got {item!r}")
        if key in seen:
            raise ConfigError(where, f"{key} given twice")
        seen.add(key)
        _check_reserved(key, where)
        node = out
        *parents, leaf = key.split(".")
        for part in parents:
            if not isinstance(node.setdefault(part, {}), dict):
                raise ConfigError(where, f"{key}: {part} is set to a value and used as a group")
            node = node[part]
        node[leaf] = _scalar(value)
    return out


def _check_reserved(key: str, where: str) -> None:
    if key in RESERVED:
        raise ConfigError(where, f"{key}: set by compare.py ({RESERVED[key]}), not by a method, variant or common=")


@dataclass(frozen=True)
class Problem:
    """A mining problem at a coupling: ``cim_c3``."""

    key: str
    coupling: int

    @property
    def env_name(self) -> str:
        return PROBLEMS[self.key]

    @property
    def label(self) -> str:
        return f"{self.key}_c{self.coupling}"


def parse_problem(text: str) -> Problem:
    """``cim_c3`` (or ``common_interest_mining_c3``) -> :class:`Problem`; :class:`ConfigError` otherwise."""
    match = re.fullmatch(r"([a-z_]+?)_c(\d+)", text)
    names = {v: k for k, v in PROBLEMS.items()}
    key = match[1] if match else None
    key = names.get(key, key)
    if key not in PROBLEMS:
        allowed = ", ".join(f"{k} ({v})" for k, v in PROBLEMS.items())
        raise ConfigError("problems", f"unknown problem {text!r}; expected <problem>_c<coupling> (e.g. cim_c3), problem one of {allowed}")
    return Problem(key, int(match[2]))


@dataclass(frozen=True, eq=False)
class RunSpec:
    """One run of the comparison: what runs, with which config, where."""

    method: str
    problem: Problem
    seed: int
    algorithm: str
    config: dict[str, Any]
    """The flat recipe config dict handed to ``run_recipe``."""
    run_dir: Path
    log_path: Path

    @property
    def title(self) -> str:
        return f"{self.method} {self.problem.label} seed{self.seed}"


@dataclass
class Plan:
    """Every run of a comparison, validated."""

    settings: CompareConfig
    methods: dict[str, Method]
    """The methods that run, in order (variants resolved)."""
    problems: list[Problem]
    runs: list[RunSpec]

    @property
    def root(self) -> Path:
        return Path(self.settings.out_dir) / self.settings.name


def make_plan(settings: CompareConfig) -> Plan:
    """Resolve and check every method, variant, problem and run before any work.

    Raises:
        ConfigError: an unknown method or problem, a variant or ``common=`` override that names no field (or a
            bad value), a budget below one generation of a method, a module of ``imports=`` that fails.
        RunError: a run directory that holds a run of another config.
    """
    for module in settings.imports:
        try:
            importlib.import_module(module)
        except Exception as err:
            raise ConfigError("imports", f"cannot import {module!r} ({type(err).__name__}: {err})") from None
    known = dict(METHODS)
    variants: list[str] = []
    for text in settings.variant:
        name, method = parse_variant(text, known)
        known[name] = method
        variants.append(name)
    chosen = list(settings.methods) + [v for v in variants if v not in settings.methods]
    for name in chosen:
        if name not in known:
            raise ConfigError("methods", f"unknown method {name!r}; methods: {', '.join(known)} "
                              "(variant=NAME:METHOD:key=value,... adds one)")
    methods = {name: known[name] for name in chosen}
    problems = [parse_problem(p) for p in settings.problems]
    labels = [p.label for p in problems]
    for label in labels:
        if labels.count(label) > 1:
            raise ConfigError("problems", f"{label} given twice")
    common = parse_assignments(list(settings.common), "common")
    root = Path(settings.out_dir) / settings.name

    runs = []
    for name, method in methods.items():
        where = f"variant {name}" if name in variants else f"method {name}"
        for key, _ in leaves(method.overrides):
            _check_reserved(key, where)
        _validate(method.algorithm, method.overrides, where)
        _validate(method.algorithm, common, "common")
        for problem in problems:
            for seed in settings.seeds:
                config = run_config(settings, name, method, problem, seed, common)
                _, algo_cfg, _ = _validate(method.algorithm, config, f"{where} on {problem.label}")
                if seed == settings.seeds[0]:
                    _check_budget(settings.frames, name, algo_cfg)
                run_dir = root / "runs" / name / problem.label / f"seed{seed}"
                spec = RunSpec(name, problem, seed, method.algorithm, config, run_dir,
                               root / "logs" / name / problem.label / f"seed{seed}.log")
                _check_existing(spec, algo_cfg)
                runs.append(spec)
    return Plan(settings, methods, problems, runs)


def parse_variant(text: str, methods: Mapping[str, Method]) -> tuple[str, Method]:
    """``NAME:METHOD:key=value,key=value`` -> (NAME, METHOD's :class:`Method` with the overrides added)."""
    parts = text.split(":", 2)
    if len(parts) < 2:
        raise ConfigError("variant", f"expected NAME:METHOD:key=value,key=value, got {text!r}")
    name, base = parts[0].strip(), parts[1].strip()
    if not _NAME.fullmatch(name):
        raise ConfigError("variant", f"a variant's name must be letters, digits and _.+-, got {name!r} in {text!r}")
    if name in methods:
        raise ConfigError("variant", f"{name!r} is a method already; give the variant another name")
    if base not in methods:
        raise ConfigError(f"variant {name}", f"unknown method {base!r}; methods: {', '.join(methods)}")
    extra = parse_assignments(parts[2] if len(parts) == 3 else "", f"variant {name}")
    parent = methods[base]
    changes = ", ".join(f"{k}={_show(v)}" for k, v in leaves(extra)) or "no changes"
    return name, Method(parent.algorithm, merge(parent.overrides, extra), f"{base} with {changes}")


def run_config(settings: CompareConfig, name: str, method: Method, problem: Problem, seed: int,
               common: Mapping[str, Any]) -> dict[str, Any]:
    """The flat recipe config of one run: the method's overrides, the run defaults of a comparison
    (``threads=1``, no progress bar, W&B group and name), ``common=``, then problem, seed, budget and place."""
    run = f"{settings.name}-{name}-{problem.label}"
    defaults = {"threads": 1, "progress": False,
                "wandb": {"group": run, "name": f"{run}-seed{seed}",
                          "tags": [settings.name, name, problem.key, f"c{problem.coupling}"]}}
    fixed = {"env": {"name": problem.env_name, "coupling": problem.coupling}, "seed": seed,
             "max_frames": settings.frames, "out_dir": str(Path(settings.out_dir) / settings.name / "runs" / name),
             "name": problem.label, "resume": "auto"}
    return merge(method.overrides, defaults, common, fixed)


def _validate(algorithm: str, data: Mapping[str, Any], where: str):
    try:
        return parse(algorithm, data)
    except ConfigError as err:
        raise ConfigError(where, str(err)) from None


def frames_per_generation(algo_cfg) -> int | None:
    """Frames of one mainland generation: teams x episodes per team x steps (None: no mainland)."""
    mainland = getattr(algo_cfg, "mainland", None)
    if mainland is None:
        return None
    return mainland.population_size * getattr(algo_cfg, "episodes_per_team", 1) * algo_cfg.env.mining_config().max_steps


def _check_budget(frames: int, name: str, algo_cfg) -> None:
    per = frames_per_generation(algo_cfg)
    if per is not None and frames < per:
        raise ConfigError("frames", f"{frames:,} is below one generation of {name} "
                          f"({algo_cfg.mainland.population_size} teams x {per // algo_cfg.mainland.population_size} "
                          f"steps = {per:,} frames)")


def _check_existing(spec: RunSpec, algo_cfg) -> None:
    if (spec.run_dir / CONFIG_NAME).is_file():
        try:
            check_same_run(spec.run_dir, {"algorithm": spec.algorithm, "config": to_dict(algo_cfg)})
        except RunError as err:
            raise RunError(f"{spec.run_dir} holds another run than {spec.method} now defines ({err}); "
                           "use another name= (or remove that directory)") from None


# ---------------------------------------------------------------------------------------------------- run states
def run_state(run_dir: Path, budget: int) -> tuple[str, int | None]:
    """``("finished" | "resume" | "new" | "stale", frames)`` of a run directory for budget ``budget``.

    finished: log.txt's last status line is the end of a run at >= ``budget`` frames, with a checkpoint;
    resume: a checkpoint to continue; new: nothing there; stale: files but no checkpoint (a run that failed
    before its first checkpoint). ``frames``: the frames of the last end-of-run line (None: none).
    """
    if not run_dir.is_dir() or not any(run_dir.iterdir()):
        return "new", None
    if not (run_dir / CHECKPOINT_NAME).is_file():
        return "stale", None
    ended: int | None = None
    log = run_dir / "log.txt"
    for line in log.read_text(errors="replace").splitlines() if log.is_file() else []:
        if _START.search(line):
            ended = None
        elif match := _FINISH.search(line):
            ended = int(match["frames"].replace(",", ""))
    return ("finished" if ended is not None and ended >= budget else "resume"), ended


def _move_aside(run_dir: Path) -> Path:
    n = 1
    while (target := run_dir.with_name(f"{run_dir.name}.failed{n}")).exists():
        n += 1
    shutil.move(str(run_dir), str(target))
    return target


# ---------------------------------------------------------------------------------------------------- running
@dataclass
class Outcome:
    """How one run process ended: ``status`` is finished, crashed, interrupted or not run."""

    spec: RunSpec
    status: str
    returncode: int | None = None
    seconds: float = 0.0
    detail: str = ""


#: A run's process: ``python -c _ENTRY '<json: algorithm, config, imports>'``.
_ENTRY = "import sys; from daim_torchrl.compare import run_one; sys.exit(run_one(sys.argv[1]))"


class _Runner:
    """Starts run processes (each in its own session, so a Ctrl-C reaches them once, forwarded from here)."""

    def __init__(self, imports: Sequence[str]) -> None:
        self.imports = list(imports)
        self.lock = threading.Lock()
        self.live: set[subprocess.Popen] = set()
        self.stopping = False

    def run(self, spec: RunSpec, budget: int) -> Outcome:
        if self.stopping:
            return Outcome(spec, "not run")
        if run_state(spec.run_dir, budget)[0] == "stale":
            moved = _move_aside(spec.run_dir)
            note = f"moved {spec.run_dir} (no checkpoint) aside to {moved.name}"
        else:
            note = ""
        payload = json.dumps({"algorithm": spec.algorithm, "config": spec.config, "imports": self.imports})
        cmd = [sys.executable, "-c", _ENTRY, payload]
        threads = str(spec.config.get("threads", 1))
        env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
        spec.log_path.parent.mkdir(parents=True, exist_ok=True)
        start = time.monotonic()
        with spec.log_path.open("a") as fh:
            fh.write(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} {spec.title}: {sys.executable} -c {_ENTRY!r} "
                     f"'<{spec.algorithm} config>'{'; ' + note if note else ''}\n")
            fh.flush()
            with self.lock:
                if self.stopping:
                    return Outcome(spec, "not run")
                proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)
                self.live.add(proc)
            try:
                rc = proc.wait()
            finally:
                with self.lock:
                    self.live.discard(proc)
        seconds = time.monotonic() - start
        state, frames = run_state(spec.run_dir, budget)
        if rc == 0 and state == "finished":
            return Outcome(spec, "finished", rc, seconds)
        if rc in (128 + signal.SIGINT, 128 + signal.SIGTERM):
            return Outcome(spec, "interrupted", rc, seconds, "stopped at its checkpoint: repeat the command to continue")
        if rc:
            last = next((line.strip() for line in reversed(_tail(spec.log_path, 50)) if line.strip()), "")
            why = f"exit {rc}: {last}" if last else f"exit {rc}"
        else:
            why = f"exit 0 but log.txt ends at {frames} frames, not >= {budget:,}"
        return Outcome(spec, "crashed", rc, seconds, why)

    def interrupt(self) -> None:
        """SIGINT to every live run: the first asks it to checkpoint at its next generation boundary and stop,
        a second one quits it at once."""
        with self.lock:
            self.stopping = True
            for proc in self.live:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)


def _tail(path: Path, n: int, since: str = "=== ") -> list[str]:
    """The last ``n`` lines of ``path`` after its last line starting with ``since`` (this attempt's)."""
    if not path.is_file():
        return []
    lines = path.read_text(errors="replace").splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(since)]
    lines = lines[starts[-1] + 1:] if starts else lines
    return lines[-n:]


def execute(plan: Plan, todo: list[RunSpec], *, progress: bool = True) -> tuple[list[Outcome], bool]:
    """Run ``todo``, ``jobs`` processes at a time; one line per ended run. Returns (outcomes, interrupted)."""
    runner = _Runner(plan.settings.imports)
    budget = plan.settings.frames
    outcomes: list[Outcome] = []
    interrupted = False
    bar = tqdm(total=len(todo), unit="run", desc=plan.settings.name, disable=not progress or not todo, dynamic_ncols=True)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main_thread else None

    def on_term(_signum, _frame):
        raise KeyboardInterrupt

    if main_thread:
        signal.signal(signal.SIGTERM, on_term)
    pool = ThreadPoolExecutor(max_workers=plan.settings.jobs)
    try:
        futures = [pool.submit(runner.run, spec, budget) for spec in todo]
        pending = set(futures)
        while pending:
            try:
                for future in as_completed(pending):
                    pending.discard(future)
                    outcome = future.result()
                    outcomes.append(outcome)
                    bar.update(1)
                    _report(outcome, plan, len(outcomes), len(todo))
            except KeyboardInterrupt:
                if interrupted:  # a second one: the runs quit at once (their last checkpoints stay)
                    runner.interrupt()
                    raise
                interrupted = True
                tqdm.write("interrupted: asking the running runs to checkpoint and stop (repeat the command to "
                           "continue)", file=sys.stderr)
                runner.interrupt()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        bar.close()
        if main_thread:
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)
    return outcomes, interrupted


def _report(outcome: Outcome, plan: Plan, k: int, n: int) -> None:
    spec = outcome.spec
    head = f"[{k}/{n}] {spec.title}"
    if outcome.status == "finished":
        rows = run_rows(spec.run_dir)
        best = max((r["best_phi"] for r in rows), default=float("nan"))
        frames = rows[-1]["frames"] if rows else 0
        tqdm.write(f"{head}: finished, {frames:,} frames, best phi {best:.3f} ({outcome.seconds:.0f} s)")
    elif outcome.status == "crashed":
        lines = [f"{head}: FAILED ({outcome.detail}); last lines of {spec.log_path}:"]
        lines += [f"    {line}" for line in _tail(spec.log_path, 12)]
        log = _tail(spec.run_dir / "log.txt", 2)
        if log:
            lines.append(f"  {spec.run_dir / 'log.txt'}:")
            lines += [f"    {line}" for line in log]
        tqdm.write("\n".join(lines), file=sys.stderr)
    elif outcome.status == "interrupted":
        tqdm.write(f"{head}: interrupted ({outcome.detail})", file=sys.stderr)


# ---------------------------------------------------------------------------------------------------- results
def run_rows(run_dir: Path) -> list[dict[str, Any]]:
    """One dict per mainland generation of a run: frames, best_phi, best_phi_so_far, mean_phi (or None).

    The ``generation`` rows of ``metrics.csv`` holding ``mainland/best_phi``; an algorithm whose iteration is
    one generation (CCEA) logs ``iteration`` rows only, and those are taken. ``best_phi_so_far`` is the running
    maximum of ``best_phi`` (what ``mainland/best_phi_so_far`` logs, where a row has it).
    """
    rows = read_metrics(run_dir / METRICS_CSV)
    picked = [r for r in rows if r["kind"] == "generation" and "mainland/best_phi" in r]
    picked = picked or [r for r in rows if r["kind"] == "iteration" and "mainland/best_phi" in r]
    out, best = [], -math.inf
    for r in picked:
        best = max(best, r["mainland/best_phi"])
        out.append({"frames": int(r["frames"]), "best_phi": r["mainland/best_phi"], "best_phi_so_far": best,
                    "mean_phi": r.get("mainland/mean_phi")})
    return out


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
                missing: Sequence[tuple[RunSpec, str]], command: str) -> Path:
    """``table.md``: the command, the methods, best phi (running max) at the milestones, the missing runs.

    ``curves``: what :func:`_curves` returns for the finished runs."""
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
    lines += ["", "## Missing runs", ""]
    if missing:
        lines += [f"- {spec.title}: {why} (`{spec.log_path}`)" for spec, why in missing]
    else:
        lines.append("None: every run finished.")
    path.write_text("\n".join(lines) + "\n")
    return path


def _show(value: Any) -> str:
    """A value as it is written on the command line (``false``, ``null``, ``[a, b]``)."""
    return value if isinstance(value, str) else json.dumps(value)


def _seed_text(seeds: Sequence[int]) -> str:
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


# ---------------------------------------------------------------------------------------------------- main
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
    states = {spec: run_state(spec.run_dir, budget)[0] for spec in plan.runs}
    todo = [spec for spec in plan.runs if states[spec] != "finished"]
    counts = {k: sum(v == k for v in states.values()) for k in ("finished", "resume", "new", "stale")}
    print(f"{s.name}: {len(plan.runs)} runs ({counts['finished']} finished, {counts['resume']} to resume, "
          f"{counts['new'] + counts['stale']} to start), {min(s.jobs, max(len(todo), 1))} at a time, in {plan.root}/")
    if s.dry_run:
        for spec in todo:
            print(f"  {states[spec]:<8} {spec.title}  ->  {spec.run_dir}")
        return 0
    outcomes, interrupted = execute(plan, todo, progress=progress)
    by_spec = {o.spec: o for o in outcomes}
    finished, missing = [], []
    for spec in plan.runs:
        if run_state(spec.run_dir, budget)[0] == "finished":
            finished.append(spec)
            continue
        outcome = by_spec.get(spec)
        if outcome is not None and outcome.status == "crashed":
            why = f"crashed ({outcome.detail})"
        elif outcome is not None and outcome.status == "interrupted":
            why = "interrupted (checkpoint kept: repeat the command to continue)"
        else:
            why = "not run"
        missing.append((spec, why))
    plan.root.mkdir(parents=True, exist_ok=True)
    rows = write_summary(plan.root / "summary.csv", plan, finished)
    ends = {(spec.method, spec.problem.key, spec.problem.coupling, spec.seed): run_state(spec.run_dir, budget)[1]
            for spec in finished}
    curves = _curves(rows, ends)
    for (key, coupling), by_method in curves.items():
        plot_fitness(by_method, plan.root / f"fitness_{key}_c{coupling}.png", budget=budget,
                     title=f"{s.name}: {PROBLEMS[key]}, c={coupling}: best phi (running max), mean and 95% CI over seeds")
    write_table(plan.root / "table.md", plan, curves, missing, f"{prog} {shlex.join(argv)}".strip())
    print(f"{len(finished)}/{len(plan.runs)} runs finished; summary.csv, table.md, fitness_*.png in {plan.root}/")
    if missing:
        print(f"missing: {', '.join(spec.title for spec, _ in missing)} (see table.md)", file=sys.stderr)
    return 130 if interrupted else (1 if missing else 0)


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
              "fitness_<problem>_c<coupling>.png, table.md. Repeating the command skips finished runs and resumes",
              "the others. docs/results.md#comparing-methods-recipescomparepy"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """``recipes/compare.py``: :func:`compare` on ``sys.argv[1:]``, exiting with its code."""
    sys.exit(compare(sys.argv[1:] if argv is None else argv))


def run_one(payload: str) -> int:
    """The body of one run's process: import ``imports``, then ``run_recipe`` (resume="auto" is in the config)."""
    from daim_torchrl.recipe import RunInterrupted, run_recipe

    spec = json.loads(payload)
    for module in spec.get("imports", []):
        importlib.import_module(module)
    try:
        run_dir = run_recipe(spec["algorithm"], spec["config"])
    except (ConfigError, RunError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except RunInterrupted as err:
        print(str(err), file=sys.stderr)
        return err.exit_code
    print(f"run written to {run_dir}/")
    return 0


__all__ = ["METHODS", "PROBLEMS", "SUMMARY_COLUMNS", "CompareConfig", "Method", "Plan", "Problem", "RunSpec",
           "compare", "main", "make_plan", "parse_args", "parse_problem", "register_method", "run_one", "run_rows", "run_state",
           "t_interval", "t_quantile_975"]


if __name__ == "__main__":
    main()
