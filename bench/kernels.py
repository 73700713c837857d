"""First-run cost of the compiled kernels: import and first call of each module, cold and warm.

Each module is loaded in a fresh process, first on an empty cache (it compiles, under the
inter-process lock of :mod:`factors.jit`), then on the cache that run wrote (it loads); the
table gives the load's own seconds and the warm process's whole wall time (Python, torch and
numba imports included). Then three processes start together on another empty cache, as the
demo's agents and the test workers do, and the time until the last one is ready is reported with
how many modules each compiled (the lock makes that 3 in one process and 0 in the others).

    python bench/kernels.py [--quick]

``--quick`` skips the three-process start.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.machine import print_machine  # noqa: E402

#: What each measured process runs: import the module's user, then load (or compile) the module;
#: prints the seconds the load took (numba's import included, Python's and torch's not).
LOAD = ("import time; from gtsam_mamd import kernels; from factors import fast, jit; t = time.perf_counter(); "
        "ok = fast.ready() if {name!r} == 'factors.fast' else jit.import_module({name!r}) is not None; "
        "assert ok; print(time.perf_counter() - t)")
MODULES = ("factors.fast", "gtsam_mamd.kernels.matching", "gtsam_mamd.kernels.tracking")


def _env(cache: Path) -> dict:
    return dict(os.environ, GTSAM_MAMD_CACHE_DIR=str(cache), PYTHONPATH=str(REPO), NUMBA_NUM_THREADS="2")


def _process(code: str, cache: Path) -> tuple[float, float]:
    """(wall seconds of the process, seconds it printed)."""
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], env=_env(cache), cwd=cache.parent, capture_output=True,
                         text=True)
    if out.returncode != 0:
        raise SystemExit(f"bench/kernels: a measured process failed ({out.returncode}):\n{out.stderr[-2000:]}")
    return time.perf_counter() - start, float(out.stdout.split()[-1])


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="skip the three-process cold start")
    args = parser.parse_args(argv)
    info = print_machine()
    from factors import jit

    if not jit.NUMBA_AVAILABLE:
        raise SystemExit("bench/kernels: numba is not installed (pip install 'gtsam-mamd[fast]')")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"{'module':30s} {'cold load s':>12s} {'warm load s':>12s} {'cold/warm':>10s} {'warm process s':>15s}")
        for name in MODULES:
            cache = tmp / name
            cache.mkdir()
            _, cold = _process(LOAD.format(name=name), cache)
            wall, warm = _process(LOAD.format(name=name), cache)
            rows[name] = {"cold_s": round(cold, 2), "warm_s": round(warm, 3), "warm_process_s": round(wall, 2)}
            print(f"{name:30s} {cold:12.2f} {warm:12.3f} {cold / warm:10.0f} {wall:15.2f}")
        together = None
        if not args.quick:
            cache = tmp / "together"
            cache.mkdir()
            code = "from gtsam_mamd import kernels; assert all(s is not None for s in kernels.compile_all().values())"
            start = time.perf_counter()
            procs = [subprocess.Popen([sys.executable, "-c", code], env=_env(cache), cwd=tmp, stderr=subprocess.PIPE,
                                      text=True) for _ in range(3)]
            errs = [p.communicate()[1] for p in procs]
            if any(p.returncode != 0 for p in procs):
                raise SystemExit(f"bench/kernels: a process of the cold start failed:\n{errs}")
            together = {"seconds": round(time.perf_counter() - start, 2),
                        "compiled_by": [e.count("gtsam-mamd: compiling the") for e in errs]}
            print(f"3 processes at once on an empty cache: all ready in {together['seconds']:.1f} s; "
                  f"modules compiled per process {together['compiled_by']} (the others loaded them)")
    result = {"bench": "kernels", "machine": info["cpu"], "modules": rows, "three_at_once": together}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
