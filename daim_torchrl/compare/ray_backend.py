"""``compare.py backend=ray``: every run of a comparison is one Ray task.

A task runs the same run process as ``backend=local`` (``python -c ... run_one``, its output appended to the run's
log) on whatever node Ray gives it, one CPU each; the driver gathers the outcomes as today and writes the same
summary, table and figures. Runs write their own directories, so on a cluster ``out_dir`` must be a filesystem
every node shares (on one machine it is). ``ray_address=`` joins a running cluster (``ray start --head`` there);
without it a local cluster of ``jobs`` CPUs starts, on loopback, and stops with the comparison. A run is a
deterministic function of its config, so a run gives the same metrics under both backends.
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

from daim_torchrl.ray_cluster import CONNECT_TIMEOUT, connect, require_ray, shutdown


def _run_process(cmd: list[str], env: dict, log_path: str) -> int:
    """The body of a run's Ray task: the run process, output appended to its log; a cancel (KeyboardInterrupt
    here) is passed on as SIGINT, so the run checkpoints and stops as under ``backend=local``."""
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env={**os.environ, **env},
                                start_new_session=True)
        try:
            return proc.wait()
        except KeyboardInterrupt:
            proc.send_signal(signal.SIGINT)
            return proc.wait()


def use_ray(runner) -> None:
    """Make ``runner`` (``compare.running._Runner``) launch every run as a Ray task (``connect`` first)."""
    ray = require_ray()
    task = ray.remote(num_cpus=1, max_retries=0)(_run_process)

    def launch(self, cmd, env, log_path):
        keep = {k: env[k] for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "PYTHONPATH", "WANDB_MODE", "MPLBACKEND")
                if k in env}
        with self.lock:
            if self.stopping:
                return None
            ref = task.remote(cmd, keep, str(log_path))
            self.live.add(ref)
        try:
            return ray.get(ref)
        except (ray.exceptions.TaskCancelledError, ray.exceptions.WorkerCrashedError):
            return 128 + signal.SIGINT
        finally:
            with self.lock:
                self.live.discard(ref)

    runner.launch = launch
    runner.stop_one = lambda ref: ray.cancel(ref)


__all__ = ["CONNECT_TIMEOUT", "connect", "shutdown", "use_ray"]
