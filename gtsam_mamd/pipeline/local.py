"""Agents in parallel on this machine: one process per agent, at most ``workers`` at a time.

Each agent gets its own spawned process, so that an agent that crashes or is killed (out of
memory, ``kill -9``) is reported as failed while the others carry on; a shared executor pool
would be broken for every agent by one dead worker. Placement is explicit: every worker gets
``cores // workers`` torch threads, and agents whose prior runs a network get a GPU each,
round-robin over the visible GPUs.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from multiprocessing.connection import wait
from typing import Callable, Optional, Sequence

from gtsam_mamd.pipeline.jobs import AgentJob, AgentOutcome, run_agent_job


def _gpu_count() -> int:
    import torch

    return torch.cuda.device_count() if torch.cuda.is_available() else 0


def plan_placement(jobs: Sequence[AgentJob], workers: Optional[int] = None, cores: Optional[int] = None,
                   gpus: Optional[int] = None) -> int:
    """Fill in each job's ``threads`` and ``gpu``; returns the number of workers.

    Args:
        workers: agents run at once (default: one per GPU for network priors when there are GPUs,
            else one per core), never more than there are jobs.
        cores: CPU cores to share (default: all of this machine's).
        gpus: visible GPUs (default: torch's count).
    """
    cores = cores or os.cpu_count() or 1
    needs_gpu = any(j.options.needs_gpu for j in jobs)
    gpus = (_gpu_count() if needs_gpu else 0) if gpus is None else gpus
    if workers is None:
        workers = gpus if needs_gpu and gpus else cores
    workers = max(1, min(int(workers), len(jobs) or 1))
    for k, job in enumerate(jobs):
        job.threads = max(1, cores // workers)
        job.gpu = (k % gpus) if job.options.needs_gpu and gpus else None
    return workers


def _child(job: AgentJob, conn) -> None:
    conn.send(run_agent_job(job).to_dict())
    conn.close()


def _died(job: AgentJob, exitcode: Optional[int]) -> AgentOutcome:
    if exitcode is not None and exitcode < 0:
        how = f"killed by signal {signal.Signals(-exitcode).name}"
    else:
        how = f"exited with code {exitcode}"
    return AgentOutcome(job.seq, job.out, job.agent_id, ok=False, error=f"agent process {how} before finishing")


def run_local(jobs: Sequence[AgentJob], workers: Optional[int] = None,
              on_start: Optional[Callable[[AgentJob, int], None]] = None,
              on_done: Optional[Callable[[AgentOutcome], None]] = None) -> list[AgentOutcome]:
    """Run the agent jobs in spawned processes; returns one outcome per job, in job order.

    Args:
        workers: parallel agents (see :func:`plan_placement`, which this calls).
        on_start: called with each job and its process id when its process starts.
        on_done: called with each outcome as its agent ends (in the order they end).
    """
    workers = plan_placement(jobs, workers)
    ctx = mp.get_context("spawn")
    pending = list(enumerate(jobs))
    running: dict = {}
    outcomes: dict[int, AgentOutcome] = {}
    while pending or running:
        while pending and len(running) < workers:
            k, job = pending.pop(0)
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_child, args=(job, send), name=f"agent-{job.seq}", daemon=False)
            proc.start()
            send.close()
            running[proc.sentinel] = (k, job, proc, recv)
            if on_start is not None:
                on_start(job, proc.pid)
        for sentinel in wait(list(running)):
            k, job, proc, recv = running.pop(sentinel)
            result = None
            if recv.poll():
                try:
                    result = recv.recv()
                except EOFError:
                    result = None
            proc.join()
            outcomes[k] = AgentOutcome(**result) if result is not None else _died(job, proc.exitcode)
            if on_done is not None:
                on_done(outcomes[k])
    return [outcomes[k] for k in range(len(jobs))]
