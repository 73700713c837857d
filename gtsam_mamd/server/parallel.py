"""Edge building in parallel: the candidates' decoding and two-way matching split over workers.

Candidates are independent, so :func:`match_pairs_parallel` cuts the list of pairs to decode
into one contiguous chunk per worker and runs :func:`gtsam_mamd.graph.edges.match_pairs` on each:
in spawned processes on this machine (``server.edge_workers``), each with ``cores // workers``
torch threads as ``gtsam-mamd run`` places its agents, or as Ray tasks (``server.edge_ray``, the
same cluster connection as ``gtsam-mamd run --ray``, :mod:`gtsam_mamd.cluster`). The prior travels to the workers by pickling,
so this is for priors that run on the CPU; a GPU prior decodes in the caller's process. The pair
cache stays with the caller, which hands out only the pairs it has not decoded, each pair to one
worker: no pair is decoded twice. Results come back in order and equal the serial ones. The
workers start once per :class:`EdgePool` (the server's :func:`~gtsam_mamd.server.loops.verify`
holds one for all its chunks), not once per chunk.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Optional, Sequence

import numpy as np
import torch

from gtsam_mamd import kernels, threads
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


#: The prior of this worker process, set once by :func:`_init_worker`.
_WORKER_PRIOR: Optional[PointmapPrior] = None


def _init_worker(prior: PointmapPrior, threads: int, backend: str) -> None:
    """Start of a worker process: the prior (pickled once per worker), its torch threads and kernels."""
    global _WORKER_PRIOR
    _WORKER_PRIOR = prior
    torch.set_num_threads(threads)
    kernels.set_backend(backend)


def _match_in_worker(pairs: list[tuple[Keyframe, Keyframe]], Q_conf: float, matching: MatchingConfig,
                     guesses: list[Optional[np.ndarray]], kinds: list[str], batch: int) -> list[Edge]:
    """One share in a pool worker: :func:`match_pairs` with the worker's prior."""
    return match_pairs(_WORKER_PRIOR, pairs, Q_conf, matching, guesses=guesses, kinds=kinds, batch=batch)


def _match_chunk(prior: PointmapPrior, pairs: list[tuple[Keyframe, Keyframe]], Q_conf: float,
                 matching: MatchingConfig, guesses: list[Optional[np.ndarray]], kinds: list[str], batch: int,
                 threads: int, backend: str) -> list[Edge]:
    """One Ray task's share: :func:`match_pairs` with ``threads`` torch threads and the caller's kernels."""
    torch.set_num_threads(threads)
    kernels.set_backend(backend)
    return match_pairs(prior, pairs, Q_conf, matching, guesses=guesses, kinds=kinds, batch=batch)


class EdgePool:
    """Workers for :func:`match_pairs_parallel`, started once and reused for every chunk of pairs.

    Local workers are spawned processes that receive the prior once, when they start (starting
    a process and pickling the prior cost seconds, the matching of one pair a fraction of one); with
    Ray the prior goes to the object store once. Use as a context manager; 1 worker without Ray
    starts nothing and matches in the caller's process.

    Args:
        prior: the pointmap prior (on the CPU).
        workers: chunks matched at once.
        ray_address: a Ray cluster (``auto``, ``ray://host:10001``, ``local``), or None for processes.
        cores: CPU cores to share among local workers (default: this machine's).
    """

    def __init__(self, prior: PointmapPrior, workers: int, ray_address: Optional[str] = None,
                 cores: Optional[int] = None):
        self.prior, self.workers, self.ray_address = prior, max(1, int(workers)), ray_address
        self.threads = max(1, (cores or os.cpu_count() or 1) // self.workers)
        self._pool: Optional[ProcessPoolExecutor] = None
        self._ray = self._prior_ref = None

    @property
    def serial(self) -> bool:
        return self.workers <= 1 and self.ray_address is None

    def __enter__(self) -> "EdgePool":
        if self.ray_address is not None:
            from gtsam_mamd.cluster import connect

            self._ray = connect(self.ray_address)
            self._prior_ref = self._ray.put(self.prior)
        elif not self.serial:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=_init_worker,
                                             initargs=(self.prior, self.threads, kernels.get_backend()))
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def map(self, pairs: Sequence[tuple[Keyframe, Keyframe]], Q_conf: float, matching: MatchingConfig,
            guesses: list[Optional[np.ndarray]], kinds: list[str], batch: int) -> list[Edge]:
        """The edges of ``pairs``, in order, split into one contiguous share per worker."""
        if self.serial or not pairs:
            return match_pairs(self.prior, pairs, Q_conf, matching, guesses=guesses, kinds=kinds, batch=batch)
        bounds = np.linspace(0, len(pairs), self.workers + 1).round().astype(int)
        shares = [(list(pairs[a:b]), Q_conf, matching, guesses[a:b], kinds[a:b], batch)
                  for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        if self._ray is not None:
            task = self._ray.remote(num_cpus=self.threads, max_retries=0)(_match_chunk)
            chunks = self._ray.get([task.remote(self._prior_ref, *share, self.threads, kernels.get_backend())
                                    for share in shares])
        elif self._pool is not None:
            with threads.children(self.threads):  # workers start on the first submit
                chunks = list(self._pool.map(_match_in_worker, *zip(*shares)))
        else:
            raise RuntimeError("EdgePool.map outside its 'with' block")
        return [e for chunk in chunks for e in chunk]


def match_pairs_parallel(prior: PointmapPrior, pairs: Sequence[tuple[Keyframe, Keyframe]], Q_conf: float,
                         matching: MatchingConfig, guesses: Optional[Sequence[Optional[np.ndarray]]],
                         kinds: Sequence[str], batch: int, workers: int, ray_address: Optional[str] = None,
                         cores: Optional[int] = None, pool: Optional[EdgePool] = None) -> list[Edge]:
    """:func:`match_pairs` over ``workers`` processes (or Ray tasks at ``ray_address``); same result.

    Args:
        workers: chunks run at once; 1 without Ray runs serially in this process.
        ray_address: a Ray cluster (``auto``, ``ray://host:10001``, ``local``), or None for processes.
        cores: CPU cores to share among local workers (default: this machine's).
        pool: running workers to use (an :class:`EdgePool` entered by the caller; then ``workers``,
            ``ray_address`` and ``cores`` are the pool's); without one, workers start for this call.
    """
    guesses = list(guesses) if guesses is not None else [None] * len(pairs)
    kinds = list(kinds)
    if pool is not None:
        return pool.map(pairs, Q_conf, matching, guesses, kinds, batch)
    with EdgePool(prior, workers, ray_address, cores) as own:
        return own.map(pairs, Q_conf, matching, guesses, kinds, batch)
