"""Compiled CPU kernels of the dense loops, and the switch that picks them.

The torch code in :mod:`gtsam_mamd.frontend.matching`, :mod:`factors.kernels` and
:mod:`gtsam_mamd.frontend.pose` is the reference and the GPU path. When numba is installed (the
``fast`` extra), CPU tensors go through the kernels of :mod:`gtsam_mamd.kernels.matching` and
:mod:`gtsam_mamd.kernels.tracking` instead: the same maths, one loop per pixel, without the
intermediates eager torch materialises. ``kernels.backend: torch`` in the config (or
:func:`set_backend`) forces the torch path everywhere; ``auto`` (the default) uses the compiled
path for CPU tensors whenever numba imports.

The kernel modules are never imported directly: :func:`compiled` loads them through
:func:`factors.jit.load`, which compiles them once under an inter-process lock into a cache of the
project's own, and returns None (after one logged warning) when they cannot be compiled or
loaded, so that the caller falls back to the torch path.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Iterator, Optional

import torch

from factors import jit
from gtsam_mamd.errors import ConfigError

#: Accepted values of ``kernels.backend``.
BACKENDS = ("auto", "torch")
#: The compiled kernel modules, by the name :func:`compiled` takes.
MODULES = ("matching", "tracking")
#: Robust losses of the tracking kernels by code, as in :mod:`factors.robust`.
LOSS_CODES = {"huber": 0, "cauchy": 1, "l2": 2}

#: numba is importable (the ``fast`` extra is installed).
NUMBA_AVAILABLE = jit.NUMBA_AVAILABLE

_backend = "auto"
_launch_lock = threading.Lock()


def set_backend(name: str) -> None:
    """Select the kernels for this process: ``auto`` (compiled on CPU when numba is installed) or
    ``torch`` (always the torch reference)."""
    global _backend
    if name not in BACKENDS:
        raise ConfigError(f"kernels.backend: unknown backend {name!r} (choose one of {', '.join(BACKENDS)})")
    _backend = name


def get_backend() -> str:
    """The backend :func:`set_backend` selected last (``auto`` by default)."""
    return _backend


@contextmanager
def backend(name: str) -> Iterator[None]:
    """Run a block with ``name`` selected, then restore the previous backend."""
    previous = _backend
    set_backend(name)
    try:
        yield
    finally:
        set_backend(previous)


def use_compiled(*tensors: Optional[torch.Tensor]) -> bool:
    """True when the compiled kernels should process these tensors: backend ``auto``, numba
    installed, and every given tensor on the CPU."""
    return (_backend == "auto" and NUMBA_AVAILABLE
            and all(t is None or t.device.type == "cpu" for t in tensors))


def compiled(name: str, *tensors: Optional[torch.Tensor]) -> Optional[ModuleType]:
    """The compiled kernel module ``name`` (one of :data:`MODULES`) when it should process these
    tensors (:func:`use_compiled`) and it compiled or loaded; None means: use the torch path."""
    if name not in MODULES:
        raise ValueError(f"no compiled kernel module {name!r} (one of {', '.join(MODULES)})")
    if not use_compiled(*tensors):
        return None
    return jit.import_module(f"{__name__}.{name}")


def sources() -> dict[str, list[str]]:
    """Every compiled kernel module of the project, factors' included: {load name: source files}."""
    import factors.fast

    here = Path(__file__).parent
    return {"factors.fast": [factors.fast.__file__],
            **{f"{__name__}.{name}": [str(here / f"{name}.py")] for name in MODULES}}


def compile_all() -> dict[str, Optional[float]]:
    """Compile (or load) every kernel module in turn, as ``scripts/setup.sh`` and
    ``gtsam-mamd kernels --compile`` do; returns {module: seconds, or None if it failed}."""
    import factors.fast

    times: dict[str, Optional[float]] = {}
    for name in sources():
        start = time.perf_counter()
        ok = factors.fast.ready() if name == "factors.fast" else jit.import_module(name) is not None
        times[name] = time.perf_counter() - start if ok else None
    return times


@contextmanager
def launch() -> Iterator[int]:
    """Hold the launch lock and set numba's worker count to torch's intra-op threads (capped by
    numba's pool) for a block that runs compiled kernels; yields that count.

    numba's threading layer is the first of :data:`factors.jit.LAYER_PRIORITY` it can load (OpenMP,
    else its own ``workqueue``). The lock keeps two Python threads from launching at once, which the
    ``workqueue`` layer does not support. The pools' sizes are set per process (:mod:`gtsam_mamd.threads`).
    """
    import numba

    with _launch_lock:
        n = max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))
        numba.set_num_threads(n)
        yield n
