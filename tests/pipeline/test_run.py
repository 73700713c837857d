"""`gtsam-mamd run`: the local process pool and Ray give the step-by-step result; failures are survived."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import fsspec
import numpy as np
import pytest

from gtsam_mamd.config import prior_overrides
from gtsam_mamd.eval.ate import Trajectory
from gtsam_mamd.pipeline.jobs import RunOptions, run_agent_job
from gtsam_mamd.pipeline.run import agent_jobs, fuse_and_evaluate, run_pipeline
from tests.conftest import SYNTH_OVERRIDES

#: Two agents: the pool and Ray must give the step-by-step result; more agents test nothing more.
SEQS = ["synth_agent1", "synth_agent2"]
#: Every third frame: the pipeline tests need whole runs, not accuracy.
OVERRIDES = SYNTH_OVERRIDES + ("dataset.subsample=3",)


def _options(synth_root, **kw) -> RunOptions:
    return RunOptions(overrides=OVERRIDES + prior_overrides("simulated"), data_root=str(synth_root), **kw)


def _fused_trajectories(fused_url: str) -> dict[str, np.ndarray]:
    fs, root = fsspec.core.url_to_fs(fused_url)
    out = {}
    for path in sorted(fs.glob(f"{root.rstrip('/')}/trajectories/*.txt")):
        with fs.open(path, "rt") as f:
            out[path.rsplit("/", 1)[-1]] = np.loadtxt(f, ndmin=2)
    return out


@pytest.fixture(scope="module")
def stepwise(synth_root):
    """Each agent, then the fusion, run one after the other in this process, through object storage."""
    url = "memory://gtsam-mamd-pipeline/stepwise"
    opts = _options(synth_root)
    jobs = agent_jobs(SEQS, url, opts)
    outcomes = [run_agent_job(job) for job in jobs]
    assert all(o.ok for o in outcomes), [o.error for o in outcomes]
    doc = fuse_and_evaluate(outcomes, url, opts, evaluate=False)
    yield _fused_trajectories(doc["fused"])
    fsspec.filesystem("memory").rm("/gtsam-mamd-pipeline", recursive=True)


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys() and len(a) == len(SEQS)
    for name in a:
        np.testing.assert_allclose(a[name], b[name], atol=1e-6, err_msg=name)


def test_local_pool_equals_the_steps_one_by_one(synth_root, stepwise, tmp_path):
    logged: list[str] = []
    res = run_pipeline(SEQS, str(tmp_path / "run"), _options(synth_root), workers=2, log=logged.append)
    assert all(o.ok for o in res.outcomes) and res.fused is not None
    # each line as it became known: the agents (in the order they ended), the server, the table
    assert sorted(logged[:len(SEQS)]) == sorted(o.describe() for o in res.outcomes)
    assert logged[len(SEQS):] == [res.fuse_summary, res.eval_table]
    _assert_same(stepwise, _fused_trajectories(res.fused))
    summary = json.loads((tmp_path / "run" / "run.json").read_text())
    assert summary["backend"] == "local" and summary["failed"] == []
    assert all(a["device"] == "cpu" for a in summary["agents"])
    eval_doc = json.loads((tmp_path / "run" / "fused" / "eval.json").read_text())
    assert eval_doc and res.eval_table


def test_ray_equals_the_steps_one_by_one(synth_root, stepwise, tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'gtsam-mamd[ray]')")
    try:
        res = run_pipeline(SEQS, str(tmp_path / "run"), _options(synth_root), ray_address="local", evaluate=False)
    finally:
        ray.shutdown()
    assert all(o.ok for o in res.outcomes), [o.error for o in res.outcomes]
    _assert_same(stepwise, _fused_trajectories(res.fused))
    assert json.loads((tmp_path / "run" / "run.json").read_text())["backend"] == "ray"


def test_a_killed_agent_is_reported_and_the_others_fused(synth_root, tmp_path):
    out = tmp_path / "run"
    pids: dict[str, int] = {}

    def killer():
        manifest = out / "agents" / "synth_agent2" / "manifest.json"
        deadline = time.monotonic() + 600
        while not manifest.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        os.kill(pids["synth_agent2"], signal.SIGKILL)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    res = run_pipeline(SEQS[:2], str(out), _options(synth_root, publish_every=2), workers=2, evaluate=False,
                       on_start=lambda job, pid: pids.__setitem__(job.seq, pid))
    thread.join(timeout=5)
    ok = {o.seq: o for o in res.outcomes}
    assert ok["synth_agent1"].ok
    assert not ok["synth_agent2"].ok and "SIGKILL" in ok["synth_agent2"].error
    summary = json.loads((out / "run.json").read_text())
    assert summary["failed"] == ["synth_agent2"]
    # the dead agent's last partial submap is fused with the finished one, and says it is partial
    report = json.loads((out / "fused" / "report.json").read_text())
    assert res.fused is not None and len(_fused_trajectories(res.fused)) == 2
    complete = {a["name"]: a["complete"] for a in report["agents"]}
    assert complete == {"synth_agent1": True, "synth_agent2": False}
    assert "partial submap" in report["summary"]
    est = Trajectory.read(out / "fused" / "trajectories" / "synth_agent1.txt")
    assert len(est.timestamps) > 0
    # re-running the dead agent replaces its partial submap cleanly
    job = agent_jobs(SEQS[:2], str(out), _options(synth_root))[1]
    assert run_agent_job(job).ok
    submap = out / "agents" / "synth_agent2"
    manifest = json.loads((submap / "manifest.json").read_text())
    assert manifest["complete"]
    assert [p.name for p in submap.iterdir() if p.name.startswith("data-")] == [manifest["payload"]]


def test_run_cli_without_checkpoint_says_what_to_pass(capsys, tmp_path, monkeypatch):
    from gtsam_mamd.cli import main

    monkeypatch.delenv("MAST3R_CHECKPOINT", raising=False)
    assert main(["run", "--seqs", "synth_agent1", "--out", str(tmp_path / "r")]) == 2
    assert "--checkpoint" in capsys.readouterr().err
    assert not Path(tmp_path / "r").exists()


def test_local_ray_workers_are_not_niced(monkeypatch):
    """Ray nices its workers by default, which starves a local run behind any other load."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'gtsam-mamd[ray]')")
    from gtsam_mamd.pipeline.ray_backend import WORKER_NICENESS, connect

    monkeypatch.delenv(WORKER_NICENESS, raising=False)
    try:
        connect("local", num_cpus=1)
        assert ray.get(ray.remote(lambda: os.nice(0)).remote()) == os.nice(0)
    finally:
        ray.shutdown()
