"""The agent with the ``rgbd`` prior on a synthetic sequence: drift, ATE and metric scale (issues 5, 6, 10)."""

from __future__ import annotations

import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.agent.slam import AgentSLAM
from gtsam_mamd.config import load_config
from gtsam_mamd.data.preprocess import network_frames
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.eval.ate import Trajectory, ate
from gtsam_mamd.prior import make_prior
from tests.conftest import SYNTH_OVERRIDES

FRAMES = 60


@pytest.fixture(scope="module")
def run(synth_root):
    cfg = load_config(overrides=SYNTH_OVERRIDES)
    seq = open_sequence(resolve_sequence("synth_agent1", data_root=synth_root), cfg.dataset)
    slam = AgentSLAM(make_prior("rgbd", device="cpu"), cfg)
    gt = {}
    for frame, _ in list(network_frames(seq, cfg))[:FRAMES]:
        gt[frame.index] = frame.T_wc_gt
        slam.process(frame)
    idx, ts, poses = slam.frame_poses()
    return slam, ts, poses, np.array([gt[int(i)] for i in idx])


def test_tracks_every_frame_with_final_drift_under_1_percent(run):
    slam, _, poses, gt = run
    assert slam.stats.lost == 0 and len(poses) == FRAMES
    # metric depth: SE(3) tracking and unit-scale keyframes (config fix_scale: null -> prior.capabilities.metric)
    assert slam.residual.fix_scale and all(abs(sim3.scale(kf.T_wc) - 1.0) < 1e-6 for kf in slam.keyframes)
    assert np.allclose([sim3.scale(P) for P in poses], 1.0, atol=1e-6)
    length = float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)))
    drift = np.linalg.norm(sim3.relative(poses[0], poses[-1])[:3, 3] - sim3.relative(gt[0], gt[-1])[:3, 3])
    assert drift < 0.01 * length, f"final drift {drift:.4f} m over a {length:.2f} m path"


def test_ate_within_2_cm(run):
    _, ts, poses, gt = run
    for mode in ("se3", "sim3"):
        res = ate(Trajectory(ts, gt, "gt"), Trajectory(ts, poses, "rgbd"), mode)
        assert res.stats.rmse <= 0.02, f"{mode}: ATE {res.stats.rmse:.4f} m"
