"""The ``rgbd`` prior: back-projection, cross-view prediction, confidences, registration."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from factors import sim3
from gtsam_mamd.config import load_config
from gtsam_mamd.data.preprocess import network_frames
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.frontend.matching import match
from gtsam_mamd.prior.rgbd import FAR_DEPTH, DepthNoise, RGBDPrior
from gtsam_mamd.prior.rgbd.odometry import snapped
from tests.conftest import SYNTH_OVERRIDES


@pytest.fixture(scope="module")
def frames(synth_root):
    cfg = load_config(overrides=SYNTH_OVERRIDES)
    seq = open_sequence(resolve_sequence("synth_agent1", data_root=synth_root), cfg.dataset)
    return [f for f, _ in network_frames(seq, cfg)][:12]


@pytest.fixture()
def prior():
    return RGBDPrior("cpu")


def _pose_error(T: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    """(rotation degrees, translation metres) of T against G."""
    return float(np.degrees(sim3.rotation_angle(G, T))), float(np.linalg.norm(sim3.relative(G, T)[:3, 3]))


def _all_finite(pred) -> bool:
    tensors = [pred.X_ii, pred.C_ii, pred.Q_ii, pred.X_ji, pred.C_ji, pred.Q_ji, pred.D_ii, pred.D_ji]
    return all(bool(torch.isfinite(t).all()) for t in tensors if t is not None)


def test_backprojection_is_exact(frames, prior):
    f = frames[0]
    X, C = prior.mono(f)
    z = f.depth
    u, v = np.meshgrid(np.arange(f.shape[1]), np.arange(f.shape[0]))
    K = f.camera.K
    expected = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    np.testing.assert_allclose(X.numpy(), expected, rtol=1e-6, atol=1e-6)
    assert float(C.min()) >= 1.0


def test_cross_view_prediction_applies_the_relative_pose(frames, prior):
    fi, fj = frames[3], frames[0]
    G = sim3.relative(fi.T_wc_gt, fj.T_wc_gt)
    T = prior.relative_pose(fi, fj, G)
    rot, trans = _pose_error(T, G)
    assert rot < 0.3 and trans < 0.005, (rot, trans)  # the dense refinement keeps a good guess
    pred = prior.pair(fi, fj, G)
    expected = sim3.act(T, fj.camera.backproject(fj.depth).astype(np.float64))
    np.testing.assert_allclose(pred.X_ji.numpy(), expected, atol=1e-5)
    # the two views then agree: matching puts most keyframe pixels on the nearest frame pixel
    res = match(pred.X_ii[None], pred.X_ji[None], pred.D_ii[None], pred.D_ji[None])
    Xp = expected.reshape(-1, 3)
    uv = Xp[:, :2] / Xp[:, 2:] * [fi.camera.fx, fi.camera.fy] + [fi.camera.cx, fi.camera.cy]
    nearest = np.rint(uv[:, 0]) + fi.shape[1] * np.rint(uv[:, 1])
    ok = res.valid[0].numpy()
    assert ok.mean() > 0.5 and np.mean(res.idx[0].numpy()[ok] == nearest[ok]) > 0.95


def test_holes_and_edges_get_low_confidence_and_no_nan(frames, prior):
    f = frames[0]
    depth = f.depth.copy()
    H, W = depth.shape
    depth[10:20, 10:20] = 0.0
    depth[30:35, 40:45] = np.nan
    depth[50, 50] = np.inf
    depth[60:, 80:] *= 1.5  # a step: a depth discontinuity along row 60 and column 80
    f = replace(f, depth=depth, encoding=None)
    v = prior.view(f)
    X, C, Q = v.X.numpy(), v.C.numpy(), v.Q.numpy()
    assert np.isfinite(X).all() and np.isfinite(C).all() and np.isfinite(Q).all()
    nz = prior.noise
    holes = np.zeros((H, W), bool)
    holes[10:20, 10:20] = holes[30:35, 40:45] = holes[50, 50] = True
    np.testing.assert_allclose(X[holes][:, 2], FAR_DEPTH)
    assert (C[holes] == 1.0).all() and (Q[holes] == nz.Q_invalid).all()
    assert (Q[59:61, 85:90] == nz.Q_edge).all() and (Q[65:70, 79:81] == nz.Q_edge).all()
    # neighbours of a hole are not edges (sensor depth has one-pixel cracks)
    assert Q[15, 21] > prior.Q_conf and Q[9, 15] > prior.Q_conf
    good = ~holes & (Q > prior.Q_conf)
    assert good.mean() > 0.8 and (C[good] >= nz.C_floor).all() and (C[good] <= nz.C_max).all()
    # no match that touches a hole or an edge can pass the match threshold
    low = Q[Q < prior.Q_conf]
    assert np.sqrt(low.max() * Q.max()) < prior.Q_conf
    pred = prior.pair(f, frames[1], sim3.relative(f.T_wc_gt, frames[1].T_wc_gt))
    assert _all_finite(pred)


def test_bad_noise_model_is_a_config_error():
    from gtsam_mamd.errors import ConfigError

    with pytest.raises(ConfigError, match="Q_edge"):
        RGBDPrior("cpu", noise=DepthNoise(Q_edge=1.0))
    with pytest.raises(ConfigError, match="C_edge < C_floor"):
        DepthNoise(C_edge=3.5)


def test_registration_without_a_guess_recovers_the_relative_pose(frames, prior):
    for i, j in [(0, 3), (2, 8)]:
        G = sim3.relative(frames[i].T_wc_gt, frames[j].T_wc_gt)
        reg = prior.register(frames[i], frames[j])
        assert reg is not None and reg.inliers >= prior.registration.min_inliers
        rot, trans = _pose_error(reg.T_ij, G)
        assert rot < 1.0 and trans < 0.02, (i, j, rot, trans)
        rot, trans = _pose_error(prior.relative_pose(frames[i], frames[j]), G)  # densely refined
        assert rot < 0.3 and trans < 0.005, (i, j, rot, trans)


def test_failed_registration_gives_no_valid_matches(frames, prior):
    fi = frames[0]
    rng = np.random.default_rng(0)
    noise = replace(frames[5], rgb=rng.integers(0, 256, frames[5].rgb.shape, dtype=np.uint8),
                    depth=np.zeros_like(frames[5].depth), encoding=None)
    assert prior.register(fi, noise) is None and prior.relative_pose(fi, noise) is None
    for pred in (prior.pair(fi, noise), prior.pairs_symmetric([(fi, noise)])[0][0]):
        assert _all_finite(pred)
        res = match(pred.X_ii[None], pred.X_ji[None], pred.D_ii[None], pred.D_ji[None])
        q = torch.sqrt(pred.Q_ii.reshape(-1)[res.idx[0]] * pred.Q_ji.reshape(-1))
        assert not bool((res.valid[0] & (q > prior.Q_conf)).any())


def test_encoding_round_trips_and_missing_depth_is_reported(frames, prior):
    from gtsam_mamd.errors import DataError

    enc = prior.encode(replace(frames[0], encoding=None))
    again = prior.encoding_from_arrays(enc.arrays, enc.retrieval)
    assert set(again.arrays) == set(enc.arrays) and again.retrieval.shape[1] == 128
    assert len(enc.arrays["points"]) == len(enc.arrays["keypoints"]) > 20
    with pytest.raises(DataError, match="needs depth"):
        prior.mono(replace(frames[0], depth=None, encoding=None))


def test_consistency_prefers_the_true_pose_and_a_bad_guess_is_recovered(frames, prior):
    fi, fj = frames[4], frames[0]
    G = sim3.relative(fi.T_wc_gt, fj.T_wc_gt)
    off = sim3.make(sim3.exp(np.array([0.0, 0.15, 0.0, 0.0, 0.0, 0.0, 0.0]))[:3, :3], [0.25, 0.0, 0.1]) @ G
    assert prior.consistency(fi, fj, G) > 0.5 > 2 * prior.consistency(fi, fj, off)
    # the guess and its dense refinement fail the check, so the feature registration is tried
    rot, trans = _pose_error(prior.relative_pose(fi, fj, off), G)
    assert rot < 0.3 and trans < 0.005, (rot, trans)
    pred = prior.pair(fi, fj, off)  # the tracker starts its solve from the pose the prior used
    rot, trans = _pose_error(pred.T_ij, G)
    assert rot < 0.3 and trans < 0.005, (rot, trans)


def test_cached_measurements_give_the_same_bits_in_fresh_tensors(frames):
    """A prior that has measured many frames predicts a pair as a fresh one does, bit for bit."""
    fi, fj = frames[5], frames[1]
    G = sim3.relative(fi.T_wc_gt, fj.T_wc_gt)
    warm = RGBDPrior("cpu")
    for f in frames[6:]:  # more frames than the cache keeps, the keyframe among them
        warm.pair(f, fj, sim3.relative(f.T_wc_gt, fj.T_wc_gt))
    first = warm.pair(fi, fj, G)
    for t in (first.X_ii, first.C_ii, first.D_ii, first.Q_ii, first.C_ji, first.Q_ji):
        t.mul_(0.0)  # a caller writing to its prediction changes nothing cached
    warm.mono(fj)[0].mul_(0.0)
    cold = RGBDPrior("cpu")
    assert warm.consistency(fi, fj, G) == cold.consistency(fi, fj, G)
    again, fresh = warm.pair(fi, fj, G), cold.pair(fi, fj, G)
    np.testing.assert_array_equal(again.T_ij, fresh.T_ij)
    for name in ("X_ii", "C_ii", "D_ii", "Q_ii", "X_ji", "C_ji", "Q_ji", "D_ji"):
        assert torch.equal(getattr(again, name), getattr(fresh, name)), name


def test_dense_refinement_gives_the_same_bits_on_every_call(frames, prior):
    """Open3D's odometry differs from call to call in its last bits (about 1e-15, on one thread too);
    the refined pose is snapped, so every call, and every run, gets the same pose."""
    fi, fj = frames[3], frames[0]
    guess = sim3.make(sim3.exp(np.array([0.01, -0.02, 0.0, 0.01, 0.0, 0.0, 0.0]))[:3, :3], [0.01, 0.0, 0.0]) \
        @ sim3.relative(fi.T_wc_gt, fj.T_wc_gt)
    poses = [prior.refine(fi, fj, guess) for _ in range(6)]
    assert all(np.array_equal(T, poses[0]) for T in poses)
    rot, trans = _pose_error(poses[0], sim3.relative(fi.T_wc_gt, fj.T_wc_gt))
    assert rot < 0.3 and trans < 0.005, (rot, trans)


def test_snapped_pose_is_rigid_and_absorbs_last_bit_noise():
    rng = np.random.default_rng(4)
    for _ in range(20):
        T = sim3.make(sim3.exp(np.r_[rng.normal(size=3), 0, 0, 0, 0])[:3, :3], rng.normal(size=3))
        S = snapped(T)
        R = S[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)
        assert np.abs(S - T).max() < 1e-7
        noisy = T + rng.normal(size=(4, 4)) * 1e-15 * np.r_[1, 1, 1, 0][:, None]
        np.testing.assert_array_equal(snapped(noisy), S)
