"""``compare.py backend=ray``: every run of a comparison is one Ray task (issue 14).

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
import socket
import subprocess
import warnings
from pathlib import Path

from daim_torchrl.config import ConfigError

#: Seconds to wait for a ``host:port`` Ray address to answer before giving up.
CONNECT_TIMEOUT = 10.0


def _ray():
    try:
        import ray
    except ImportError as err:
        raise ConfigError("backend", "backend=ray needs Ray: pip install 'daim-torchrl[distributed]'") from err
    return ray


def connect(address: str, jobs: int) -> int:
    """Join the Ray cluster at ``address``, or start a local one of ``jobs`` CPUs on loopback; returns the runs to
    keep in flight: ``jobs``, clamped (with a warning) to the cluster's CPUs.

    Raises:
        ConfigError: Ray is not installed (naming the extra), or ``address`` does not answer within
            :data:`CONNECT_TIMEOUT` seconds.
    """
    ray = _ray()
    if not ray.is_initialized():
        if address:
            host, _, port = address.rpartition(":")
            if host and port.isdigit() and not address.startswith("ray://"):
                try:
                    socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT).close()
                except OSError as err:
                    raise ConfigError("ray_address", f"no Ray cluster answers at {address} within "
                                      f"{CONNECT_TIMEOUT:.0f} s ({err})") from err
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    cpus = int(ray.cluster_resources().get("CPU", 0))
    if jobs > cpus:
        warnings.warn(f"jobs={jobs} but the Ray cluster has {cpus} CPUs: running {max(cpus, 1)} at a time",
                      stacklevel=2)
        jobs = max(cpus, 1)
    return jobs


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
    ray = _ray()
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


def shutdown() -> None:
    """Stop the local cluster :func:`connect` started (a joined cluster keeps running)."""
    ray = _ray()
    if ray.is_initialized():
        ray.shutdown()


__all__ = ["CONNECT_TIMEOUT", "connect", "shutdown", "use_ray"]
