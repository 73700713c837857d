"""Edge building in parallel: the candidates' decoding and two-way matching split over workers.

Candidates are independent, so :func:`match_pairs_parallel` cuts the list of pairs to decode
into one contiguous chunk per worker and runs :func:`gtsam_mamd.graph.edges.match_pairs` on each:
in spawned processes on this machine (``server.edge_workers``), each with ``cores // workers``
torch threads as ``gtsam-mamd run`` places its agents, or as Ray tasks (``server.edge_ray``, the
same cluster connection as ``gtsam-mamd run --ray``). The prior travels to the workers by pickling,
so this is for priors that run on the CPU; a GPU prior decodes in the caller's process. The pair
cache stays with the caller, which hands out only the pairs it has not decoded, each pair to one
worker: no pair is decoded twice. Results come back in order and equal the serial ones.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Optional, Sequence

import numpy as np
import torch

from gtsam_mamd import kernels
from gtsam_mamd.config import MatchingConfig, ServerConfig
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.graph.edges import Edge, match_pairs
from gtsam_mamd.prior.base import PointmapPrior


def edge_workers(cfg: ServerConfig, pairs: int, prior: PointmapPrior) -> int:
    """Workers for ``pairs`` pairs: ``server.edge_workers`` (0: one per core), at most one per pair;
    1 (serial) for a prior on a GPU."""
    if prior.device.type != "cpu":
        return 1
    n = cfg.edge_workers or os.cpu_count() or 1
    return max(1, min(int(n), pairs))


def _match_chunk(prior: PointmapPrior, pairs: list[tuple[Keyframe, Keyframe]], Q_conf: float,
                 matching: MatchingConfig, guesses: list[Optional[np.ndarray]], kinds: list[str], batch: int,
                 threads: int, backend: str) -> list[Edge]:
    """One worker's share: :func:`match_pairs` with ``threads`` torch threads and the caller's kernels."""
    torch.set_num_threads(threads)
    kernels.set_backend(backend)
    return match_pairs(prior, pairs, Q_conf, matching, guesses=guesses, kinds=kinds, batch=batch)


def match_pairs_parallel(prior: PointmapPrior, pairs: Sequence[tuple[Keyframe, Keyframe]], Q_conf: float,
                         matching: MatchingConfig, guesses: Optional[Sequence[Optional[np.ndarray]]],
                         kinds: Sequence[str], batch: int, workers: int, ray_address: Optional[str] = None,
                         cores: Optional[int] = None) -> list[Edge]:
    """:func:`match_pairs` over ``workers`` processes (or Ray tasks at ``ray_address``); same result.

    Args:
        workers: chunks run at once; 1 without Ray runs serially in this process.
        ray_address: a Ray cluster (``auto``, ``ray://host:10001``, ``local``), or None for processes.
        cores: CPU cores to share among local workers (default: this machine's).
    """
    guesses = list(guesses) if guesses is not None else [None] * len(pairs)
    kinds = list(kinds)
    if not pairs or (workers <= 1 and ray_address is None):
        return match_pairs(prior, pairs, Q_conf, matching, guesses=guesses, kinds=kinds, batch=batch)
    bounds = np.linspace(0, len(pairs), workers + 1).round().astype(int)
    threads = max(1, (cores or os.cpu_count() or 1) // workers)
    jobs = [(prior, list(pairs[a:b]), Q_conf, matching, guesses[a:b], kinds[a:b], batch, threads,
             kernels.get_backend()) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    if ray_address is not None:
        from gtsam_mamd.pipeline.ray_backend import connect

        ray = connect(ray_address)
        task = ray.remote(num_cpus=threads, max_retries=0)(_match_chunk)
        chunks = ray.get([task.remote(*job) for job in jobs])
    else:
        with ProcessPoolExecutor(max_workers=len(jobs), mp_context=mp.get_context("spawn")) as pool:
            chunks = list(pool.map(_match_chunk, *zip(*jobs)))
    return [e for chunk in chunks for e in chunk]
