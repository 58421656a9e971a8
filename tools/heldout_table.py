"""The held-out table of docs/results.md and the README's headline, computed from the saved batches in docs/data/.

    python tools/heldout_table.py              # print both blocks
    python tools/heldout_table.py --write      # write them between their markers in docs/results.md and README.md

Reads every ``docs/data/<batch>/`` holding ``evals.csv`` whose runs are on the held-out seeds (10 and up), takes
each run's champion ``eval_phi`` at ``--frames`` (its first evaluation at or past it; a run stopped by
``stop_solved`` holds its last), and tables per problem and method the IQM and mean over seeds with stratified
bootstrap 95% intervals, the probability that ``daim`` improves on the method (rliable) and on how many seeds
both ran ``daim`` scores higher (a seed draws the problem's map, the same one for every method but ``im``). The README block names
``daim`` and its strongest rival (the other method with the highest IQM) per problem. ``tests/test_heldout.py``
checks that both files hold what this computes.

**The screen** (issue 26's rule): a method whose first three held-out seeds (10-12) all score below 0.3 at 1 M
frames may stop there. Such a method, unless it has all five seeds at ``--frames``, is listed under its table as
stopped at the screen, with its 1 M values and ``daim``'s at 1 M beside them (the same budget). The ablation
methods (``daim_no_*``) have their own table in docs/results.md and are left out here.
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
SCREEN_FRAMES, SCREEN_BELOW, SCREEN_SEEDS, FULL_SEEDS = 1_000_000, 0.3, (10, 11, 12), (10, 11, 12, 13, 14)
ORDER = ("daim", "daim_paper", "ccea", "learners_team", "merl", "merl_shaped", "im", "im_shaped", "mrl", "mrl_shaped",
         "daim_no_diversity", "daim_no_alignment", "daim_no_bonus", "daim_no_fire", "daim_no_team")


def batches(data: Path = DATA, frames: int | None = None) -> list[Path]:
    """The saved batches with evaluations; given ``frames``, only those with a held-out run scored at ``frames``
    (a 1 M-frame screen is no source of the 3 M table)."""
    found = sorted(p for p in data.iterdir() if (p / "evals.csv").is_file() or (p / "evals.csv.gz").is_file())
    return found if frames is None else [p for p in found if scores([p], frames)]


def scores(directories: list[Path], frames: int) -> dict[tuple[str, int], dict[str, dict[int, float]]]:
    """(problem, coupling) -> method -> held-out seed -> eval_phi at ``frames`` (the ablations left out)."""
    evals, ends = read_evals_of(directories)
    out: dict = {}
    for (method, problem, coupling, seed), runs in evals.items():
        if seed < HELD_OUT or method.startswith("daim_no_"):
            continue
        value = value_at(runs, frames, end=ends.get((method, problem, coupling, seed)))
        if value is not None:
            out.setdefault((problem, coupling), {}).setdefault(method, {})[seed] = value
    return out


def screened(full: dict, at_screen: dict) -> dict[tuple[str, int], dict[str, dict[int, float]]]:
    """(problem, coupling) -> method -> seed -> eval_phi at 1 M of the methods stopped at the screen: seeds 10-12
    all scored at 1 M and all below 0.3, and not all of seeds 10-14 scored in ``full`` (the table's budget)."""
    out: dict = {}
    for group, methods in at_screen.items():
        for method, values in methods.items():
            if method == "daim" or not all(s in values for s in SCREEN_SEEDS):
                continue
            if all(values[s] < SCREEN_BELOW for s in SCREEN_SEEDS) and \
                    not all(s in full.get(group, {}).get(method, {}) for s in FULL_SEEDS):
                out.setdefault(group, {})[method] = {s: values[s] for s in SCREEN_SEEDS}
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


def _rows(methods: dict, daim: dict[int, float] | None, est: dict, screen: bool = False) -> list[str]:
    """The table rows of ``methods`` (``est``: their :func:`iqm_and_mean`), each against ``daim``'s values."""
    lines = []
    for method in _ordered(methods):
        if screen and method == "daim":
            continue
        poi = "" if daim is None or method == "daim" else str(probability_of_improvement(
            np.array(list(daim.values())), np.array(list(methods[method].values()))))
        wins = paired_wins(daim, methods[method]) if method != "daim" else ""
        seeds = f"{len(methods[method])}, stopped at 1 M" if screen else str(len(methods[method]))
        lines.append(f"| `{method}` | {seeds} | {est[method]['iqm']} | {est[method]['mean']} | {poi} | {wins} |")
    return lines


def _estimates(methods: dict) -> dict:
    return iqm_and_mean({m: np.array(list(v.values())) for m, v in methods.items()})


def results_block(table: dict, frames: int, sources: list[Path], screen: dict | None = None,
                  daim_at_screen: dict | None = None) -> str:
    """The per-problem tables; ``screen`` (from :func:`screened`) adds the methods stopped at 1 M, each compared
    with ``daim_at_screen`` (problem -> seed -> ``daim``'s eval_phi at 1 M)."""
    label = f"{frames / 1e6:g} M"
    screen, daim_at_screen = screen or {}, daim_at_screen or {}
    lines = [f"`eval_phi` at {label} frames on the held-out seeds (`python tools/heldout_table.py --write`, from "
             + ", ".join(f"`docs/data/{p.name}/`" for p in sources) + "):", ""]
    for group in sorted(set(table) | set(screen)):
        problem, coupling = group
        stopped = screen.get(group, {})
        methods = {m: v for m, v in table.get(group, {}).items() if m not in stopped}
        lines += [f"**{PROBLEMS.get(problem, problem)}, c={coupling}**", "",
                  "| method | seeds | IQM | mean | P(daim > method) | daim higher, same seed |",
                  "|---|---|---|---|---|---|"]
        lines += _rows(methods, methods.get("daim"), _estimates(methods))
        if stopped:
            daim = daim_at_screen.get(group)
            at_screen = {**({"daim": daim} if daim else {}), **stopped}
            est = _estimates(at_screen)
            lines += _rows(at_screen, daim, est, screen=True)
            lines += ["", f"Stopped at the screen (seeds {SCREEN_SEEDS[0]}-{SCREEN_SEEDS[-1]} all below {SCREEN_BELOW} at "
                      f"{SCREEN_FRAMES / 1e6:g} M): " + ", ".join(f"`{m}`" for m in _ordered(stopped)) + "; their "
                      f"rows are at {SCREEN_FRAMES / 1e6:g} M frames, beside `daim` at {SCREEN_FRAMES / 1e6:g} M on the same seeds"
                      + (f" (IQM {est['daim']['iqm']})" if daim else "") + "."]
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


def compute(frames: int, data: Path = DATA):
    """(sources, table at ``frames``, the methods stopped at the screen, ``daim`` at the screen's budget)."""
    full_sources = batches(data, frames)
    screen_sources = batches(data, SCREEN_FRAMES)
    table = scores(full_sources, frames)
    at_screen = scores(screen_sources, SCREEN_FRAMES)
    screen = screened(table, at_screen)
    daim_at_screen = {g: {s: v for s, v in ms["daim"].items() if s in SCREEN_SEEDS}
                      for g, ms in at_screen.items() if g in screen and "daim" in ms}
    used = {p for p in screen_sources if any(scores([p], SCREEN_FRAMES).get(g, {}).keys() & set(ms)
                                             for g, ms in screen.items())}
    return sorted(set(full_sources) | used), table, screen, daim_at_screen


def render(frames: int, data: Path = DATA) -> tuple[list[Path], dict[str, str]]:
    """The sources and the two blocks, ``{"results": ..., "readme": ...}``; the README names no screened method."""
    sources, table, screen, daim_at_screen = compute(frames, data)
    kept = {g: {m: v for m, v in ms.items() if m not in screen.get(g, {})} for g, ms in table.items()}
    return sources, {"results": results_block(table, frames, sources, screen, daim_at_screen),
                     "readme": readme_block(kept, frames)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3_000_000)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    _, blocks = render(args.frames)
    if not args.write:
        print(blocks["results"], "\n", blocks["readme"], sep="")
        return 0
    for key, path in (("results", ROOT / "docs" / "results.md"), ("readme", ROOT / "README.md")):
        path.write_text(replace_block(path.read_text(), MARKERS[key], blocks[key]))
        print(f"wrote the {key} block into {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
