"""Bytes DA-IM's island actors move per iteration (``backend=ray``) at the laptop presets, three iterations each.

    python benchmarks/ray_bytes.py

Prints ``distributed/bytes_sent`` and ``bytes_received`` per iteration and the run's bytes by message. Bytes do not
depend on the machine's speed (a local Ray cluster of this machine's CPUs).
"""

from __future__ import annotations

import argparse
import os
import warnings

import torch

from daim_torchrl.algorithms import DAIM, DAIMConfig
from daim_torchrl.algorithms.daim_ray import RayIslands


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    warnings.simplefilter("ignore")  # the clamp warning where the machine has fewer CPUs than islands
    torch.set_num_threads(1)
    for preset in ("daim_fixes", "daim"):
        algo = DAIM(DAIMConfig.preset(preset))
        runner = RayIslands.attach(algo)
        for i in range(3):
            m = algo.step()
            print(f"{preset} iteration {i}: sent {m['distributed/bytes_sent'] / 1e6:.1f} MB, received "
                  f"{m['distributed/bytes_received'] / 1e6:.1f} MB, frames {algo.frames:,}")
        print(preset, "by message (MB):", {k: round(v / 1e6, 2) for k, v in sorted(runner.bytes_by.items())})
        runner.close()


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
