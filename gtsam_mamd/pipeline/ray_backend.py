"""Agents and the fusion as Ray tasks (``pip install gtsam-mamd[ray]``).

Each agent is a task that asks for one GPU when its prior runs a network and the cluster has
GPUs (so Ray places one agent per GPU), and for its CPU threads otherwise. Submaps travel
through storage, not through Ray's object store: the agents publish them at fsspec URLs
(``s3://``, ``gs://``; any path all nodes see) and the fusion task reads them from there, so a
fused run needs nothing from the agents' machines but their published submaps.
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

from gtsam_mamd.cluster import WORKER_NICENESS, cluster_gpus, connect, import_ray  # noqa: F401 (defined here before)
from gtsam_mamd.pipeline.jobs import AgentJob, AgentOutcome, run_agent_job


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
