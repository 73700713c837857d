"""The keyframe rule (spec §6.1): the two overlap fractions by hand, and a trigger when overlap drops."""

from __future__ import annotations

import numpy as np
import torch

from gtsam_mamd.config import load_config
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe, is_new_keyframe, keyframe_fractions
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.frontend.tracking import FrameTracker
from gtsam_mamd.prior.simulated import SimulatedPrior
from tests.frontend.synth_frames import frame, overlap


def test_fractions_by_hand():
    # 8 keyframe pixels; frame of 10 pixels
    valid_match = torch.tensor([1, 1, 1, 1, 1, 0, 0, 1], dtype=torch.bool)
    valid_kf = torch.tensor([1, 1, 0, 1, 0, 0, 0, 1], dtype=torch.bool)  # valid and q > Q_conf
    idx_f2k = torch.tensor([3, 3, 4, 7, 7, 9, 9, 0])
    match_frac, unique_frac = keyframe_fractions(valid_kf, idx_f2k, valid_match, n_pixels=10)
    assert match_frac == 4 / 8
    # valid matches land on frame pixels {3, 4, 7, 0}; pixel 9 is only hit by invalid matches
    assert unique_frac == 4 / 10


def test_rule_is_the_minimum_of_both_against_the_threshold():
    assert not is_new_keyframe(0.9, 0.5)
    assert is_new_keyframe(0.9, 0.3)
    assert is_new_keyframe(0.2, 0.9)
    assert not is_new_keyframe(0.333, 0.5), "the comparison is strict"
    assert is_new_keyframe(0.5, 0.45, threshold=0.5)


def test_keyframe_triggers_when_overlap_drops():
    """Track the synthetic sequence against a fixed keyframe 0 (as the tracker does between
    keyframes): both fractions fall as the camera moves away, and the rule fires once their minimum
    crosses 0.333, which happens where the true overlap has fallen to about a third."""
    cfg = load_config()
    prior = SimulatedPrior("cpu", seed=0)
    f0 = frame(0)
    X, C = prior.mono(f0)
    kf = Keyframe(0, f0, f0.T_wc_gt.copy(), CanonicalPointmap.first(X, C))
    tracker = FrameTracker(prior, cfg.tracking, cfg.matching, ResidualModel(cfg.use_calib))
    T_guess = kf.T_wc
    fractions, triggered = [], []
    for i in range(1, 13):
        res = tracker.track(frame(i), kf, T_guess)
        assert res.ok, f"frame {i}: {res.reason}"
        T_guess = res.T_wf
        f = min(res.match_frac, res.unique_frac)
        fractions.append(f)
        triggered.append(res.new_keyframe)
        assert res.new_keyframe == (f < cfg.tracking.match_frac_thresh)
        if res.new_keyframe:
            break
    first = len(triggered)
    assert triggered[-1] and not any(triggered[:-1]), triggered
    assert first >= 5, f"keyframe already at frame {first} (fractions {np.round(fractions, 3)})"
    assert fractions[0] > 0.6 and np.all(np.diff(fractions) < 0.02), np.round(fractions, 3)
    true_overlap = overlap(f0, frame(first))
    assert 0.2 < true_overlap < 0.5, true_overlap
    assert overlap(f0, frame(first - 1)) > true_overlap
