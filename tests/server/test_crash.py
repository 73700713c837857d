"""Crash safety of fusion: ``fuse --watch`` SIGKILLed while building edges, solving the graph or
writing its outputs never leaves a folder that looks complete, and a restarted watcher resumes
from what was published without decoding any pair it had decoded before."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gtsam_mamd.server.fuse import read_published
from gtsam_mamd.submap.reader import read_submap
from gtsam_mamd.submap.writer import write_submap
from tests.conftest import SYNTH_OVERRIDES
from tests.server.test_fuse import AGENTS as ALL_AGENTS

#: Two agents give more than the two batches of pairs the first kill keeps.
AGENTS = ALL_AGENTS[:2]

#: Runs the CLI, SIGKILLing the process at a stage: ``edges`` (after N batches are matched),
#: ``graph`` (at the global solve) or ``output`` (after the trajectories, before map.ply).
RUNNER = textwrap.dedent("""
    import os, signal, sys
    from gtsam_mamd.cli import main
    point, after, args = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    def die(*_a, **_k):
        os.kill(os.getpid(), signal.SIGKILL)
    if point == "edges":
        import gtsam_mamd.server.loops as loops
        match, calls = loops.match_pairs_parallel, []
        def counted(*a, **k):
            calls.append(1)
            return die() if len(calls) > after else match(*a, **k)
        loops.match_pairs_parallel = counted
    elif point == "graph":
        import importlib
        importlib.import_module("gtsam_mamd.server.fuse").robust_optimize = die  # the module, not the function
    elif point == "output":
        from gtsam_mamd.submap.store import Store
        write = Store.write_bytes
        Store.write_bytes = lambda self, rel, data: die() if rel == "map.ply" else write(self, rel, data)
    sys.exit(main(args))
""")


def _watch(point: str, agents: list[Path], out: Path, after: int = 0) -> subprocess.CompletedProcess:
    args = ["fuse", "--watch", "--poll", "0", "--timeout", "600", "--agents", *map(str, agents), "--out", str(out)]
    for o in SYNTH_OVERRIDES:
        args += ["--set", o]
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-c", RUNNER, point, str(after), *args], env=env, capture_output=True,
                          text=True, timeout=900)


def _cached(out: Path) -> dict[str, int]:
    """Cached pair files and their modification times (a pair decoded again would be rewritten)."""
    return {p.name: p.stat().st_mtime_ns for p in (out / "pair_cache").glob("*.npz")}


def _killed(proc: subprocess.CompletedProcess, out: Path) -> None:
    assert proc.returncode == -9, (proc.returncode, proc.stderr[-2000:])
    assert read_published(out) is None and not (out / "report.json").exists()


@pytest.mark.slow
def test_killed_watch_never_looks_complete_and_resumes_without_decoding_again(synth_submaps, tmp_path):
    agents = [shutil.copytree(synth_submaps[a], tmp_path / "agents" / a) for a in AGENTS]
    out = tmp_path / "fused"
    # 1. killed while building edges, after two batches of 8 pairs: those are kept
    _killed(_watch("edges", agents, out, after=2), out)
    first = _cached(out)
    assert len(first) == 16, len(first)
    # 2. killed at the global solve: every pair is cached now, the first 16 were not decoded again
    _killed(_watch("graph", agents, out), out)
    every = _cached(out)
    assert len(every) > len(first) and all(every[name] == t for name, t in first.items())
    # 3. killed while writing the outputs: trajectories are there, but no report
    _killed(_watch("output", agents, out), out)
    assert (out / "trajectories" / f"{AGENTS[0]}.txt").exists()
    # 4. the restart completes, decoding nothing
    done = _watch("none", agents, out)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"0 pairs decoded, {len(every)} reused" in done.stderr, done.stderr
    assert _cached(out) == every
    report = read_published(out)
    assert report is not None and report["counts"]["candidates"] == len(every)
    assert set(report["outputs"]) >= {f"trajectories/{a}.txt" for a in AGENTS} | {"map.ply", "transforms.json"}
    # 5. restarted once more with nothing new: it resumes from the publication and fuses nothing
    again = _watch("none", agents, out)
    assert again.returncode == 0 and "up to date" in again.stdout, (again.stdout, again.stderr[-2000:])
    # 6. an agent republishes and the next round is killed in its output stage: the earlier
    #    publication's report is gone, so the half-rewritten folder does not look complete
    write_submap(agents[1], read_submap(agents[1]))
    _killed(_watch("output", agents, out), out)
    final = _watch("none", agents, out)
    assert final.returncode == 0 and "0 pairs decoded" in final.stderr, final.stderr[-2000:]
    assert read_published(out) is not None
    # a tampered output makes the folder incomplete
    traj = out / "trajectories" / f"{AGENTS[1]}.txt"
    traj.write_text(traj.read_text() + "\n")
    assert read_published(out) is None
    assert json.loads((out / "report.json").read_text())["cache"]["decoded"] == 0
