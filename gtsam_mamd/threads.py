"""One CPU thread budget for every compute pool of a process.

A process of this project runs up to five thread pools: torch's and Open3D's OpenMP runtimes,
numba's parallel kernels, the BLAS under numpy and OpenCV's. Each sizes itself once, from the
environment, when its library loads, and by default takes every core. Two agents on a two-core
machine then run eight or more threads whose idle OpenMP workers spin, and each agent runs about
3x slower than alone (``docs/benchmarks.md``, "Threads"). So the budget goes into the environment
before the libraries load: :func:`limit` for this process (the CLI's ``--threads``, and an agent
worker before its first import), :func:`children` for the processes started inside a block (the
server's edge workers, whose initialiser runs only after their arguments are unpickled, and so
after torch is loaded). OpenMP's idle workers sleep instead of spinning (``OMP_WAIT_POLICY=PASSIVE``)
unless the environment says otherwise.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from typing import Iterator

#: The variables that size the pools: OpenMP (torch, Open3D), numba, OpenBLAS, MKL, OpenCV.
POOL_VARIABLES = ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                  "OPENCV_FOR_THREADS_NUM")
#: OpenMP's wait policy unless the environment sets one: idle workers sleep rather than spin.
WAIT_POLICY = "PASSIVE"


def count(text: str) -> int:
    """A thread count given as text (``--threads``): a whole number >= 1, else ValueError."""
    if not text.strip().isdigit() or int(text) < 1:
        raise ValueError(f"must be a whole number >= 1, got {text!r}")
    return int(text)


def pool_environment(threads: int) -> dict[str, str]:
    """The environment variables that give every pool ``threads`` threads (>= 1)."""
    if int(threads) < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    env = {name: str(int(threads)) for name in POOL_VARIABLES}
    env["OMP_WAIT_POLICY"] = os.environ.get("OMP_WAIT_POLICY", WAIT_POLICY)
    return env


def passive_wait() -> None:
    """OpenMP's idle workers sleep (``OMP_WAIT_POLICY=PASSIVE``) unless the environment says otherwise;
    call before torch or Open3D is imported."""
    os.environ.setdefault("OMP_WAIT_POLICY", WAIT_POLICY)


def limit(threads: int) -> None:
    """Give this process's pools ``threads`` threads: call before torch, numba, numpy, Open3D or
    OpenCV is imported (torch's own count is also set, in case it already was)."""
    os.environ.update(pool_environment(threads))
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(int(threads))


@contextmanager
def children(threads: int) -> Iterator[None]:
    """Processes started inside the block inherit pools of ``threads`` threads; this process's
    environment is restored after it (its own pools, already sized, are not changed)."""
    env = pool_environment(threads)
    saved = {name: os.environ.get(name) for name in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
