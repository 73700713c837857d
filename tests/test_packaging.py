"""The package as users install it: configs as package data, an installed wheel that runs
outside the repository, and output that reads well in a log file."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import sysconfig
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


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_repository(tmp_path):
    """Build the wheel, install it (no deps) into a fresh venv that sees this environment's
    packages, then run `synth` and a short `agent` from a folder outside the repository."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MAMD_DATA", "VIRTUAL_ENV")}
    env["OMP_NUM_THREADS"] = "1"
    build = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-v",
                  "-w", str(tmp_path / "dist"), str(REPO_ROOT)], tmp_path, env, 120)
    marks = [m for m in DEPRECATION_MARKS if m in build.stdout + build.stderr]
    assert not marks, f"the build warns: {marks}"
    wheel = next((tmp_path / "dist").glob("gtsam_mamd-*.whl"))
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path, env, 60)
    py = venv / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], tmp_path, env,
                     30).stdout.strip())
    # this environment's packages (torch, gtsam, ...) behind the venv's own; its .pth files (the
    # editable install of the repository) are not processed from there
    (site / "test_env.pth").write_text(sysconfig.get_path("purelib") + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", str(wheel)],
         tmp_path, env, 120)
    packaged = {p.relative_to(site).as_posix() for p in site.rglob("*") if p.suffix in (".py", ".yaml")}
    for pkg in ("gtsam_mamd", "factors", "retrieval"):  # every module of the checkout is in the wheel
        missing = {p.relative_to(REPO_ROOT).as_posix() for p in (REPO_ROOT / pkg).rglob("*.py")} - packaged
        assert not missing, f"not in the wheel: {sorted(missing)}"
    assert {f"gtsam_mamd/configs/{p.name}" for p in (REPO_ROOT / "configs").glob("*.yaml")} <= packaged
    work = tmp_path / "work"
    work.mkdir()
    where = _run([str(py), "-c", "import gtsam_mamd; print(gtsam_mamd.__file__); print(gtsam_mamd.CONFIG_DIR)"],
                 work, env, 60).stdout.split()
    assert all(Path(p).is_relative_to(venv) for p in where), where
    cli = str(venv / "bin" / "gtsam-mamd")
    _run([cli, "synth", "--data-root", "data", "--agents", "1", "--frames", "12", "--size", "64x48"], work, env, 60)
    agent = _run([cli, "agent", "--seq", "synth_agent1", "--data-root", "data", "--prior", "simulated",
                  "--out", "submap", "--set", "dataset.img_size=64", "--set", "local_opt.pixel_stride=2"],
                 work, env, 120)
    assert "synth_agent1: frame 12/12 (100%)" in agent.stderr and "\r" not in agent.stderr
    assert agent.stdout.startswith("agent synth_agent1: 12 frames") and (work / "submap" / "manifest.json").is_file()
