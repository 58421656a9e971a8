"""Parse the offline W&B runs of an experiment (``<out_dir>/<name>/seed*/wandb``) and print what a dashboard gets.

    WANDB_MODE=offline python recipes/daim_cim.py --multirun seed=0,1 logger=wandb max_frames=300000
    python tools/wandb_summary.py runs/daim_cim

For each seed: the run's group, name, job type and tags, the history's rows and x-axis (``frames``: present
in every metric row, rising), whether any ``*/step`` axis crept in, the images, videos and artifacts logged,
and whether the config holds the run settings and no package list. No network (``read_wandb_offline_run``).
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

from daim_torchrl.wandb_offline import read_wandb_offline_run


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", type=Path, help="<out_dir>/<name>, holding seed*/ run directories")
    args = parser.parse_args(argv)
    print("| seed dir | group | name | job type | tags | rows | frames axis | */step keys | images | videos | artifacts | config |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for run_dir in sorted(args.experiment.glob("seed*")):
        run = read_wandb_offline_run(run_dir)
        metric_rows = [h for h in run.history if "mainland/best_phi" in h]
        frames = [h["frames"] for h in metric_rows]
        rising = all(b >= a for a, b in itertools.pairwise(frames)) and all("frames" in h for h in run.history)
        step_keys = sorted({k for h in run.history for k in h if k.endswith("/step")})
        config = run.config
        config_ok = "max_frames" in config.get("run", {}) and "env" in config.get("config", {})
        no_packages = "env" not in config  # TorchRL's log_env_packages would put the pip list under a top-level "env"
        print(
            f"| {run_dir.name} | {run.group} | {run.name} | {run.job_type} | {','.join(run.tags) or '-'} | "
            f"{len(run.history)} ({len(metric_rows)} metric rows) | {'frames, rising' if rising else 'NOT monotone'} "
            f"({frames[0]:,.0f} to {frames[-1]:,.0f}) | {', '.join(step_keys) or 'none'} | {', '.join(run.images) or '-'} | "
            f"{', '.join(run.videos) or '-'} | {', '.join(n for n, _ in run.artifacts) or '-'} | "
            f"{'run settings + algorithm, no package list' if config_ok and no_packages else 'INCOMPLETE'} |"
        )


if __name__ == "__main__":
    main()
