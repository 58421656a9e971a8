"""One Ray cluster for a process: join one at an address, or start a local one on loopback.

Shared by ``compare.py backend=ray`` (one task per run) and DA-IM's island actors (``algorithms.daim_ray``).
"""

from __future__ import annotations

import socket
import warnings

from daim_torchrl.config import ConfigError

#: Seconds to wait for a ``host:port`` Ray address to answer before giving up.
CONNECT_TIMEOUT = 10.0


def require_ray():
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
    ray = require_ray()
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


def shutdown() -> None:
    """Stop the local cluster :func:`connect` started (a joined cluster keeps running)."""
    ray = require_ray()
    if ray.is_initialized():
        ray.shutdown()


__all__ = ["CONNECT_TIMEOUT", "connect", "require_ray", "shutdown"]
