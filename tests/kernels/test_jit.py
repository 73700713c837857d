"""The compiled-kernel loader (:mod:`factors.jit`): its cache key, lock, stamp, progress line and
fallback to the reference kernels. Each case runs in a fresh process, since a process loads each
kernel module once."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from factors import jit

REPO = Path(__file__).resolve().parents[2]
needs_numba = pytest.mark.skipif(not jit.NUMBA_AVAILABLE, reason="numba is not installed (pip install gtsam-mamd[fast])")

#: A factor evaluated on both paths; prints whether the compiled kernels were used and the difference.
FACTOR = """
import numpy as np, gtsam
from factors import RayFactor, fast, sim3
rng = np.random.default_rng(0)
X_j = rng.normal(size=(500, 3)) + [0, 0, 3]
X_i = sim3.act(sim3.retract(np.eye(4), np.full(7, 0.01)), X_j)
v = gtsam.Values(); v.insert(1, sim3.to_gtsam(np.eye(4))); v.insert(2, sim3.to_gtsam(np.eye(4)))
a, b = RayFactor(1, 2, X_i, X_j, np.ones(500)), RayFactor(1, 2, X_i, X_j, np.ones(500), backend="torch")
print("compiled", a.use_fast, "diff", abs(a.error(v) - b.error(v)) / b.error(v))
"""


def run(code: str, cache: Path) -> subprocess.CompletedProcess:
    """``python -c code`` in a fresh process with the kernel cache at ``cache``, from another folder."""
    full = dict(os.environ, GTSAM_MAMD_CACHE_DIR=str(cache), PYTHONPATH=str(REPO))
    cwd = next(p for p in cache.parents if p.is_dir())
    return subprocess.run([sys.executable, "-c", code], env=full, cwd=cwd, capture_output=True, text=True, timeout=600)


def test_cache_root_and_key(monkeypatch, tmp_path):
    monkeypatch.setenv(jit.CACHE_ENV, str(tmp_path / "c"))
    assert jit.cache_root() == tmp_path / "c"
    monkeypatch.delenv(jit.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert jit.cache_root() == tmp_path / "xdg" / "gtsam-mamd"


@needs_numba
def test_module_dir_is_keyed_by_source_numba_and_cpu(monkeypatch, tmp_path):
    import numba

    monkeypatch.setenv(jit.CACHE_ENV, str(tmp_path))
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("x = 2\n")
    assert jit.module_dir("m", [a]) != jit.module_dir("m", [b])
    assert jit.module_dir("m", [a]) == jit.module_dir("m", [a])
    assert numba.__version__ in jit.compiler_key() and f"py{sys.version_info[0]}{sys.version_info[1]}" in jit.compiler_key()
    before = jit.module_dir("m", [a])
    monkeypatch.setattr(numba, "__version__", "0.0.0-other")
    assert jit.module_dir("m", [a]) != before  # another numba never loads this one's cache


def test_njit_refuses_outside_load():
    with pytest.raises(RuntimeError, match="factors.jit.load"):
        jit.njit()


@needs_numba
def test_kernel_module_imported_directly_is_refused(tmp_path):
    out = run("import gtsam_mamd.kernels.matching", tmp_path / "cache")
    assert out.returncode != 0 and "factors.jit.load" in out.stderr


@needs_numba
def test_cold_then_warm_progress_line_and_stamp(tmp_path):
    cache = tmp_path / "cache"
    cold = run(FACTOR, cache)
    assert cold.returncode == 0, cold.stderr
    assert "compiling the factors.fast kernels" in cold.stderr and "compiled the factors.fast kernels in" in cold.stderr
    assert "compiled True" in cold.stdout and float(cold.stdout.split()[-1]) < 1e-9
    stamps = list(cache.glob("kernels/*/factors.fast-*/" + jit.STAMP))
    assert len(stamps) == 1
    warm = run(FACTOR, cache)
    assert warm.returncode == 0 and "compiling" not in warm.stderr and "compiled True" in warm.stdout


@needs_numba
def test_unfinished_build_is_emptied_and_rebuilt(tmp_path):
    cache = tmp_path / "cache"
    assert run(FACTOR, cache).returncode == 0
    (stamp,) = cache.glob("kernels/*/factors.fast-*/" + jit.STAMP)
    stamp.unlink()  # as if the compiling process had been killed
    junk = stamp.parent / "leftover.nbi"
    junk.write_bytes(b"corrupt")
    again = run(FACTOR, cache)
    assert again.returncode == 0 and "compiling the factors.fast kernels" in again.stderr
    assert stamp.exists() and not junk.exists()


@needs_numba
def test_failed_build_falls_back_to_torch_with_one_warning(tmp_path):
    code = "import factors.fast as f\ndef broken():\n    raise RuntimeError('no compiler here')\nf._compile = broken\n" + FACTOR
    out = run(code, tmp_path / "cache")
    assert out.returncode == 0, out.stderr
    assert "compiled False" in out.stdout
    warnings = [line for line in out.stderr.splitlines() if "compiled kernels unavailable" in line]
    assert len(warnings) == 1 and "no compiler here" in warnings[0] and "torch" in warnings[0]


@needs_numba
def test_unwritable_cache_compiles_without_a_cache(tmp_path):
    blocker = tmp_path / "cache"
    blocker.write_text("a file where the cache folder should be")
    out = run(FACTOR, blocker / "sub")
    assert out.returncode == 0, out.stderr
    assert "compiled True" in out.stdout and "compiling without a cache" in out.stderr


def test_kernels_command_lists_every_module(tmp_path):
    env = dict(os.environ, GTSAM_MAMD_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-m", "gtsam_mamd.cli", "kernels"], env=env, capture_output=True, text=True,
                         cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr
    if jit.NUMBA_AVAILABLE:
        for name in ("factors.fast", "gtsam_mamd.kernels.matching", "gtsam_mamd.kernels.tracking"):
            assert f"{name}" in out.stdout and "not built" in out.stdout
    else:
        assert "numba is not installed" in out.stdout
