"""Plots and a table from several compare.py outputs at once (saved ``summary.csv`` + ``ends.csv``, or ``.gz``).

    python tools/merge_comparisons.py docs/data/b13 runs/glB --budget 3M --out runs/merged
    python tools/merge_comparisons.py docs/data/b13 --methods merl,im --milestones 500k,1M,3M

Writes ``<out>/fitness_<problem>_c<c>.png`` (Figures 3 and 4: one line per method, 95% bands over seeds),
``<out>/table.md`` and, from the directories' ``evals.csv``, ``<out>/stats.md`` and ``profile_*.png`` (the champion
on fresh episodes, rliable's IQM, intervals and probabilities of improvement). A method run on different commits
or configs in two directories (their ``methods.json``) is refused unless ``--force``. A run may be in one directory only; a run that ``stop_solved`` ended holds phi 1.0 to
``--budget`` (:func:`daim_torchrl.compare.merge.read_comparisons`).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from daim_torchrl.compare import frame_count
from daim_torchrl.compare.merge import merge_comparisons
from daim_torchrl.compare.plan import parse_seeds
from daim_torchrl.config import ConfigError


def frames_arg(text: str) -> int:
    """A frame count as compare.py reads one (``3M``, ``500k``, ``3000000``)."""
    try:
        value = frame_count("frames", text)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(str(err)) from err
    if not isinstance(value, int) or value < 1:
        raise argparse.ArgumentTypeError(f"expected a frame count such as 3M or 500k, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", type=Path, nargs="+", help="compare.py output directories (runs/<name>)")
    parser.add_argument("--budget", type=frames_arg, default=3_000_000, help="frames on the x axis (default 3M)")
    parser.add_argument("--milestones", type=lambda t: [frames_arg(x) for x in t.split(",")],
                        default=[500_000, 1_000_000, 2_000_000, 3_000_000], help="table columns (default 500k,1M,2M,3M)")
    parser.add_argument("--methods", type=lambda t: t.split(","), default=None, help="only these, in this order")
    parser.add_argument("--out", type=Path, default=Path("runs/merged"), help="where the plots and table.md go")
    parser.add_argument("--seeds", type=parse_seeds, default=None,
                        help="only these seeds (10-12 or 10,11,12, as compare.py's seeds=), for methods run on more seeds than others")
    parser.add_argument("--force", action="store_true",
                        help="merge a method run on different commits or configs (table.md says so)")
    args = parser.parse_args(argv)
    command = "python tools/merge_comparisons.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    try:
        written = merge_comparisons(args.dirs, args.out, budget=args.budget, milestones=args.milestones,
                                    command=command, methods=args.methods, force=args.force, seeds=args.seeds)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {', '.join(p.name for p in written)} in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
