"""Compiled kernels that any number of processes can start cold at once.

numba's on-disk cache (``cache=True``) is not safe when several processes compile the same
functions for the first time together (numba #10128): each process names the functions it
compiles with a counter that advances only on a cache miss, so a caller written by one process can
name a callee that another process wrote under another name, and loading the pair segfaults. This
module makes that race impossible rather than rare:

- **One cache directory per kernel module, of the project's own**, under
  ``$GTSAM_MAMD_CACHE_DIR`` (default ``$XDG_CACHE_HOME/gtsam-mamd``, else ``~/.cache/gtsam-mamd``),
  keyed by numba's and Python's versions, the CPU numba compiles for, and a digest of the module's
  source. A cache left by another version (or a corrupt one) lives under another key and is never
  loaded.
- **An inter-process lock around the whole module.** :func:`load` takes an exclusive ``flock`` on
  the directory, then compiles (cold) or loads (warm) every function of the module, and only then
  releases it, so one process compiles and the others load what it wrote.
- **Explicit signatures.** Entry points called from Python are decorated with their signatures
  (:func:`njit`), so numba compiles them eagerly, under the lock, and refuses to compile anything
  later: no cache entry is ever written outside the lock.
- **A completion stamp.** A module directory counts as warm only once a process has finished
  building it; a directory without its stamp (a process killed while compiling) is emptied before
  it is built again.

If a module cannot be compiled or loaded, :func:`load` logs one warning and returns None, and the
callers use their reference kernels (numpy or torch) instead. A kernel that crashes the process cannot be caught, which
is why the load step is made safe.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib.util
import json
import logging
import os
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Sequence

log = logging.getLogger(__name__)

#: Environment variable naming the cache root (the kernels go under ``ROOT/kernels``).
CACHE_ENV = "GTSAM_MAMD_CACHE_DIR"
#: numba's threading layers in the order tried for parallel kernels, unless
#: ``$NUMBA_THREADING_LAYER_PRIORITY`` says otherwise: OpenMP, else numba's own pthreads; TBB last, since
#: numba refuses (with a warning) the TBB releases that many systems still ship.
LAYER_PRIORITY = ("omp", "workqueue", "tbb")
#: numba is importable (the ``fast`` extra is installed); nothing is imported until a kernel is used.
NUMBA_AVAILABLE = importlib.util.find_spec("numba") is not None
#: Name of the stamp a finished build writes into its module directory.
STAMP = "complete.json"

_lock = threading.RLock()
_building = threading.local()
_loaded: dict[str, Any] = {}


def cache_root() -> Path:
    """The project's cache root: ``$GTSAM_MAMD_CACHE_DIR``, else ``$XDG_CACHE_HOME/gtsam-mamd``,
    else ``~/.cache/gtsam-mamd``."""
    explicit = os.environ.get(CACHE_ENV)
    if explicit:
        return Path(explicit).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "gtsam-mamd"


def compiler_key() -> str:
    """``numba<version>-py<major><minor>-<cpu>-<digest of the CPU features>``: what a compiled
    kernel depends on besides its source (numba's ``NUMBA_CPU_NAME`` / ``NUMBA_CPU_FEATURES``
    overrides included)."""
    import llvmlite.binding as llvm
    import numba

    cpu = numba.config.CPU_NAME or llvm.get_host_cpu_name()
    features = numba.config.CPU_FEATURES or llvm.get_host_cpu_features().flatten()
    digest = hashlib.sha256(f"{cpu}|{features}".encode()).hexdigest()[:10]
    return f"numba{numba.__version__}-py{sys.version_info[0]}{sys.version_info[1]}-{cpu}-{digest}"


def module_dir(name: str, sources: Sequence[str]) -> Path:
    """Cache directory of kernel module ``name`` whose code is in the files ``sources``."""
    digest = hashlib.sha256()
    for source in sources:
        digest.update(Path(source).read_bytes())
    return cache_root() / "kernels" / compiler_key() / f"{name}-{digest.hexdigest()[:12]}"


def njit(signatures: Optional[Sequence[Any]] = None, **options: Any) -> Callable:
    """``numba.njit`` for the project's kernels, usable only inside :func:`load`'s build.

    With ``signatures`` (the entry points called from Python) numba compiles them at decoration and
    refuses any other; without, the function is compiled when a caller is (an inlined helper).
    Caching goes to the directory :func:`load` holds locked.
    """
    if not getattr(_building, "active", False):
        raise RuntimeError("compiled kernels are built only through factors.jit.load (which holds the "
                           "inter-process cache lock); import the kernel module through it")
    import numba

    if options.get("parallel") and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
        numba.config.THREADING_LAYER_PRIORITY = list(LAYER_PRIORITY)
    options = dict(options, cache=_building.cache)
    if signatures is None:
        return numba.njit(**options)
    return numba.njit(list(signatures), **options)


@contextlib.contextmanager
def _numba_cache_dir(path: Optional[Path]) -> Iterator[None]:
    """Point numba's cache at ``path`` (None: no caching) for the functions decorated in this block."""
    import numba

    previous = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = str(path) if path is not None else previous
    _building.active, _building.cache = True, path is not None
    try:
        yield
    finally:
        numba.config.CACHE_DIR = previous
        _building.active = False


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.mkdir(parents=True, exist_ok=True)
    with open(path / ".lock", "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _write_stamp(path: Path, seconds: float) -> None:
    import numba

    tmp = path / f".{STAMP}.{os.getpid()}"
    tmp.write_text(json.dumps({"seconds": round(seconds, 2), "numba": numba.__version__, "pid": os.getpid()}))
    os.replace(tmp, path / STAMP)


def _build_locked(name: str, build: Callable[[], Any], path: Path) -> Any:
    with _locked(path):
        if (path / STAMP).exists():
            with _numba_cache_dir(path):
                return build()
        for entry in path.iterdir():  # what a killed build left behind
            if entry.name != ".lock":
                shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
        print(f"gtsam-mamd: compiling the {name} kernels (once per install and CPU; cached in {path})",
              file=sys.stderr, flush=True)
        start = time.perf_counter()
        with _numba_cache_dir(path):
            result = build()
        seconds = time.perf_counter() - start
        _write_stamp(path, seconds)
        print(f"gtsam-mamd: compiled the {name} kernels in {seconds:.1f} s", file=sys.stderr, flush=True)
        return result


def load(name: str, build: Callable[[], Any], sources: Sequence[str]) -> Any:
    """Compile or load the kernels of ``name`` once per process; returns what ``build`` returns, or
    None (after one warning) when numba is missing or the kernels cannot be compiled or loaded.

    ``build`` decorates every function of the module with :func:`njit` (for a module of decorated
    functions: imports it). It runs under an exclusive lock on the module's cache directory
    (:func:`module_dir`), with numba caching into it. When that directory cannot be created, the
    kernels are compiled without a cache (in this process only).
    """
    with _lock:
        if name in _loaded:
            return _loaded[name]
        result = None
        if NUMBA_AVAILABLE:
            try:
                try:
                    path = module_dir(name, sources)
                    path.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    log.warning("%s: kernel cache unavailable (%s); compiling without a cache", name, exc)
                    with _numba_cache_dir(None):
                        result = build()
                else:
                    result = _build_locked(name, build, path)
            except Exception as exc:  # any failure to compile or load: the reference kernels instead
                log.warning("%s: compiled kernels unavailable (%s: %s); using the reference (numpy/torch) kernels", name,
                            type(exc).__name__, exc)
                result = None
        _loaded[name] = result
        return result


def import_module(name: str) -> Optional[Any]:
    """:func:`load` of a module of :func:`njit`-decorated functions: the module, or None."""
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"no kernel module {name!r}")

    return load(name, lambda: importlib.import_module(name), [spec.origin])


def is_warm(name: str, sources: Sequence[str]) -> bool:
    """Whether kernel module ``name`` has a finished build in the cache (its stamp is there)."""
    return NUMBA_AVAILABLE and (module_dir(name, sources) / STAMP).exists()
