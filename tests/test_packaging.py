"""The package as users install it: configs as package data, installed wheels that run outside
the repository (gtsam-mamd with gtsam-dense-factors, and gtsam-dense-factors alone in a clean
environment), and output that reads well in a log file."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from gtsam_mamd import CONFIG_DIR, REPO_ROOT
from gtsam_mamd.config import Config, load_config
from gtsam_mamd.progress import Progress

#: Build-backend messages that mean a deprecated pyproject.toml field.
DEPRECATION_MARKS = ("SetuptoolsDeprecationWarning", "License classifiers are deprecated",
                     "TOML table is deprecated", "project.license")


def test_configs_are_found_and_user_files_inherit_them(tmp_path):
    assert {"base.yaml", "calib.yaml", "sequences.yaml", "baselines.yaml"} <= {p.name for p in CONFIG_DIR.iterdir()}
    own = tmp_path / "elsewhere" / "mine.yaml"
    own.parent.mkdir()
    own.write_text("inherit: calib.yaml\ntracking:\n  huber: 3.5\n")
    cfg = load_config(own)
    assert cfg.use_calib and cfg.tracking.huber == 3.5
    assert cfg.local_opt == load_config(calib=True).local_opt
    (tmp_path / "elsewhere" / "calib.yaml").write_text("inherit: base.yaml\nuse_calib: false\n")
    assert not load_config(own).use_calib  # a parent beside the file comes first
    assert isinstance(load_config(), Config)


def test_progress_is_plain_lines_off_a_terminal():
    stream = io.StringIO()
    bar = Progress(120, "synth_agent1", stream=stream, every=50)
    for k in range(120):
        bar.update(keyframes=k // 10, lost=0)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert [ln.split(",")[0] for ln in lines] == ["synth_agent1: frame 50/120 (41%)", "synth_agent1: frame 100/120 (83%)",
                                                 "synth_agent1: frame 120/120 (100%)"]
    assert "11 keyframes" in lines[-1] and "\r" not in stream.getvalue()


def _run(cmd: list[str], cwd: Path, env: dict, timeout: float) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return res


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MAMD_DATA", "VIRTUAL_ENV")}
    env["OMP_NUM_THREADS"] = "1"
    return env


def _sources(pkg: str) -> set[str]:
    """The modules of a package of the checkout (not build outputs)."""
    root = REPO_ROOT / pkg
    return {p.relative_to(REPO_ROOT).as_posix() for p in root.rglob("*.py") if "build" not in p.relative_to(root).parts}


def _build_wheels(tmp_path: Path, env: dict) -> tuple[Path, Path]:
    """The wheels of gtsam-dense-factors and gtsam-mamd, built without warnings. factors/ is both
    the project and the package folder, so it is built from a copy (setuptools builds in place)."""
    factors = shutil.copytree(REPO_ROOT / "factors", tmp_path / "factors",
                              ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    for project in (factors, REPO_ROOT):
        build = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-v",
                      "-w", str(tmp_path / "dist"), str(project)], tmp_path, env, 120)
        marks = [m for m in DEPRECATION_MARKS if m in build.stdout + build.stderr]
        assert not marks, f"the build of {project.name} warns: {marks}"
    dist = tmp_path / "dist"
    return next(dist.glob("gtsam_dense_factors-*.whl")), next(dist.glob("gtsam_mamd-*.whl"))


def test_the_factors_are_a_distribution_of_their_own(tmp_path):
    """gtsam-mamd depends on gtsam-dense-factors and does not ship `factors` itself."""
    env = _clean_env()
    factors_wheel, mamd_wheel = _build_wheels(tmp_path, env)
    with zipfile.ZipFile(mamd_wheel) as z:
        names = z.namelist()
        meta = z.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert not [n for n in names if n.startswith("factors/")], "gtsam-mamd ships factors/ again"
    assert "Requires-Dist: gtsam-dense-factors==0.1.0" in meta
    with zipfile.ZipFile(factors_wheel) as z:
        names = z.namelist()
        meta = z.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    modules = {n for n in names if n.endswith(".py")}
    assert _sources("factors") == modules
    requires = sorted(line.split(":", 1)[1].strip() for line in meta.splitlines() if line.startswith("Requires-Dist"))
    assert requires == ['gtsam<4.4,>=4.3', "numba>=0.59; extra == \"fast\"", 'numpy<3,>=1.26',
                        "torch<2.15,>=2.5; extra == \"torch\""], requires


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_repository(tmp_path):
    """Build both wheels, install them (no deps) into a fresh venv that sees this environment's
    packages, then run `synth` and a short `agent` from a folder outside the repository."""
    env = _clean_env()
    factors_wheel, wheel = _build_wheels(tmp_path, env)
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path, env, 60)
    py = venv / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], tmp_path, env,
                     30).stdout.strip())
    # this environment's packages (torch, gtsam, ...) behind the venv's own, from each of its
    # site-packages folders; their .pth files (the editable installs of the repository) are not
    # processed from there
    (site / "test_env.pth").write_text("".join(p + "\n" for p in sys.path if p.endswith("site-packages")))
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", str(factors_wheel),
          str(wheel)], tmp_path, env, 120)
    packaged = {p.relative_to(site).as_posix() for p in site.rglob("*") if p.suffix in (".py", ".yaml")}
    for pkg in ("gtsam_mamd", "factors", "retrieval"):  # every module of the checkout is in the wheel
        missing = _sources(pkg) - packaged
        assert not missing, f"not in the wheel: {sorted(missing)}"
    assert {f"gtsam_mamd/configs/{p.name}" for p in (REPO_ROOT / "configs").glob("*.yaml")} <= packaged
    work = tmp_path / "work"
    work.mkdir()
    where = _run([str(py), "-c", "import gtsam_mamd, gtsam_mamd.factors as f; print(gtsam_mamd.__file__); "
                  "print(gtsam_mamd.CONFIG_DIR); print(f.__file__)"], work, env, 60).stdout.split()
    assert all(Path(p).is_relative_to(venv) for p in where), where
    cli = str(venv / "bin" / "gtsam-mamd")
    _run([cli, "synth", "--data-root", "data", "--agents", "1", "--frames", "12", "--size", "64x48"], work, env, 60)
    agent = _run([cli, "agent", "--seq", "synth_agent1", "--data-root", "data", "--prior", "simulated",
                  "--out", "submap", "--set", "dataset.img_size=64", "--set", "local_opt.pixel_stride=2"],
                 work, env, 900)  # a first run in a new install may build the compiled kernels (minutes when loaded)
    assert "synth_agent1: frame 12/12 (100%)" in agent.stderr and "\r" not in agent.stderr
    assert agent.stdout.startswith("agent synth_agent1: 12 frames") and (work / "submap" / "manifest.json").is_file()


#: Versions of the clean venv's packages: the ones this environment was tested with.
CLEAN_PINS = [f"{d}=={importlib.metadata.version(d)}" for d in ("gtsam", "numpy")]
#: What `import factors` may cost beyond `import gtsam`, measured in the same venv. Generous: the
#: numpy-only import adds about 0.05 s and 5 MB (docs/factors.md, First-run cost); torch alone
#: added 1.9 s and about 250 MB.
IMPORT_EXTRA_S = 0.5
IMPORT_EXTRA_MB = 40.0
IMPORT_PROBE = (
    "import re, sys, time\n"
    "t = time.perf_counter()\n"
    "import {mods}\n"
    "dt = time.perf_counter() - t\n"
    "rss = int(re.search(r'VmRSS:\\s+(\\d+)', open('/proc/self/status').read()).group(1)) / 1024\n"
    "print(dt, rss, 'torch' in sys.modules)\n")


def _pypi_reachable() -> bool:
    try:
        socket.create_connection(("pypi.org", 443), timeout=5).close()
        return True
    except OSError:
        return False


def _import_cost(py: Path, mods: str, cwd: Path, env: dict, runs: int = 3) -> tuple[float, float, bool]:
    """Fastest of ``runs`` imports of ``mods`` in fresh processes: (seconds, resident MB after, torch loaded)."""
    out = [_run([str(py), "-c", IMPORT_PROBE.format(mods=mods)], cwd, env, 120).stdout.split() for _ in range(runs)]
    return min(float(o[0]) for o in out), min(float(o[1]) for o in out), any(o[2] == "True" for o in out)


@pytest.mark.slow
def test_dense_factors_wheel_alone_in_a_clean_venv(tmp_path):
    """gtsam-dense-factors alone (gtsam and numpy from PyPI, nothing of this environment): every
    example runs from a folder outside the repository, and `import factors` costs little beside
    `import gtsam`; then the same with numba (the `fast` extra)."""
    if not _pypi_reachable():
        pytest.skip("PyPI is not reachable")
    if not Path("/proc/self/status").is_file():
        pytest.skip("resident memory is read from /proc (Linux)")
    env = _clean_env()
    factors_wheel, _ = _build_wheels(tmp_path, env)
    venv = tmp_path / "clean"
    res = subprocess.run([sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        pytest.skip(f"cannot create a venv with pip: {res.stderr.strip()}")
    py = venv / "bin" / "python"
    pip = [str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    res = subprocess.run(pip + [str(factors_wheel)] + CLEAN_PINS, capture_output=True, text=True, timeout=600,
                         env=env)
    if res.returncode != 0:
        pytest.skip(f"cannot install gtsam and numpy from PyPI: {res.stderr.strip()[-300:]}")
    listed = json.loads(_run([str(py), "-m", "pip", "list", "--format", "json"], tmp_path, env, 60).stdout)
    names = {p["name"].lower() for p in listed}
    assert {"gtsam-dense-factors", "gtsam", "numpy"} <= names, names
    heavy = names & {"torch", "numba", "gtsam-mamd", "open3d", "opencv-python-headless", "faiss-cpu"}
    assert not heavy, f"installed beside the factors: {sorted(heavy)}"
    work = tmp_path / "work"
    work.mkdir()
    for script in sorted((REPO_ROOT / "examples").glob("*.py")):
        args = ["--matches", "300"] if "--matches" in script.read_text() else []
        _run([str(py), str(script)] + args, work, env, 300)
    base = _import_cost(py, "gtsam", work, env)
    ours = _import_cost(py, "gtsam, factors", work, env)
    print(f"import gtsam: {base[0]:.3f} s, {base[1]:.0f} MB; import gtsam, factors: {ours[0]:.3f} s, {ours[1]:.0f} MB")
    assert not ours[2], "import factors imported torch"
    assert ours[0] < base[0] + max(IMPORT_EXTRA_S, base[0]), (base, ours)
    assert ours[1] < base[1] + IMPORT_EXTRA_MB, (base, ours)
    numba_pins = [f"{d}=={importlib.metadata.version(d)}" for d in ("numba", "llvmlite")] if \
        importlib.util.find_spec("numba") else ["numba"]
    res = subprocess.run(pip + numba_pins, capture_output=True, text=True, timeout=600, env=env)
    if res.returncode != 0:
        pytest.skip(f"cannot install numba from PyPI: {res.stderr.strip()[-300:]}")
    fast = _run([str(py), str(REPO_ROOT / "examples" / "two_view_sim3.py"), "--matches", "300"], work, env, 600)
    assert "RayFactor(keys=[1, 2]" in fast.stdout
    used = _run([str(py), "-c", "import factors, numpy as np\n"
                 "print(factors.fast.AVAILABLE, factors.RayFactor(1, 2, np.ones((3, 3)), np.ones((3, 3))).kernel)"],
                work, env, 120).stdout.split()
    assert used == ["True", "fast"], used
    with_numba = _import_cost(py, "gtsam, factors", work, env)
    print(f"with numba: import gtsam, factors: {with_numba[0]:.3f} s, {with_numba[1]:.0f} MB")
    assert not with_numba[2], "import factors imported torch"
