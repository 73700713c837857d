"""Bad frames: a black frame (no image, no depth), a frame of NaN depth and a duplicated frame.

None of them crashes the tracker or the agent: the tracker reports the loss with a reason
(``TrackResult.ok`` False), and :class:`AgentSLAM` records the frame as lost, relocalises on the
next good frames and keeps every reported pose finite.
"""

from __future__ import annotations

import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.agent.slam import AgentSLAM
from gtsam_mamd.config import load_config
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.frontend.tracking import FrameTracker
from gtsam_mamd.prior import make_prior
from tests.frontend.synth_frames import frame, rotation_error

PRIORS = ("simulated", "rgbd")


def black(f: Frame) -> Frame:
    """A covered lens: black image and no depth."""
    f.rgb = np.zeros_like(f.rgb)
    f.depth = np.zeros_like(f.depth)
    return f


def nan_depth(f: Frame) -> Frame:
    f.depth = np.full_like(f.depth, np.nan)
    return f


def _tracker(name: str):
    cfg = load_config()
    prior = make_prior(name, device="cpu")
    f0 = frame(0)
    X, C = prior.mono(f0)
    kf = Keyframe(0, f0, f0.T_wc_gt.copy(), CanonicalPointmap.first(X, C))
    return FrameTracker(prior, cfg.tracking, cfg.matching, ResidualModel(cfg.use_calib)), kf


@pytest.mark.parametrize("prior", PRIORS)
@pytest.mark.parametrize("bad", [black, nan_depth], ids=["black", "nan-depth"])
def test_tracking_reports_the_loss(prior, bad):
    tracker, kf = _tracker(prior)
    N = kf.pointmap.N
    res = tracker.track(bad(frame(1)), kf, kf.T_wc)
    assert not res.ok
    assert "match fraction" in res.reason and "< 0.05" in res.reason, res.reason
    assert res.match_frac < 0.05 and not res.new_keyframe
    assert np.all(np.isfinite(res.T_wf))
    assert kf.pointmap.N == N, "a lost frame is not fused into the keyframe"
    assert tracker.idx_init is not None, "the matches are kept even when tracking fails (spec §4.1)"
    # the tracker recovers on the next good frame
    res = tracker.track(frame(2), kf, kf.T_wc)
    assert res.ok, res.reason


@pytest.mark.parametrize("prior", PRIORS)
def test_duplicated_frame_tracks_at_the_same_pose(prior):
    tracker, kf = _tracker(prior)
    first = tracker.track(frame(2), kf, kf.T_wc)
    again = tracker.track(frame(2), kf, first.T_wf)
    assert first.ok and again.ok
    assert np.linalg.norm(sim3.log(sim3.relative(first.T_wf, again.T_wf))) < 2e-3


@pytest.mark.parametrize("prior", PRIORS)
def test_keyframe_tracked_against_itself_sits_at_the_identity(prior):
    tracker, kf = _tracker(prior)
    res = tracker.track(frame(0), kf, kf.T_wc)
    assert res.ok and res.match_frac > 0.85
    assert np.linalg.norm(sim3.log(res.T_kf)) < 2e-3, res.T_kf


def test_agent_handles_bad_frames():
    """Frames 0-3 good, frame 3 twice, 4 black, 5 NaN depth, 6-19 good again."""
    cfg = load_config(overrides=("local_opt.pixel_stride=2",))
    slam = AgentSLAM(make_prior("simulated", device="cpu"), cfg)
    stream = [frame(i) for i in range(4)] + [frame(3), black(frame(4)), nan_depth(frame(5))]
    stream += [frame(i) for i in range(6, 20)]
    status = [slam.process(f).status for f in stream]
    assert status[:5] == ["keyframe"] + ["tracked"] * 4, status
    assert status[5:7] == ["lost", "lost"], status
    assert slam.stats.messages[0] == "frame 4: tracking lost (match fraction 0.000 < 0.05)", slam.stats.messages
    assert status[7] == "relocalised" and "lost" not in status[7:], status
    idx, _, poses = slam.frame_poses()
    assert 4 not in idx and 5 not in idx and np.all(np.isfinite(poses))
    twice = poses[idx == 3]
    assert len(twice) == 2 and np.linalg.norm(sim3.log(sim3.relative(twice[0], twice[1]))) < 2e-3
    # every pose, before and after the relocalisation, has the right orientation relative to frame 0
    gt = {f.index: f.T_wc_gt for f in stream}
    for i, T in zip(idx, poses):
        err = rotation_error(sim3.relative(gt[0], gt[int(i)]), sim3.relative(poses[0], T))
        assert err < 0.01, f"frame {i}: rotation error {err:.4f} rad"
