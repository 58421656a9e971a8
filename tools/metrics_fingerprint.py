"""Fingerprints of seeded smoke runs' metrics: the check that a refactor changes no behaviour.

    python tools/metrics_fingerprint.py --write before.json      # on the old code
    python tools/metrics_fingerprint.py --check before.json      # on the new code: exit 1 if any run differs

Runs CCEA (6 generations), DA-IM at the paper preset's settings (3 iterations), DA-IM with the fixes, DA-IM with
the learners' team (its learners update as one batched stack every generation), MERL, IM and MRL (3-4 iterations
each), then every method of ``compare.METHODS`` (``method:<name>``: the method's overrides shrunk to smoke sizes by
:func:`smoke`, with its champion scored on 4 fresh episodes every 1,000 frames), on CPU, ``threads=1``, and hashes
each run's ``metrics.csv`` without its wall-time columns (``time/...``): every other column (phi, frames, losses,
archive sizes, mu, lineage counts, ``eval/...``) must be bit-identical. A fingerprint file that lacks a run (written
before the run was added) counts it as differing; ``--only`` runs the named runs alone.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import sys
import tempfile
from pathlib import Path

from daim_torchrl.algorithms.daim import FIXES, LEARNERS
from daim_torchrl.compare import METHODS
from daim_torchrl.compare.methods import ALIASES
from daim_torchrl.config import merge
from daim_torchrl.recipe import run_recipe

_ISLAND = {"num_updates": 2, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
           "product_episodes": 1}
_DAIM = {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 2, "island": _ISLAND,
         "eav_states": 16, "replay": {"capacity": 2000, "episode_capacity": 64}, "max_iterations": 3}
_FIXES = merge(_DAIM, FIXES, {"island": {"explore": {"rollouts": 2, "random_frames": 100}}})

#: name -> (algorithm, recipe fields) of each fingerprinted run.
RUNS: dict[str, tuple[str, dict]] = {
    "ccea_cim": ("ccea", {"mainland": {"population_size": 6, "num_elites": 2}, "max_iterations": 6}),
    "ccea_cm": ("ccea", {"mainland": {"population_size": 6, "num_elites": 2}, "max_iterations": 6,
                         "env": {"name": "cooperative_mining"}}),
    "daim_cim": ("daim", _DAIM),
    "daim_cm_fixes": ("daim", merge(_FIXES, {"env": {"name": "cooperative_mining"}})),
    "daim_cim_learners": ("daim", merge(_FIXES, LEARNERS, {"learners_team": {"episodes": 2, "updates": 3}})),
    "merl_cim": ("merl", {"mainland": {"population_size": 4, "num_elites": 2}, "episodes_per_team": 2,
                          "learner_rollouts": 3, "burn_in": 64, "grad_steps_per_frame": 0.01,
                          "replay": {"capacity": 5000, "batch_size": 32}, "max_iterations": 4}),
    "im_cim": ("im", {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 1, "island_rollouts": 2,
                      "migrants": 2, "ppo": {"epochs": 1, "minibatch_size": 64}, "max_iterations": 3}),
    "mrl_cim": ("mrl", {"islands": 2, "episodes_per_island": 2, "species_per_class": 2,
                        "ppo": {"epochs": 2, "minibatch_size": 64}, "max_iterations": 3}),
}


#: Smoke sizes per algorithm, merged over a compare method's overrides (:func:`smoke`).
_SMOKE: dict[str, dict] = {
    "daim": _DAIM,
    "ccea": RUNS["ccea_cim"][1],
    "merl": RUNS["merl_cim"][1],
    "im": RUNS["im_cim"][1],
    "mrl": RUNS["mrl_cim"][1],
    "learners_team": {"episodes": 2, "updates": 3, "random_frames": 100, "replay": {"capacity": 2000},
                      "max_iterations": 4},
}


def smoke(algorithm: str, overrides: dict) -> dict:
    """A compare method's overrides at smoke sizes: ``_SMOKE[algorithm]`` over them, keeping what the method turns
    off (``es_steps=0``, ``learners_team.episodes=0``) off and shrinking what it turns on (the learners' team, theta^pg's
    own episodes)."""
    fields = merge(overrides, _SMOKE[algorithm])
    if algorithm == "daim":
        island = overrides.get("island", {})
        fields["island"]["es_steps"] = min(island.get("es_steps", 1), 1)
        if island.get("explore", {}).get("rollouts"):
            fields["island"]["explore"] = {"rollouts": 2, "random_frames": 100}
        if overrides.get("learners_team", {}).get("episodes"):
            fields["learners_team"] = {"episodes": 2, "updates": 3}
    return fields


for _name, _method in METHODS.items():
    if _name not in ALIASES:
        RUNS[f"method:{_name}"] = (_method.algorithm, merge(smoke(_method.algorithm, _method.overrides),
                                                              {"eval_every": 1000, "eval_episodes": 4}))


def fingerprint(metrics_csv: Path) -> tuple[str, int]:
    """SHA-256 of the csv's rows without its ``time/`` columns, and the number of rows."""
    with metrics_csv.open(newline="") as fh:
        rows = list(csv.reader(fh))
    keep = [i for i, name in enumerate(rows[0]) if not name.startswith("time/")]
    digest = hashlib.sha256()
    for row in rows:
        digest.update(("\x1f".join(row[i] if i < len(row) else "" for i in keep) + "\n").encode())
    return digest.hexdigest(), len(rows) - 1


def run_all(out: Path, names: list[str]) -> dict[str, dict]:
    prints = {}
    for name in names:
        algorithm, fields = RUNS[name]
        # training rows only unless the run asks for evaluation rows (the method runs)
        data = merge({"eval_every": 0}, fields, {"name": name.replace(":", "_"), "out_dir": str(out),
                                                 "progress": False, "plots": False, "threads": 1, "seed": 0})
        run_dir = run_recipe(algorithm, data)
        digest, rows = fingerprint(run_dir / "metrics.csv")
        prints[name] = {"sha256": digest, "rows": rows}
        print(f"{name:28s} {rows:3d} rows  {digest[:16]}", flush=True)
    return prints


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", type=Path, help="write the fingerprints to this JSON file")
    group.add_argument("--check", type=Path, help="compare with the fingerprints in this JSON file")
    parser.add_argument("--only", nargs="+", metavar="RUN", choices=list(RUNS), help="fingerprint these runs only")
    args = parser.parse_args(argv)
    names = args.only or list(RUNS)
    with tempfile.TemporaryDirectory() as tmp:
        prints = run_all(Path(tmp), names)
    if args.write:
        args.write.write_text(json.dumps(prints, indent=2) + "\n")
        print(f"wrote {args.write}")
        return 0
    before = json.loads(args.check.read_text())
    differ = [name for name in names if before.get(name) != prints[name]]
    for name in differ:
        print(f"DIFFERS: {name}: before {before.get(name)}, now {prints[name]}")
    print("bit-identical" if not differ else f"{len(differ)} of {len(names)} runs differ")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
