"""The agent end to end on the synthetic benchmark: accuracy, loop edges, relocalisation, CLI."""

from __future__ import annotations

import json

import numpy as np

from gtsam_mamd.agent.slam import AgentSLAM
from gtsam_mamd.cli import main
from gtsam_mamd.config import RETRIEVAL_METHOD, load_config
from gtsam_mamd.data.preprocess import network_frames
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.eval.ate import Trajectory, ate
from gtsam_mamd.eval.overlap import depth_overlap
from gtsam_mamd.prior import make_prior
from gtsam_mamd.submap.format import Manifest
from gtsam_mamd.submap.reader import read_submap
from tests.conftest import SYNTH_OVERRIDES


def _gt(synth_root, name="synth_agent1"):
    seq = open_sequence(resolve_sequence(name, data_root=synth_root), load_config().dataset)
    ts, poses = seq.gt_trajectory()
    return seq, Trajectory(ts, poses, f"{name} ground truth")


def _path_length(poses: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)))


def test_simulated_agent_ate_within_2_percent_of_path(synth_root, synth_submaps):
    _, gt = _gt(synth_root)
    length = _path_length(gt.poses)
    for name in ("keyframes.txt", "trajectory.txt"):
        res = ate(gt, Trajectory.read(synth_submaps["synth_agent1"] / name), "sim3")
        assert res.stats.rmse <= 0.02 * length, f"{name}: ATE {res.stats.rmse:.3f} m over a {length:.2f} m path"


def _overlap(fi, fj) -> float:
    """Fraction of frame j's valid depth pixels that project into frame i at a consistent depth."""
    return depth_overlap(fi.depth, fi.T_wc_gt, fi.camera, fj.depth, fj.T_wc_gt, fj.camera, rel_tol=0.05)


def test_loop_edges_are_true_overlaps(synth_root, synth_submaps):
    seq, _ = _gt(synth_root)
    sub = read_submap(synth_submaps["synth_agent1"])
    loops = [e for e in sub.edges if e["kind"] == "loop"]
    assert loops, "retrieval proposed no accepted loop edge"
    frame_of = dict(zip(sub.kf_id.tolist(), sub.frame_index.tolist()))
    true = [_overlap(seq[frame_of[e["i"]]], seq[frame_of[e["j"]]]) > 0.1 for e in loops]
    assert np.mean(true) >= 0.9


def test_submap_manifest_describes_the_run(synth_submaps):
    m = json.loads((synth_submaps["synth_agent1"] / "manifest.json").read_text())
    assert m["complete"] and m["prior"]["simulated"]
    assert m["counts"]["frames"] == 120 and m["counts"]["keyframes"] >= 3
    assert m["config"]["dataset"]["img_size"] == 128 and m["config"]["prior"]["name"] == "simulated"
    assert m["use_calib"] is False and m["fix_scale"] is False and m["retrieval_method"] == RETRIEVAL_METHOD
    assert Manifest.from_dict(m).counts.frames == 120
    assert m["fps"] > 0 and set(m["timings"]) >= {"prior", "matching", "tracking", "graph"}


def test_relocalises_after_a_black_gap(synth_root):
    cfg = load_config(overrides=SYNTH_OVERRIDES)
    seq = open_sequence(resolve_sequence("synth_agent1", data_root=synth_root), cfg.dataset)
    slam = AgentSLAM(make_prior("simulated", device="cpu"), cfg)
    gap = range(20, 24)
    records = []
    for frame, _ in list(network_frames(seq, cfg))[:40]:
        if frame.index in gap:
            frame.rgb = np.zeros_like(frame.rgb)
            frame.depth = np.zeros_like(frame.depth)
        records.append(slam.process(frame))
    status = [r.status for r in records]
    assert all(status[i] == "lost" for i in gap)
    assert "relocalised" in status[24:], status
    first_back = status.index("relocalised", 24)
    assert all(s != "lost" for s in status[first_back:])
    idx, ts, poses = slam.frame_poses()
    gt = np.array([seq[int(i)].T_wc_gt for i in idx])
    res = ate(Trajectory(ts, gt, "gt"), Trajectory(ts, poses, "est"), "sim3")
    length = _path_length(gt)
    assert res.rmse < 0.02 * length, f"ATE {res.rmse:.4f} m over a {length:.2f} m path"
    # the relocalised frames are placed as well as the rest, not just re-attached somewhere
    after = idx >= first_back
    assert after.sum() >= 10 and res.errors[after].max() < 0.05 * length, \
        f"{after.sum()} frames after relocalisation, worst error {res.errors[after].max():.4f} m"


def test_cli_reports_missing_checkpoint_and_unknown_sequence(capsys, tmp_path, monkeypatch):
    monkeypatch.delenv("MAST3R_CHECKPOINT", raising=False)
    assert main(["agent", "--seq", "synth_agent1", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    assert "--checkpoint" in capsys.readouterr().err
    assert main(["agent", "--seq", "synth_agnet1", "--prior", "simulated", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "unknown sequence 'synth_agnet1'" in err and "synth_agent1" in err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
