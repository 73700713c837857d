"""An agent that starts inside a fused map (``agent --map``, ``--localize-only``) on the synthetic room.

Agents 1 and 2 are fused into map A. Agent 3 starts where A has not been: its first frames cannot
be placed and are reported lost; once it enters A's part of the room it is placed by A's
keyframes. Mapping, it publishes a submap in A's frame (its keyframes tied to A's, held fixed),
which a join of A places at the identity.
Localising only, it adds no keyframe and its frames' poses are in A's frame. Every pose is judged
in A's frame: one Sim(3) of A's trajectories onto the ground truth, applied unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.agent.run import run_agent
from gtsam_mamd.config import apply_overrides, load_config
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.errors import MapError, SubmapError
from gtsam_mamd.eval.ate import Trajectory, joint_ate
from gtsam_mamd.kinds import STATUS_CODES, STATUS_NAMES, FrameStatus
from gtsam_mamd.pipeline.base_map import load_base_map
from gtsam_mamd.server import fuse
from gtsam_mamd.server.join import Join
from gtsam_mamd.submap.format import LOCALIZATION_FRAMES, MANIFEST, TRAJECTORY_TUM, sha256
from gtsam_mamd.submap.reader import read_manifest
from tests.conftest import SYNTH_OVERRIDES
from tests.server.test_fuse import cfg, prior  # noqa: F401 (the module's fixtures)
from tests.server.test_join import folder_hash

OLD = ("synth_agent1", "synth_agent2")
NEW = "synth_agent3"


def _gt(synth_root, name: str) -> Trajectory:
    ts, poses = open_sequence(resolve_sequence(name, data_root=synth_root), load_config().dataset).gt_trajectory()
    return Trajectory(ts, poses, f"{name} ground truth")


@pytest.fixture(scope="module")
def map_a(synth_map_a):
    return synth_map_a[0]


@pytest.fixture(scope="module")
def to_map(map_a, synth_root):
    """The Sim(3) of map A's trajectories onto the ground truth (A's frame -> the truth's)."""
    return joint_ate({a: (_gt(synth_root, a), Trajectory.read(map_a / "trajectories" / f"{a}.txt")) for a in OLD},
                     "sim3").T_align


def _errors(est: Trajectory, gt: Trajectory, T: np.ndarray) -> np.ndarray:
    """Position error [m] of each pose of ``est`` (A's frame) under ``T``, against the truth."""
    idx = np.abs(gt.timestamps[None] - est.timestamps[:, None]).argmin(1)
    return np.linalg.norm(sim3.act(T, est.positions) - gt.positions[idx], axis=1)


@pytest.fixture(scope="module")
def mapping(map_a, synth_root, cfg, prior, tmp_path_factory):
    """Agent 3 mapping inside A."""
    out = tmp_path_factory.mktemp("in_map") / NEW
    base = load_base_map(str(map_a), prior, cfg)
    run = run_agent(resolve_sequence(NEW, data_root=synth_root), out, prior, cfg, progress=False, base=base)
    return run, out


@pytest.fixture(scope="module")
def localized(map_a, synth_root, cfg, prior, tmp_path_factory):
    """Agent 3 localising only in A, through the command line; A's folder hash before."""
    from gtsam_mamd.cli import main

    before = folder_hash(map_a)
    out = tmp_path_factory.mktemp("localized") / NEW
    assert main(["agent", "--seq", NEW, "--data-root", str(synth_root), "--map", str(map_a), "--localize-only",
                 "--prior", "simulated", "--device", "cpu", "--quiet", "--out", str(out),
                 *[a for o in SYNTH_OVERRIDES for a in ("--set", o)]]) == 0
    return out, before


def test_agent_in_a_map_publishes_in_its_frame(mapping, map_a, synth_root, to_map):
    run, out = mapping
    m = read_manifest(out)
    assert m.map is not None and not m.map.localize_only
    assert m.map.url == str(Path(map_a).resolve())
    assert m.map.report_sha256 == sha256((map_a / "report.json").read_bytes())
    assert m.counts.placements == 1 and m.counts.keyframes >= 2
    status = np.array([r.status for r in run.slam.frames])
    first = int(np.argmax(status != FrameStatus.LOST))
    assert first > 0, "agent 3 starts outside A: its first frames cannot be placed"
    assert np.all(status[:first] == FrameStatus.LOST) and status[first] == FrameStatus.KEYFRAME
    err = _errors(Trajectory.read(out / TRAJECTORY_TUM), _gt(synth_root, NEW), to_map)
    assert len(err) == m.counts.tracked
    assert err[0] <= 0.03, f"the placed frame is {100 * err[0]:.2f} cm off in A's frame"
    assert m.counts.map_edges > 0  # A's keyframes, held fixed, keep the agent's map in A's frame
    assert np.sqrt(np.mean(err ** 2)) <= 0.02, f"{100 * np.sqrt(np.mean(err ** 2)):.2f} cm in A's frame"


def test_join_places_an_agent_that_started_in_the_map(mapping, map_a, synth_root, to_map, cfg, prior, tmp_path):
    _, sub = mapping
    result = fuse([sub], tmp_path / "B", prior, cfg, join=Join(str(map_a), map_fixed=True))
    join = result.report["map"]["join"]
    assert join["started_in_map"] == [NEW]
    assert result.report["components"] == [[*OLD, NEW]]
    err = _errors(Trajectory.read(tmp_path / "B" / "trajectories" / f"{NEW}.txt"), _gt(synth_root, NEW), to_map)
    assert np.sqrt(np.mean(err ** 2)) <= 0.015, f"{100 * np.sqrt(np.mean(err ** 2)):.2f} cm in A's frame"


def test_run_starts_its_agents_in_the_map_and_joins_it(mapping, map_a, synth_root, to_map, tmp_path):
    """``gtsam-mamd run --map A``: the agent maps in A (as ``agent --map``) and the fusion joins A."""
    from gtsam_mamd.config import prior_overrides
    from gtsam_mamd.pipeline.jobs import RunOptions
    from gtsam_mamd.pipeline.run import run_pipeline

    before = folder_hash(map_a)
    opts = RunOptions(overrides=SYNTH_OVERRIDES + prior_overrides("simulated"), data_root=str(synth_root),
                      map=str(map_a))
    res = run_pipeline([NEW], str(tmp_path / "run"), opts, workers=1, evaluate=False, map_fixed=True)
    assert res.fused is not None and not res.summary["failed"]
    sub = read_manifest(tmp_path / "run" / "agents" / NEW)
    assert sub.map is not None and sub.map.report_sha256 == sha256((map_a / "report.json").read_bytes())
    assert sub.counts.placements == 1 and sub.counts.keyframes == read_manifest(mapping[1]).counts.keyframes
    report = json.loads((tmp_path / "run" / "fused" / "report.json").read_text())
    assert report["map"]["join"]["started_in_map"] == [NEW] and report["map"]["join"]["map_fixed"]
    assert report["components"] == [[*OLD, NEW]]
    err = _errors(Trajectory.read(tmp_path / "run" / "fused" / "trajectories" / f"{NEW}.txt"), _gt(synth_root, NEW),
                  to_map)
    assert np.sqrt(np.mean(err ** 2)) <= 0.015, f"{100 * np.sqrt(np.mean(err ** 2)):.2f} cm in A's frame"
    assert folder_hash(map_a) == before


def test_run_with_a_missing_map_fails_before_any_agent(synth_root, tmp_path):
    from gtsam_mamd.pipeline.jobs import RunOptions
    from gtsam_mamd.pipeline.run import run_pipeline

    with pytest.raises(MapError, match="nowhere"):
        run_pipeline([NEW], str(tmp_path / "run"), RunOptions(data_root=str(synth_root), map=str(tmp_path / "nowhere")))
    assert not (tmp_path / "run" / "agents").exists()


def test_localize_only_adds_nothing_and_places_every_frame_or_reports_it_lost(localized, map_a, synth_root,
                                                                               to_map):
    out, before = localized
    assert folder_hash(map_a) == before
    m = read_manifest(out)
    assert m.localization and m.counts.keyframes == 0 and m.counts.edges == 0 and m.counts.graph_solves == 0
    assert m.counts.placements >= 1 and m.counts.tracked + m.counts.lost == m.counts.frames
    assert sorted(p.name for p in out.iterdir()) == sorted([MANIFEST, TRAJECTORY_TUM, LOCALIZATION_FRAMES])
    est = Trajectory.read(out / TRAJECTORY_TUM)
    assert len(est.timestamps) == m.counts.tracked >= m.counts.frames // 2
    err = _errors(est, _gt(synth_root, NEW), to_map)
    assert np.sqrt(np.mean(err ** 2)) <= 0.02, f"{100 * np.sqrt(np.mean(err ** 2)):.2f} cm in A's frame"
    assert err.max() <= 0.05, "a frame was placed wrongly"


def test_a_map_within_a_memory_budget_localizes_alike(localized, map_a, synth_root, cfg, prior, tmp_path):
    tight = apply_overrides(cfg, ["server.memory_budget=1.0"])
    base = load_base_map(str(map_a), prior, tight)
    run_agent(resolve_sequence(NEW, data_root=synth_root), tmp_path / "loc", prior, tight, progress=False, base=base,
              localize_only=True)
    cache = base.keyframes[0].payloads.cache
    assert cache.evicted > 0 and cache.peak <= cache.budget == 1_000_000
    ours, theirs = (Trajectory.read(d / TRAJECTORY_TUM) for d in (tmp_path / "loc", localized[0]))
    assert np.array_equal(ours.timestamps, theirs.timestamps)
    assert np.allclose(ours.poses, theirs.poses, atol=1e-9)


def test_a_localization_run_is_evaluated_and_never_fused(localized, synth_root, cfg, prior, tmp_path):
    from gtsam_mamd.eval.run_eval import evaluate_run

    out, _ = localized
    res = evaluate_run(out, out=tmp_path / "eval", data_root=synth_root, plots=False, baselines_file=None)
    assert set(res.doc["ate"]) == {"frames"}
    assert res.doc["run"]["layout"] == "localization"
    with pytest.raises(SubmapError, match=r"a localisation run \(agent --localize-only"):
        fuse([out], tmp_path / "F", prior, cfg)


def test_a_map_made_otherwise_is_refused_by_field(map_a, synth_root, cfg, prior, tmp_path):
    with pytest.raises(MapError, match=r"map.json: use_calib is False in the map but True in the agent"):
        load_base_map(str(map_a), prior, apply_overrides(cfg, ["use_calib=true"]))
    small = apply_overrides(cfg, ["dataset.img_size=64"])
    with pytest.raises(MapError, match=r"its keyframes are 128x96 at the network resolution and this sequence's "
                                       r"frames 64x48"):
        run_agent(resolve_sequence(NEW, data_root=synth_root), tmp_path / "a", prior, small, progress=False,
                  base=load_base_map(str(map_a), prior, small))
    with pytest.raises(MapError, match=r"map folder not found"):
        load_base_map(str(tmp_path / "nowhere"), prior, cfg)


def test_localize_only_needs_a_map(synth_root, tmp_path, capsys):
    from gtsam_mamd.cli import main

    assert main(["agent", "--seq", NEW, "--data-root", str(synth_root), "--localize-only", "--out",
                 str(tmp_path / "x")]) == 2
    assert "give the map to localise in (--map FUSED)" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_every_frame_is_recorded_placed_or_lost(localized):
    out, _ = localized
    doc = json.loads((out / MANIFEST).read_text())
    assert doc["map"]["localize_only"] is True
    assert any("placed in map" in msg for msg in doc["messages"])
    with np.load(out / LOCALIZATION_FRAMES) as z:
        status, ts = z["status"], z["timestamp"]
    assert len(status) == doc["counts"]["frames"]
    assert set(np.unique(status)) <= {STATUS_CODES[FrameStatus.TRACKED], STATUS_CODES[FrameStatus.RELOCALISED],
                                      STATUS_CODES[FrameStatus.LOST]}, [STATUS_NAMES[c] for c in np.unique(status)]
    placed = status != STATUS_CODES[FrameStatus.LOST]
    assert int((~placed).sum()) == doc["counts"]["lost"]
    assert np.allclose(Trajectory.read(out / TRAJECTORY_TUM).timestamps, ts[placed], atol=1e-6)
