"""The held-out table of docs/results.md and the README's headline, computed from the saved batches in docs/data/.

    python tools/heldout_table.py              # print both blocks
    python tools/heldout_table.py --write      # write them between their markers in docs/results.md and README.md

Reads every ``docs/data/<batch>/`` holding ``evals.csv`` whose runs are on the held-out seeds (10 and up), takes
each run's champion ``eval_phi`` at ``--frames`` (its first evaluation at or past it; a run stopped by
``stop_solved`` holds its last), and tables per problem and method the IQM and mean over seeds with stratified
bootstrap 95% intervals, the probability that ``daim`` improves on the method (rliable) and on how many seeds
both ran ``daim`` scores higher (a seed draws the problem's map, so the same seed is the same instance). The README block names
``daim`` and its strongest rival (the other method with the highest IQM) per problem. ``tests/test_heldout.py``
checks that both files hold what this computes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from daim_torchrl.compare.evals import value_at
from daim_torchrl.compare.merge import read_evals_of
from daim_torchrl.compare.plan import PROBLEMS
from daim_torchrl.compare.stats import iqm_and_mean, probability_of_improvement

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data"
HELD_OUT = 10
MARKERS = {"results": ("<!-- heldout:start -->", "<!-- heldout:end -->"),
           "readme": ("<!-- headline:start -->", "<!-- headline:end -->")}
ORDER = ("daim", "daim_paper", "ccea", "learners_team", "merl", "merl_shaped", "im", "im_shaped", "mrl", "mrl_shaped",
         "daim_no_diversity", "daim_no_alignment", "daim_no_bonus", "daim_no_fire", "daim_no_team")


def batches(data: Path = DATA, frames: int | None = None) -> list[Path]:
    """The saved batches with evaluations; given ``frames``, only those with a held-out run scored at ``frames``
    (a 1 M-frame screen is no source of the 3 M table)."""
    found = sorted(p for p in data.iterdir() if (p / "evals.csv").is_file() or (p / "evals.csv.gz").is_file())
    return found if frames is None else [p for p in found if scores([p], frames)]


def scores(directories: list[Path], frames: int) -> dict[tuple[str, int], dict[str, dict[int, float]]]:
    """(problem, coupling) -> method -> held-out seed -> eval_phi at ``frames``."""
    evals, ends = read_evals_of(directories)
    out: dict = {}
    for (method, problem, coupling, seed), runs in evals.items():
        if seed < HELD_OUT:
            continue
        value = value_at(runs, frames, end=ends.get((method, problem, coupling, seed)))
        if value is not None:
            out.setdefault((problem, coupling), {}).setdefault(method, {})[seed] = value
    return out


def _ordered(methods) -> list[str]:
    return sorted(methods, key=lambda m: (ORDER.index(m) if m in ORDER else len(ORDER), m))


def paired_wins(daim: dict[int, float] | None, other: dict[int, float]) -> str:
    """``"w/n"``: on how many of the n seeds both ran ``daim``'s ``eval_phi`` is above the other method's (the same
    seed draws the same map for both), or "" without ``daim``."""
    if daim is None:
        return ""
    shared = sorted(set(daim) & set(other))
    return f"{sum(daim[s] > other[s] for s in shared)}/{len(shared)}"


def results_block(table: dict, frames: int, sources: list[Path]) -> str:
    label = f"{frames / 1e6:g} M"
    lines = [f"`eval_phi` at {label} frames on the held-out seeds (`python tools/heldout_table.py --write`, from "
             + ", ".join(f"`docs/data/{p.name}/`" for p in sources) + "):", ""]
    for (problem, coupling), methods in sorted(table.items()):
        lines += [f"**{PROBLEMS.get(problem, problem)}, c={coupling}**", "",
                  "| method | seeds | IQM | mean | P(daim > method) | daim higher, same seed |",
                  "|---|---|---|---|---|---|"]
        est = iqm_and_mean({m: np.array(list(v.values())) for m, v in methods.items()})
        daim = np.array(list(methods["daim"].values())) if "daim" in methods else None
        for method in _ordered(methods):
            poi = "" if daim is None or method == "daim" else str(probability_of_improvement(
                daim, np.array(list(methods[method].values()))))
            lines.append(f"| `{method}` | {len(methods[method])} | {est[method]['iqm']} | {est[method]['mean']} | "
                         f"{poi} | {paired_wins(methods.get('daim'), methods[method]) if method != 'daim' else ''} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def readme_block(table: dict, frames: int) -> str:
    label = f"{frames / 1e6:g} M"
    lines = [f"On fresh episodes, at {label} frames, on held-out seeds 10-14 (IQM of the champion's phi over the seeds, "
             "95% stratified bootstrap interval; [docs/results.md](docs/results.md)):", ""]
    for (problem, coupling), methods in sorted(table.items()):
        if "daim" not in methods:
            continue
        est = iqm_and_mean({m: np.array(list(v.values())) for m, v in methods.items()})
        rivals = [m for m in methods if m != "daim"]
        text = f"- {PROBLEMS.get(problem, problem)}, c={coupling}: `daim` {est['daim']['iqm']}"
        if rivals:
            best = max(rivals, key=lambda m: est[m]["iqm"].value)
            poi = probability_of_improvement(np.array(list(methods["daim"].values())),
                                             np.array(list(methods[best].values())))
            text += (f"; its strongest rival `{best}` {est[best]['iqm']}; P(daim > {best}) = {poi} "
                     f"({len(methods['daim'])} and {len(methods[best])} seeds)")
        else:
            text += f" ({len(methods['daim'])} seeds)"
        lines.append(text + ".")
    return "\n".join(lines) + "\n"


def replace_block(text: str, markers: tuple[str, str], block: str) -> str:
    start, end = markers
    if start not in text or end not in text:
        raise ValueError(f"markers {start} ... {end} not found")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{start}\n{block}{end}{tail}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3_000_000)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    sources = batches(frames=args.frames)
    table = scores(sources, args.frames)
    blocks = {"results": results_block(table, args.frames, sources), "readme": readme_block(table, args.frames)}
    if not args.write:
        print(blocks["results"], "\n", blocks["readme"], sep="")
        return 0
    for key, path in (("results", ROOT / "docs" / "results.md"), ("readme", ROOT / "README.md")):
        path.write_text(replace_block(path.read_text(), MARKERS[key], blocks[key]))
        print(f"wrote the {key} block into {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
