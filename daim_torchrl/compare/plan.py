"""A comparison's settings (:class:`CompareConfig`, ``key=value`` parsing) and its plan of runs, every input checked before any work."""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal

import yaml

from daim_torchrl.compare.methods import _NAME, METHODS, REWARD, Method
from daim_torchrl.config import ConfigError, from_dict, leaves, merge, parse_frames, to_dict
from daim_torchrl.learner_reward import RewardConfig
from daim_torchrl.recipe import parse
from daim_torchrl.rundir import CONFIG_NAME, RunError, check_same_run
from daim_torchrl.validation import Validated, param

#: ``stop_solved=true``: a run stops once its champion's phi on fresh episodes reaches this.
SOLVED_EVAL_PHI = 0.99

#: Short problem names (``problems=cim_c3``) -> ``env.name``.
PROBLEMS = {"cim": "common_interest_mining", "cm": "cooperative_mining"}

#: Run fields compare.py sets itself, and the option that sets them: a method, variant or ``common=`` that
#: names one is refused.
RESERVED = {
    "seed": "seeds=",
    "max_frames": "frames=",
    "max_iterations": "frames=",
    "stop_phi": "stop_solved=",
    "stop_eval_phi": "stop_solved=",
    "eval_every": "milestones=",
    "out_dir": "out_dir= and name=",
    "name": "the run directory's layout",
    "resume": "resume='auto', always",
    "env.name": "problems=",
    "env.coupling": "problems=",
}


@dataclass
class CompareConfig(Validated):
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
    frames: int = param(3_000_000, ge=1)
    """Frame budget of every run (``3M``, ``500k`` also read); the paper's Figures 3 and 4 run 3 M."""
    jobs: int = param(default_factory=lambda: os.cpu_count() or 1, ge=1)
    """Run processes at a time (default: this machine's cores; each run uses ``threads=1``)."""
    stop_solved: bool = False
    """Stop a run once its champion scores ``eval_phi >= 0.99`` on fresh episodes (the recipe's
    ``stop_eval_phi=0.99``), never on one lucky episode; it then holds that ``eval_phi`` (and its best phi's
    running max) to the end of the budget, and the tables show it so. The other runs use the whole budget. Needs
    ``diversity=false`` (runs would end at different frame counts)."""
    milestones: tuple[int, ...] = (500_000, 1_000_000, 2_000_000, 3_000_000)
    """Frames at which table.md and stats.md give their values; every run evaluates its champion on fresh episodes
    at their greatest common divisor of frames (and at its end)."""
    out_dir: str = "runs"
    """The comparison goes to ``<out_dir>/<name>/``."""
    common: tuple[str, ...] = ()
    """``key=value`` recipe fields for every run (``common=device=cuda,logger=none``)."""
    imports: tuple[str, ...] = ()
    """Python modules imported here and in every run's process first: where other algorithms and methods register."""
    dry_run: bool = False
    """Print the runs that would start or resume and stop."""
    backend: Literal["local", "ray"] = "local"
    """Where runs execute: "local" (``jobs`` processes on this machine) or "ray" (one Ray task per run,
    ``daim_torchrl.compare.ray_backend``; ``pip install 'daim-torchrl[distributed]'``)."""
    ray_address: str = ""
    """``backend=ray``: the address of a running Ray cluster to join (``host:port``); empty starts a local cluster
    of ``jobs`` CPUs for the comparison."""
    diversity: bool = True
    """Write Table 1 (``eav.md``: EAV per class and method), Figure 6 (``behavior_<problem>.png``) and Figure 5
    (``phylogeny_<problem>.png``) from the finished runs' final elite teams and DA-IM's lineage
    (``daim_torchrl.compare.diversity``)."""

    def check(self) -> None:
        if not _NAME.fullmatch(self.name):
            self.fail("name", "letters, digits and _.+- (a directory name)")
        for key in ("methods", "problems", "seeds"):
            values = getattr(self, key)
            if not values:
                self.fail(key, "at least one value")
            twice = next((v for i, v in enumerate(values) if v in values[:i]), None)
            if twice is not None:
                raise ConfigError(f"{type(self).__name__}.{key}", f"must be distinct values, got {twice!r} twice")
        if any(s < 0 for s in self.seeds):
            self.fail("seeds", "integers >= 0")
        if self.ray_address and self.backend != "ray":
            self.fail("ray_address", f"empty under backend={self.backend!r} (it is for backend=ray)")
        if self.stop_solved and self.diversity:
            self.fail("stop_solved", "false with diversity=true (stopped runs end at different frame counts, so Table 1 "
                      "and Figures 5-6 would compare populations of different ages; add diversity=false)")
        if any(m < 1 for m in self.milestones):
            self.fail("milestones", "frame counts >= 1")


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


def _items(text: str) -> list[str]:
    text = text.strip()
    if text.startswith("[") and text.endswith("]"):
        text = text[1:-1]
    return _split(text)


def parse_seeds(text: str) -> list[Any]:
    """``seeds=`` as compare.py reads it: ``0-9``, ``10,11,12``, ``[3,5-6]`` -> a list, each range expanded.

    Raises:
        ConfigError: an empty range (``5-3``).
    """
    out: list[Any] = []
    for item in _items(text):
        match = re.fullmatch(r"(\d+)-(\d+)", item)
        if match:
            lo, hi = int(match[1]), int(match[2])
            if lo > hi:
                raise ConfigError("seeds", f"empty range {item!r}")
            out.extend(range(lo, hi + 1))
        else:
            out.append(_scalar(item))
    return out


def _list_value(key: str, text: str) -> list[Any]:
    if key == "seeds":
        return parse_seeds(text)
    items = _items(text)
    if key == "milestones":
        return [frame_count(key, item) for item in items]
    return items


def frame_count(key: str, text: str) -> Any:
    """A frame count: ``3000000``, ``3M``, ``2.5M``, ``500k`` (:func:`~daim_torchrl.config.parse_frames`)."""
    value = parse_frames(key, text)
    return _scalar(text) if value is None else value  # from_dict names the field and the expected type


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
                    if problem is problems[0]:
                        _warn_unshaped(name, algo_cfg)
                run_dir = root / "runs" / name / problem.label / f"seed{seed}"
                spec = RunSpec(name, problem, seed, method.algorithm, config, run_dir,
                               root / "logs" / name / problem.label / f"seed{seed}.log")
                _check_existing(spec, algo_cfg)
                runs.append(spec)
    return Plan(settings, methods, problems, runs)


def learner_reward_of(algo_cfg):
    """An algorithm config's learner reward (``RewardConfig``: DA-IM's ``island.reward``, the others' ``reward``),
    or None where it has none (CCEA)."""
    return getattr(getattr(algo_cfg, "island", algo_cfg), "reward", None)


def _warn_unshaped(name: str, algo_cfg) -> None:
    """One warning line when a method named ``*_shaped`` runs on a learner reward other than ``daim``'s (the
    fields that differ, with ``daim``'s values)."""
    if not name.endswith("_shaped"):
        return
    reward = learner_reward_of(algo_cfg)
    if reward is None:
        return
    daim = RewardConfig(**REWARD)
    differ = [f"{f.name}={getattr(reward, f.name):g} (daim's {getattr(daim, f.name):g})" for f in fields(reward)
              if getattr(reward, f.name) != getattr(daim, f.name)]
    if differ:
        print(f"warning: method {name} is named shaped but its learner reward is not daim's: {', '.join(differ)}",
              file=sys.stderr)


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
             "name": problem.label, "resume": "auto", "stop_phi": None,
             "stop_eval_phi": SOLVED_EVAL_PHI if settings.stop_solved else None,
             "eval_every": math.gcd(*settings.milestones, settings.frames)}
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
            check_same_run(spec.run_dir, {"algorithm": spec.algorithm, "config": to_dict(algo_cfg)},
                           to_dict(type(algo_cfg)()))
        except RunError as err:
            raise RunError(f"{spec.run_dir} holds another run than {spec.method} now defines ({err}); "
                           "use another name= (or remove that directory)") from None


def _show(value: Any) -> str:
    """A value as it is written on the command line (``false``, ``null``, ``[a, b]``)."""
    return value if isinstance(value, str) else json.dumps(value)


def _seed_text(seeds: Sequence[int]) -> str:
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))
