"""Compiled kernels started cold by several processes at once (issue 25).

numba's on-disk cache is not safe when processes compile the same functions for the first time
together (numba #10128): a parallel kernel's cache is two files, the kernel and the wrapper that
calls it by a name holding a per-process counter, and a later process that loads one file written
by one process and the other by another segfaults. Here processes start on an empty cache
directory: three together, made to meet before each cache write (as numba's own reproducer does)
after each has first used something different; one a few seconds later, finding part of the cache
written; then more, one after the other, each using every compiled module in its own order. None
may crash, and every result must equal the torch path.

On numba 0.68.1 with the kernels as they were (``cache=True`` beside the sources, and the serial
and multi-threaded compilations of one function sharing its cache entry), a later process whose
first use is a serial factor kernel segfaults in every run: it loads a serial kernel that was
linked against the multi-threaded compilation of its callee, without numba's thread pool started.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("numba", reason="the compiled kernels need numba (pip install gtsam-mamd[fast])")

WORKER = Path(__file__).with_name("cache_worker.py")
REPO = Path(__file__).resolve().parents[2]

#: The uses, in the order the processes that start together run them after their first ones.
TOGETHER = "ray_large,pixel_large,match,refine,track_ray,track_pixel,ray_small,pixel_small"
#: What those processes run first, each something else, so that they number the functions they
#: compile next differently (numba's per-process counter).
FIRST = ("", "track_pixel", "refine,pixel_small")
#: Orders of first use of the processes that come later: every module early in one, late in another,
#: and the factors' serial kernels before any multi-threaded one in two of them.
LATER = (
    "pixel_small,track_pixel,ray_large,refine,match,pixel_large,track_ray,ray_small",
    "ray_small,track_ray,pixel_small,match,track_pixel,ray_large,refine,pixel_large",
    "pixel_small,refine,ray_small,track_pixel,pixel_large,track_ray,match,ray_large",
    "match,ray_small,track_ray,pixel_large,ray_large,refine,pixel_small,track_pixel",
)
#: Start of the staggered process (s after the first ones), which finds part of the cache written.
STAGGER = 4.0
#: Relative difference to the torch path allowed for the float64 factors and Gram matrices.
RTOL = 1e-9


def _env(cache: Path) -> dict:
    env = dict(os.environ)
    env.update(NUMBA_CACHE_DIR=str(cache / "numba"), GTSAM_MAMD_CACHE_DIR=str(cache / "project"),
               NUMBA_NUM_THREADS="2", PYTHONPATH=str(REPO))
    return env


def _start(args: list[str], env: dict, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(WORKER), *args], env=env, cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> tuple[int, dict, str]:
    out, err = proc.communicate(timeout=1200)
    result = json.loads(out.strip().splitlines()[-1]) if proc.returncode == 0 else {}
    return proc.returncode, result, err


def race(cache: Path, cwd: Path) -> list[tuple[str, int, dict, str]]:
    """Run the processes of the test on the (empty) cache directory ``cache``: three together (in
    step at their cache writes), one a few seconds later, then the :data:`LATER` ones one after
    the other. Returns (order, exit code, result, stderr) of each."""
    env, meet = _env(cache), cache / "meet"
    meet.mkdir(parents=True)
    runs = []
    for first in FIRST:
        order = (first + "," if first else "") + TOGETHER
        k = len(first.split(",")) if first else 0
        runs.append((order, _start([order, "--together", str(meet), str(len(FIRST)), str(k)], env, cwd)))
    time.sleep(STAGGER)
    runs.append((LATER[0], _start([LATER[0]], env, cwd)))
    results = [(order, *_finish(proc)) for order, proc in runs]
    for order in LATER[1:]:
        results.append((order, *_finish(_start([order], env, cwd))))
    return results


@pytest.mark.slow
def test_cold_cache_race_never_crashes_and_equals_torch(tmp_path):
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    for order, code, result, err in race(tmp_path / "cache", cwd):
        assert code == 0, f"the process with order {order} exited {code}:\n{err[-3000:]}"
        assert set(result) == set(TOGETHER.split(","))
        worst = max(result.values())
        assert worst <= RTOL, f"a compiled kernel differs from torch by {worst:.2e}: {result}"
