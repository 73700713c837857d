"""One thread budget per process (``gtsam_mamd.threads``), and results that do not depend on it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gtsam_mamd import threads
from gtsam_mamd.cli import _size_thread_pools, main
from gtsam_mamd.pipeline.jobs import AgentJob, place
from tests.conftest import SYNTH_OVERRIDES

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture()
def clean_env(monkeypatch):
    for name in (*threads.POOL_VARIABLES, "OMP_WAIT_POLICY"):
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def test_every_pool_gets_the_budget_and_idle_workers_sleep(clean_env):
    env = threads.pool_environment(3)
    assert {env[name] for name in threads.POOL_VARIABLES} == {"3"} and env["OMP_WAIT_POLICY"] == "PASSIVE"
    clean_env.setenv("OMP_WAIT_POLICY", "ACTIVE")  # the user's choice is kept
    assert threads.pool_environment(1)["OMP_WAIT_POLICY"] == "ACTIVE"
    with pytest.raises(ValueError, match="threads must be >= 1, got 0"):
        threads.pool_environment(0)


def test_children_get_the_budget_and_the_environment_is_restored(clean_env):
    clean_env.setenv("OMP_NUM_THREADS", "7")
    with threads.children(1):
        out = subprocess.run([sys.executable, "-c", "import os; print(os.environ['OMP_NUM_THREADS'], "
                              "os.environ['NUMBA_NUM_THREADS'], os.environ['OPENCV_FOR_THREADS_NUM'])"],
                             capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "1", "1"]
    assert os.environ["OMP_NUM_THREADS"] == "7" and "NUMBA_NUM_THREADS" not in os.environ


def test_an_agent_worker_sizes_its_pools_before_its_imports(clean_env):
    clean_env.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    job = AgentJob(seq="s", out="o", agent_id=0, threads=2)
    place(job)
    assert all(os.environ[name] == "2" for name in threads.POOL_VARIABLES)


def test_threads_option_is_read_before_the_commands_load(clean_env):
    _size_thread_pools(["agent", "--seq", "x", "--threads", "2", "--out", "y"])
    assert os.environ["NUMBA_NUM_THREADS"] == "2" and os.environ["OMP_WAIT_POLICY"] == "PASSIVE"


def test_the_cli_loads_no_compute_library_before_it_sizes_the_pools():
    """``--threads`` works only if importing the CLI loads none of the libraries whose pools it sizes."""
    code = ("import sys, gtsam_mamd.cli; "
            "print(sorted(m for m in ('torch', 'numpy', 'numba', 'open3d', 'cv2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(os.environ, PYTHONPATH=str(REPO))).stdout.strip()
    assert out == "[]"


def test_threads_option_rejects_what_is_not_a_count(capsys):
    with pytest.raises(SystemExit):
        main(["agent", "--seq", "x", "--out", "y", "--threads", "0"])
    assert "argument --threads: must be a whole number >= 1, got '0'" in capsys.readouterr().err


def test_an_rgbd_agent_gives_the_same_bits_on_one_thread_and_two_at_once(synth_root, tmp_path):
    """Two fresh processes at once, one with one thread per pool and one with two: the same trajectory
    and keyframes, bit for bit (Open3D's odometry alone used to differ between runs)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    procs = {}
    for n in (1, 2):
        cmd = [sys.executable, "-m", "gtsam_mamd.cli", "agent", "--threads", str(n), "--seq", "synth_agent1",
               "--data-root", str(synth_root), "--prior", "rgbd", "--device", "cpu", "--quiet",
               "--out", str(tmp_path / f"t{n}"), "--set", "dataset.max_frames=50",
               *[a for o in SYNTH_OVERRIDES for a in ("--set", o)]]
        procs[n] = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True)
    for n, p in procs.items():
        out, _ = p.communicate(timeout=600)
        assert p.returncode == 0, out
    for name in ("trajectory.txt", "keyframes.txt"):
        assert (tmp_path / "t1" / name).read_bytes() == (tmp_path / "t2" / name).read_bytes(), name
