"""Session-wide test settings and shared synthetic fixtures.

Torch runs single-threaded in tests: results do not depend on it, several tests start worker
processes, and on shared machines multi-threaded CPU kernels slow down by orders of magnitude.

The synthetic scene and its agents' submaps are made once per test run, not once per xdist worker:
they go into the run's shared temporary folder, each piece under its own file lock, and the workers
take the agents in different orders so that two of them make two agents at once.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Callable

import pytest
import torch
from filelock import FileLock

#: The reduced synthetic benchmark used by the end-to-end tests: 3 agents, 120 frames, 128x96.
SYNTH_SIZE = (128, 96)
SYNTH_FRAMES = 120
#: Run-config overrides matching that size (the CPU needs a coarser graph than the GPU default).
SYNTH_OVERRIDES = ("dataset.img_size=128", "local_opt.pixel_stride=2")


@pytest.fixture(scope="session", autouse=True)
def _single_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _run_dir(tmp_path_factory) -> Path:
    """The temporary folder all workers of this test run share (pytest's own under xdist)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def _made_once(path: Path, make: Callable[[Path], None]) -> Path:
    """``path``, made by ``make(staging)`` by the first worker that asks and renamed into place.

    A worker that finds it in progress waits on its lock; a ``make`` that fails leaves nothing."""
    with FileLock(str(path) + ".lock"):
        if not path.exists():
            staging = path.with_name(path.name + ".partial")
            shutil.rmtree(staging, ignore_errors=True)
            make(staging)
            staging.rename(path)
    return path


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """A data root holding ``SynthMultiagent/synth_room`` (the ``synth_agentK`` sequences)."""
    from gtsam_mamd.data.synth import generate_scene

    def make(root: Path) -> None:
        generate_scene(root / "SynthMultiagent", agents=3, frames=SYNTH_FRAMES, size=SYNTH_SIZE, seed=0)

    return _made_once(_run_dir(tmp_path_factory) / "synth_data", make)


@pytest.fixture(scope="session")
def synth_submaps(synth_root, tmp_path_factory) -> dict[str, Path]:
    """Submaps of the three synthetic agents with the simulated prior, made once per test run."""
    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.registry import resolve_sequence
    from gtsam_mamd.prior import make_prior

    out = _run_dir(tmp_path_factory) / "submaps"
    out.mkdir(exist_ok=True)
    cfg = load_config(overrides=SYNTH_OVERRIDES)
    names = [f"synth_agent{k}" for k in (1, 2, 3)]
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:] or 0)
    shift = worker % len(names)

    def make(name: str) -> Callable[[Path], None]:
        def run(staging: Path) -> None:
            run_agent(resolve_sequence(name, data_root=synth_root), staging, make_prior("simulated", device="cpu"),
                      cfg, progress=False)
        return run

    for name in names[shift:] + names[:shift]:
        _made_once(out / name, make(name))
    return {name: out / name for name in names}


@pytest.fixture(scope="session")
def synth_map_a(synth_submaps, tmp_path_factory) -> tuple[Path, Path]:
    """Map A, synthetic agents 1 and 2 fused with the simulated prior, made once per test run: the map's
    folder, and a folder holding every pair its fusion decoded (a ``PersistentPairCache``'s)."""
    from gtsam_mamd.config import load_config
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server import fuse
    from gtsam_mamd.server.pair_store import PersistentPairCache

    def make(staging: Path) -> None:
        fuse([synth_submaps[a] for a in ("synth_agent1", "synth_agent2")], staging / "map",
             make_prior("simulated", device="cpu"), load_config(overrides=SYNTH_OVERRIDES),
             cache=PersistentPairCache(staging / "pairs"))

    root = _made_once(_run_dir(tmp_path_factory) / "map_a", make)
    return root / "map", root / "pairs"


#: Test files whose results go through the tracker's solve and whole agent and server runs on the
#: synthetic scene (the set that once failed on AVX2-only CPUs): ``.ci/run`` runs them a second
#: time under another CPU kernel capability (``ATEN_CPU_CAPABILITY=default``), so that no result
#: depends on the CPU it ran on.
END_TO_END = ("tests/agent/test_agent.py", "tests/server/test_fuse.py", "tests/frontend/test_tracking.py",
              "tests/frontend/test_pose_numerics.py", "tests/frontend/test_kernels.py")


def pytest_collection_modifyitems(config, items):
    root = Path(__file__).resolve().parent.parent
    for item in items:
        rel = Path(str(item.fspath)).resolve().relative_to(root).as_posix()
        if rel.startswith(END_TO_END):
            item.add_marker(pytest.mark.e2e)
