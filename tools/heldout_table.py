"""The held-out table of docs/results.md and the README's headline, computed from the saved batches in docs/data/.

    python tools/heldout_table.py              # print both blocks
    python tools/heldout_table.py --write      # write them between their markers in docs/results.md and README.md,
                                               # and each problem's docs/img/heldout_profile_<problem>_c<c>.png

Reads every ``docs/data/<batch>/`` holding ``evals.csv`` whose runs are on the held-out seeds (10 and up), takes
each run's champion ``eval_phi`` at ``--frames`` (its first evaluation at or past it; a run stopped by
``stop_solved`` holds its last), and tables per problem and method the IQM and mean over seeds with stratified
bootstrap 95% intervals, the probability that ``daim`` improves on the method (rliable) and on how many seeds
both ran ``daim`` scores higher (a seed draws the problem's map, the same one for every method but ``im``). The README block names
``daim`` and its strongest rival (the other method with the highest IQM) per problem. Under each problem's table,
its performance profiles (the methods at ``--frames``; :func:`write_profiles`). ``tests/test_heldout.py`` checks
that both files hold what this computes and that the figures they name exist.

**The screen** (issue 26's rule): a method whose first three held-out seeds (10-12) all score below 0.3 at 1 M
frames may stop there. Such a method, unless it has all five seeds at ``--frames``, is listed under its table as
stopped at the screen, with its 1 M values and ``daim``'s at 1 M beside them (the same budget). A method that
passed the screen but has no run at ``--frames`` yet (an ablation row whose 3 M runs are still to come) is listed
the same way, marked as waiting for its runs at ``--frames``. The ablation rows (``daim_no_*``) sit in the same
tables, after the baselines; the README block names no ablation as a rival.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from daim_torchrl.compare.evals import plot_profiles, value_at
from daim_torchrl.compare.merge import check_methods, read_evals_of
from daim_torchrl.compare.plan import PROBLEMS
from daim_torchrl.compare.stats import iqm_and_mean, probability_of_improvement

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data"
IMAGES = ROOT / "docs" / "img"
HELD_OUT = 10
MARKERS = {"results": ("<!-- heldout:start -->", "<!-- heldout:end -->"),
           "readme": ("<!-- headline:start -->", "<!-- headline:end -->")}
SCREEN_FRAMES, SCREEN_BELOW, SCREEN_SEEDS, FULL_SEEDS = 1_000_000, 0.3, (10, 11, 12), (10, 11, 12, 13, 14)
ORDER = ("daim", "daim_paper", "ccea", "learners_team", "merl", "merl_shaped", "im", "im_shaped", "mrl", "mrl_shaped",
         "daim_no_diversity", "daim_no_alignment", "daim_no_bonus", "daim_no_fire", "daim_no_team")
ABLATION = "daim_no_"


class Held(NamedTuple):
    """The held-out table at ``frames``: each of ``table``, ``stopped``, ``waiting`` maps (problem, coupling) ->
    method -> seed -> eval_phi (``table`` at ``frames``; the other two at the screen's 1 M, see
    :func:`screened`), ``daim_at_screen`` (problem, coupling) -> seed -> ``daim``'s eval_phi at 1 M, and
    ``notes``: what differs between the sources' ``methods.json`` for one method (commit or config,
    :func:`~daim_torchrl.compare.merge.check_methods`), which the table merges anyway and says so."""

    frames: int
    sources: list[Path]
    table: dict
    stopped: dict
    waiting: dict
    daim_at_screen: dict
    notes: tuple[str, ...] = ()


def at_budget(held: Held) -> dict:
    """``held.table`` without the methods stopped at the screen: (problem, coupling) -> method -> seed ->
    eval_phi, the rows, figures and README lines at the table's budget."""
    return {g: {m: v for m, v in ms.items() if m not in held.stopped.get(g, {})} for g, ms in held.table.items()}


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


def screened(full: dict, at_screen: dict) -> tuple[dict, dict]:
    """The methods shown at the screen's budget, 1 M frames, each (problem, coupling) -> method -> seed -> eval_phi
    at 1 M of seeds 10-12, as two dicts: those stopped at the screen (seeds 10-12 all below 0.3, and not all of
    seeds 10-14 scored in ``full``, the table's budget) and those that passed it with no run in ``full`` yet
    (waiting for their runs at the table's budget)."""
    stopped: dict = {}
    waiting: dict = {}
    for group, methods in at_screen.items():
        for method, values in methods.items():
            if method == "daim" or not all(s in values for s in SCREEN_SEEDS):
                continue
            at_full = full.get(group, {}).get(method, {})
            first = {s: values[s] for s in SCREEN_SEEDS}
            if all(v < SCREEN_BELOW for v in first.values()):
                if not all(s in at_full for s in FULL_SEEDS):
                    stopped.setdefault(group, {})[method] = first
            elif not at_full:
                waiting.setdefault(group, {})[method] = first
    return stopped, waiting


def _ordered(methods) -> list[str]:
    return sorted(methods, key=lambda m: (ORDER.index(m) if m in ORDER else len(ORDER), m))


def paired_wins(daim: dict[int, float] | None, other: dict[int, float]) -> str:
    """``"w/n"``: on how many of the n seeds both ran ``daim``'s ``eval_phi`` is above the other method's (the same
    seed draws the same map for both), or "" without ``daim``."""
    if daim is None:
        return ""
    shared = sorted(set(daim) & set(other))
    return f"{sum(daim[s] > other[s] for s in shared)}/{len(shared)}"


def _rows(methods: dict, daim: dict[int, float] | None, est: dict, label: str | None = None) -> list[str]:
    """The table rows of ``methods`` (``est``: their :func:`iqm_and_mean`), each against ``daim``'s values;
    ``label`` (rows at the screen's budget) follows the seed count."""
    lines = []
    for method in _ordered(methods):
        poi = "" if daim is None or method == "daim" else str(probability_of_improvement(
            np.array(list(daim.values())), np.array(list(methods[method].values()))))
        wins = paired_wins(daim, methods[method]) if method != "daim" else ""
        seeds = f"{len(methods[method])}, {label}" if label else str(len(methods[method]))
        lines.append(f"| `{method}` | {seeds} | {est[method]['iqm']} | {est[method]['mean']} | {poi} | {wins} |")
    return lines


def _estimates(methods: dict) -> dict:
    return iqm_and_mean({m: np.array(list(v.values())) for m, v in methods.items()})


def _names(methods) -> str:
    return ", ".join(f"`{m}`" for m in _ordered(methods))


def results_block(held: Held) -> str:
    """The per-problem tables of ``held``: the methods at its budget, then those shown at the screen's (stopped
    there, or waiting for their runs at the budget), each compared with ``daim`` at 1 M on the same seeds."""
    label, screen_label = f"{held.frames / 1e6:g} M", f"{SCREEN_FRAMES / 1e6:g} M"
    lines = [f"`eval_phi` at {label} frames on the held-out seeds (`python tools/heldout_table.py --write`, from "
             + ", ".join(f"`docs/data/{p.name}/`" for p in held.sources) + "):", ""]
    kept = at_budget(held)
    for group in sorted(set(held.table) | set(held.stopped) | set(held.waiting)):
        problem, coupling = group
        stopped, waiting = held.stopped.get(group, {}), held.waiting.get(group, {})
        methods = kept.get(group, {})
        lines += [f"**{PROBLEMS.get(problem, problem)}, c={coupling}**", "",
                  "| method | seeds | IQM | mean | P(daim > method) | daim higher, same seed |",
                  "|---|---|---|---|---|---|"]
        lines += _rows(methods, methods.get("daim"), _estimates(methods))
        if stopped or waiting:
            daim = held.daim_at_screen.get(group)
            at_screen = {**({"daim": daim} if daim else {}), **stopped, **waiting}
            est = _estimates(at_screen)
            lines += _rows(stopped, daim, est, f"stopped at {screen_label}")
            lines += _rows(waiting, daim, est, f"at {screen_label}, {label} to run")
            notes = []
            if stopped:
                notes.append(f"Stopped at the screen (seeds {SCREEN_SEEDS[0]}-{SCREEN_SEEDS[-1]} all below "
                             f"{SCREEN_BELOW} at {screen_label}): {_names(stopped)}.")
            if waiting:
                notes.append(f"Past the screen, their runs at {label} still to come: {_names(waiting)}.")
            beside = (f", beside `daim` at {screen_label} on the same seeds (IQM {est['daim']['iqm']})" if daim
                      else f"; `daim` has no held-out runs at {screen_label} yet")
            lines += ["", " ".join(notes) + f" These rows are at {screen_label} frames{beside}."]
        missing = [m for m in ORDER if m not in {**methods, **stopped, **waiting}]
        if missing:
            lines += ["", f"No held-out runs yet: {_names(missing)}."]
        if methods:
            lines += ["", f"![Performance profiles, {PROBLEMS.get(problem, problem)} c={coupling}, held-out seeds, "
                      f"{label} frames](img/{profile_name(group)})"]
        lines.append("")
    if held.notes:
        lines += ["Merged although their `methods.json` differ: " + "; ".join(held.notes) + ".", ""]
    return "\n".join(lines).rstrip() + "\n"


def profile_name(group: tuple[str, int]) -> str:
    """The file name of a problem's performance-profile figure in docs/img/."""
    return f"heldout_profile_{group[0]}_c{group[1]}.png"


def write_profiles(held: Held, directory: Path = IMAGES) -> list[Path]:
    """Per problem, the performance profiles (rliable's: the fraction of runs with ``eval_phi >= tau``, 95%
    bands) of the methods in ``held.table`` at its budget, those stopped at the screen left out."""
    written = []
    for group, methods in sorted(at_budget(held).items()):
        shown = {m: np.array(list(v.values())) for m, v in methods.items()}
        if shown:
            title = f"{PROBLEMS.get(group[0], group[0])} c={group[1]}, held-out seeds, {held.frames / 1e6:g} M frames"
            written.append(plot_profiles({m: shown[m] for m in _ordered(shown)}, directory / profile_name(group),
                                         title=title))
    return written


def readme_block(table: dict, frames: int) -> str:
    label = f"{frames / 1e6:g} M"
    lines = [f"On fresh episodes, at {label} frames, on held-out seeds 10-14 (IQM of the champion's phi over the seeds, "
             "95% stratified bootstrap interval; [docs/results.md](docs/results.md)):", ""]
    for (problem, coupling), methods in sorted(table.items()):
        if "daim" not in methods:
            lines.append(f"- {PROBLEMS.get(problem, problem)}, c={coupling}: no held-out runs of `daim` at {label} "
                         "yet.")
            continue
        est = iqm_and_mean({m: np.array(list(v.values())) for m, v in methods.items()})
        rivals = [m for m in methods if m != "daim" and not m.startswith(ABLATION)]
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


def compute(frames: int, data: Path = DATA) -> Held:
    """The held-out table at ``frames`` from the saved batches in ``data``, with the methods shown at the screen."""
    full_sources = batches(data, frames)
    screen_sources = batches(data, SCREEN_FRAMES)
    table = scores(full_sources, frames)
    at_screen = scores(screen_sources, SCREEN_FRAMES)
    stopped, waiting = screened(table, at_screen)
    shown = {g: {**stopped.get(g, {}), **waiting.get(g, {})} for g in set(stopped) | set(waiting)}
    daim_at_screen = {g: {s: v for s, v in ms["daim"].items() if s in SCREEN_SEEDS}
                      for g, ms in at_screen.items() if g in shown and "daim" in ms}
    used = {p for p in screen_sources if any(scores([p], SCREEN_FRAMES).get(g, {}).keys() & set(ms)
                                             for g, ms in shown.items())}
    sources = sorted(set(full_sources) | used)
    notes = tuple(n.replace(f"{data}/", "") for n in check_methods(sources, force=True))
    return Held(frames, sources, table, stopped, waiting, daim_at_screen, notes)


def blocks_of(held: Held) -> dict[str, str]:
    """``{"results": ..., "readme": ...}`` of ``held``; the README names no screened method."""
    return {"results": results_block(held), "readme": readme_block(at_budget(held), held.frames)}


def render(frames: int, data: Path = DATA) -> tuple[list[Path], dict[str, str]]:
    """The sources and the two blocks, ``{"results": ..., "readme": ...}``; the README names no screened method."""
    held = compute(frames, data)
    return held.sources, blocks_of(held)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3_000_000)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    held = compute(args.frames)
    blocks = blocks_of(held)
    if not args.write:
        print(blocks["results"], "\n", blocks["readme"], sep="")
        return 0
    for path in write_profiles(held):
        print(f"wrote {path}")
    for key, path in (("results", ROOT / "docs" / "results.md"), ("readme", ROOT / "README.md")):
        path.write_text(replace_block(path.read_text(), MARKERS[key], blocks[key]))
        print(f"wrote the {key} block into {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
