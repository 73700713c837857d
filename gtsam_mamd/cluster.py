"""The Ray cluster connection (``pip install gtsam-mamd[ray]``), shared by the pipeline's agent tasks
and the server's edge tasks (:mod:`gtsam_mamd.server.parallel`)."""

from __future__ import annotations

import os
from typing import Optional

from gtsam_mamd.errors import ConfigError

#: Ray's setting of its workers' niceness (read by the raylet it starts).
WORKER_NICENESS = "RAY_worker_niceness"


def import_ray():
    """The ``ray`` module, or a clear error naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs Ray: pip install 'gtsam-mamd[ray]'") from None
    return ray


def connect(address: str, num_cpus: Optional[int] = None):
    """Join the cluster at ``address`` (``auto``, ``ray://host:10001``), or start a local one for ``local``
    with ``num_cpus`` CPUs (default: all); returns the ``ray`` module."""
    ray = import_ray()
    if not ray.is_initialized():
        if address == "local":
            # Ray starts its workers niced (15) by default; on a local cluster they are the work itself,
            # and niced they starve behind any other load on the machine
            os.environ.setdefault(WORKER_NICENESS, "0")
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    return ray


def cluster_gpus(ray) -> int:
    """GPUs of the connected cluster, all nodes together."""
    return int(ray.cluster_resources().get("GPU", 0))
