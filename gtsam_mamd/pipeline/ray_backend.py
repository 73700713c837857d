"""Agents and the fusion as Ray tasks (``pip install gtsam-mamd[ray]``).

Each agent is a task that asks for one GPU when its prior runs a network and the cluster has
GPUs (so Ray places one agent per GPU), and for its CPU threads otherwise. Submaps travel
through storage, not through Ray's object store: the agents publish them at fsspec URLs
(``s3://``, ``gs://``; any path all nodes see) and the fusion task reads them from there, so a
fused run needs nothing from the agents' machines but their published submaps.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Optional, Sequence

from gtsam_mamd.errors import ConfigError
from gtsam_mamd.pipeline.jobs import AgentJob, AgentOutcome, run_agent_job


def import_ray():
    """The ``ray`` module, or a clear error naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs Ray: pip install 'gtsam-mamd[ray]'") from None
    return ray


#: Ray's setting of its workers' niceness (read by the raylet it starts).
WORKER_NICENESS = "RAY_worker_niceness"


def connect(address: str, num_cpus: Optional[int] = None):
    """Join the cluster at ``address`` (``auto``, ``ray://host:10001``), or start a local one for ``local``."""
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
    return int(ray.cluster_resources().get("GPU", 0))


def run_ray(jobs: Sequence[AgentJob], address: str, then: Optional[Callable[[list[AgentOutcome]], Any]] = None,
            num_cpus: Optional[int] = None) -> tuple[list[AgentOutcome], Any]:
    """Run the agent jobs as Ray tasks, then ``then(outcomes)`` as one more task.

    Args:
        address: cluster address, or ``local`` to start Ray on this machine.
        then: the fusion step, run on the cluster after every agent task ended (its result is returned).
        num_cpus: CPUs of a ``local`` cluster (default: all).

    Returns:
        one outcome per job (an agent whose task died is reported, not raised) and ``then``'s result.
    """
    ray = connect(address, num_cpus)
    gpus = cluster_gpus(ray)
    refs = []
    for job in jobs:
        use_gpu = job.options.needs_gpu and gpus > 0
        job.gpu = None
        task = ray.remote(num_cpus=job.threads, num_gpus=1 if use_gpu else 0, max_retries=0)(_agent_task)
        refs.append(task.remote(job))
    outcomes = []
    for job, ref in zip(jobs, refs):
        try:
            outcomes.append(ray.get(ref))
        except Exception as exc:  # a crashed worker or node: the agent is reported, the others fused
            outcomes.append(AgentOutcome(job.seq, job.out, job.agent_id, ok=False,
                                         error=f"Ray task failed: {type(exc).__name__}: {str(exc).splitlines()[0]}"))
    result = None
    if then is not None:
        result = ray.get(ray.remote(num_cpus=1, max_retries=0)(_then_task).remote(then, outcomes))
    return outcomes, result


def _agent_task(job: AgentJob) -> AgentOutcome:
    """One agent on a Ray worker; Ray has set ``CUDA_VISIBLE_DEVICES`` to the GPU it assigned."""
    return run_agent_job(job)


def _then_task(then: Callable[[list[AgentOutcome]], Any], outcomes: list[AgentOutcome]) -> Any:
    return then(outcomes)
