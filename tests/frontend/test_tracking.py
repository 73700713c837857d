"""Tracking recovers a known Sim(3), scale included, in both residual modes (MASt3R-SLAM's ``tracker.py``).

The known pose: keyframe k is frame 0 of the synthetic room, the tracked frame f is frame 3
(about 14 cm and a few degrees away). The keyframe's canonical map is the prior's mono map
multiplied by ``MAP_SCALE``, so the true ``T_kf`` (frame camera in keyframe camera) is the
ground-truth relative pose with its translation in map units and the scale
``MAP_SCALE s_kk / s_fk``, where ``s_kk`` and ``s_fk`` are the simulated per-pair scales, read off
the predictions against the ground-truth depth. Errors are measured as the rotation angle (rad),
the translation error over the scene scale (median depth in map units) and the relative scale
error.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from factors import sim3
from gtsam_mamd.config import load_config
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.geometry import pixel_grid
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.pose import pixel_residual_fn, ray_residual_fn, solve_pose
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.frontend.tracking import FrameTracker
from gtsam_mamd.prior.simulated import SimulatedNoise, SimulatedPrior
from tests.frontend.synth_frames import frame, rotation_error

MAP_SCALE = 1.7
KF, F = 0, 3
#: Some keyframe pose in the world: tracking works in the keyframe's camera, whatever its pose.
T_WK = sim3.make(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [0.3, -0.2, 1.0], 0.8)
MODES = [pytest.param(False, id="uncalibrated-ray-dist"), pytest.param(True, id="calibrated-pixel-logdepth")]


def pair_scale(X: torch.Tensor, depth: np.ndarray) -> float:
    """The per-pair scale of a simulated pointmap in its own camera: median of z over true depth."""
    ok = depth > 0
    return float(np.median(X[..., 2].numpy()[ok] / depth[ok]))


def expected_T_kf(f_k, f_f, s_kk: float, s_fk: float) -> np.ndarray:
    """The true ``T_kf`` in the units of a keyframe map scaled by ``MAP_SCALE s_kk``."""
    rel = sim3.relative(f_k.T_wc_gt, f_f.T_wc_gt)
    return sim3.make(rel[:3, :3], MAP_SCALE * s_kk * rel[:3, 3], MAP_SCALE * s_kk / s_fk)


def pose_errors(T_true: np.ndarray, T_est: np.ndarray, scene_scale: float) -> tuple[float, float, float]:
    """(rotation rad, translation / scene scale, |scale ratio - 1|)."""
    return (rotation_error(T_true, T_est), float(np.linalg.norm(T_true[:3, 3] - T_est[:3, 3])) / scene_scale,
            abs(sim3.scale(T_est) / sim3.scale(T_true) - 1.0))


@pytest.mark.parametrize("calib", MODES)
def test_solve_pose_recovers_known_sim3_from_a_simulated_pair(calib):
    """solve_pose on the keyframe's map against the keyframe's points predicted in pair (f, k),
    pixel for pixel, with depth noise and the per-pair scale error.

    Gross outliers are off here: with ``sigma_dist = 10`` the distance residual never reaches the
    Huber threshold, so in the uncalibrated mode the scale is a least-squares fit of the distances
    and 2 % outliers (depth x exp(U(-0.7, 0.7))) shift it by about 2.7e-3 even with exact matches.
    """
    cfg = load_config(calib=calib).tracking
    prior = SimulatedPrior("cpu", seed=0, noise=SimulatedNoise(outlier_frac=0.0))
    f_k, f_f = frame(KF), frame(F)
    X_kk, _ = prior.mono(f_k)
    pred = prior.pair(f_f, f_k)
    s_kk, s_fk = pair_scale(X_kk, f_k.depth), pair_scale(pred.X_ii, f_f.depth)
    assert abs(s_kk / s_fk - 1.0) > 1e-3, "the two pairs should disagree in scale"
    X_k = (MAP_SCALE * X_kk).reshape(-1, 3)
    X_f = pred.X_ji.reshape(-1, 3)
    q = pred.Q_ji.reshape(-1)
    sqrt_q = torch.where(q > cfg.Q_conf, torch.sqrt(q), torch.zeros_like(q))
    if calib:
        H, W = f_k.shape
        K = torch.as_tensor(f_k.camera.K, dtype=torch.float32)
        residual = pixel_residual_fn(X_f, pixel_grid(H, W).reshape(-1, 2), torch.log(X_k[:, 2]), sqrt_q, K, (W, H),
                                     cfg.sigma_pixel, cfg.sigma_depth, cfg.pixel_border, cfg.depth_eps)
    else:
        residual = ray_residual_fn(X_k, X_f, sqrt_q, cfg.sigma_ray, cfg.sigma_dist)
    sol = solve_pose(residual, np.eye(4), cfg.huber, cfg.max_iters, cfg.rel_error, cfg.delta_norm)
    assert sol.ok and sol.converged
    T_true = expected_T_kf(f_k, f_f, s_kk, s_fk)
    rot, trans, scale = pose_errors(T_true, sol.T, MAP_SCALE * s_kk * float(np.median(f_k.depth)))
    assert rot < 1e-3 and trans < 1e-3 and scale < 1e-3, (rot, trans, scale)


def _track(calib: bool, noise: SimulatedNoise, overrides=()):
    cfg = load_config(calib=calib, overrides=overrides)
    prior = SimulatedPrior("cpu", seed=0, noise=noise)
    f_k, f_f = frame(KF), frame(F)
    X_kk, C_kk = prior.mono(f_k)
    kf = Keyframe(0, f_k, T_WK.copy(), CanonicalPointmap.first(MAP_SCALE * X_kk, C_kk))
    tracker = FrameTracker(prior, cfg.tracking, cfg.matching, ResidualModel(cfg.use_calib))
    res = tracker.track(f_f, kf, T_WK)
    s_kk = pair_scale(X_kk, f_k.depth)
    s_fk = pair_scale(prior.pair(f_f, f_k).X_ii, f_f.depth)
    T_true = expected_T_kf(f_k, f_f, s_kk, s_fk)
    return res, kf, T_true, MAP_SCALE * s_kk * float(np.median(f_k.depth))


@pytest.mark.parametrize("calib", MODES)
def test_frame_tracker_recovers_known_sim3(calib):
    """The whole tracking step (pair, projective matching, IRLS) with exact depths: only the
    per-pair scale error is on, and the integer-pixel matches are the remaining error."""
    res, kf, T_true, scene_scale = _track(calib, SimulatedNoise(depth_noise=0.0, outlier_frac=0.0, desc_noise=0.0))
    assert res.ok and res.reason == ""
    rot, trans, scale = pose_errors(T_true, res.T_kf, scene_scale)
    assert rot < 1e-3 and trans < 1e-3 and scale < 1e-3, (rot, trans, scale)
    np.testing.assert_allclose(res.T_wf, T_WK @ res.T_kf, atol=1e-12)
    assert kf.pointmap.N == 2, "the tracked frame is fused into the keyframe"
    assert 0.5 < res.match_frac < 0.9 and not res.new_keyframe


@pytest.mark.parametrize("calib", MODES)
def test_frame_tracker_with_the_default_noise_model(calib):
    """With depth noise and 2 % gross outliers the pose stays within half a pixel's angle
    (1 / (2 f) = 4.2e-3 rad at 160x120); measured about 1.3e-3 to 1.7e-3 (Huber at sigma_ray 0.003
    is nearly L1 at this resolution, so the outliers bias the estimate slightly)."""
    res, _, T_true, scene_scale = _track(calib, SimulatedNoise())
    assert res.ok
    half_pixel = 0.5 / frame(KF).camera.fx
    rot, trans, scale = pose_errors(T_true, res.T_kf, scene_scale)
    assert rot < half_pixel and trans < half_pixel and scale < half_pixel, (rot, trans, scale)


@pytest.mark.parametrize("calib", MODES)
def test_irls_and_robust_stopping_costs_give_the_same_pose(calib):
    """MASt3R-SLAM stops on the IRLS cost 1/2 sum w r^2 (``stop_cost: irls``, the default); the true
    Huber cost (``robust``) stops within a thousandth of a pixel's angle of the same pose."""
    res = {c: _track(calib, SimulatedNoise(), (f"tracking.stop_cost={c}",)) for c in ("irls", "robust")}
    (a, _, _, scale), (b, _, _, _) = res["irls"], res["robust"]
    assert a.ok and b.ok
    rot, trans, sc = pose_errors(a.T_kf, b.T_kf, scale)
    bar = 1e-3 / frame(KF).camera.fx
    assert max(rot, trans, sc) < bar, (f"irls vs robust: rot {rot:.2e}, trans {trans:.2e}, scale {sc:.2e}; "
                                       f"iterations {a.iterations} vs {b.iterations}")


def test_unknown_stopping_cost_is_an_error():
    residual = ray_residual_fn(torch.ones(4, 3), torch.ones(4, 3), torch.ones(4), 0.003, 10.0)
    with pytest.raises(ValueError, match="unknown tracking.stop_cost 'l1'"):
        solve_pose(residual, np.eye(4), 1.345, stop_cost="l1")


def test_solve_pose_with_fixed_scale_is_an_se3_solve():
    """``fix_scale`` (metric priors) recovers a rigid pose and never moves the scale, even when the
    two point sets disagree in scale (where the free solve fits that scale)."""
    rng = np.random.default_rng(0)
    X_k = torch.as_tensor(rng.uniform([-1, -1, 1], [1, 1, 3], (500, 3)), dtype=torch.float64)
    T_true = sim3.make(sim3.exp(np.array([0.05, -0.03, 0.02, 0, 0, 0, 0]))[:3, :3], [0.1, -0.05, 0.08])
    X_f = sim3.act(torch.as_tensor(sim3.inverse(T_true)), X_k)
    sqrt_q = torch.ones(len(X_k), dtype=torch.float64)
    exact = ray_residual_fn(X_k, X_f, sqrt_q, 0.003, 0.01)
    sol = solve_pose(exact, np.eye(4), 1.345, dtype=torch.float64, fix_scale=True)
    assert sol.ok and sim3.scale(sol.T) == 1.0
    assert rotation_error(T_true, sol.T) < 1e-6 and np.linalg.norm(sol.T[:3, 3] - T_true[:3, 3]) < 1e-6
    scaled = ray_residual_fn(1.02 * X_k, X_f, sqrt_q, 0.003, 0.01)
    assert sim3.scale(solve_pose(scaled, np.eye(4), 1.345, dtype=torch.float64, fix_scale=True).T) == 1.0
    assert abs(sim3.scale(solve_pose(scaled, np.eye(4), 1.345, dtype=torch.float64).T) - 1.02) < 1e-3



def test_one_round_of_a_self_aligning_prior_ends_where_the_realigned_rounds_do():
    """The rgbd prior aligns the pair itself and tracking's solve is held near that alignment, so a
    second round, which aligns again from the solved pose, converges back to about the same pose
    (``tracking.reassoc_iters: 1``, see configs/base.yaml). The frame's depth carries 1 % noise, so
    that the solve does not land on the prior's own pose and four rounds take more than one."""
    from dataclasses import replace

    from gtsam_mamd.prior.rgbd import RGBDPrior

    cfg = load_config()
    f_k, f_f = frame(KF), frame(2)
    rng = np.random.default_rng(0)
    f_f = replace(f_f, depth=(f_f.depth * (1.0 + 0.01 * rng.standard_normal(f_f.depth.shape))).astype(np.float32))
    G = sim3.relative(f_k.T_wc_gt, f_f.T_wc_gt)
    guess = f_k.T_wc_gt @ G @ sim3.make(sim3.exp(np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0]))[:3, :3],
                                        [0.01, 0.0, 0.0])
    poses, rounds = {}, {}
    for iters in (1, 4):
        prior = RGBDPrior("cpu")
        tracker = FrameTracker(prior, replace(cfg.tracking, reassoc_iters=iters), cfg.matching,
                               ResidualModel.resolve(cfg, prior))
        X, C = prior.mono(f_k)
        res = tracker.track(f_f, Keyframe(0, f_k, f_k.T_wc_gt.copy(), CanonicalPointmap.first(X, C)), guess,
                            fuse=False)
        assert res.ok, res.reason
        rounds[iters] = tracker.timer.calls["prior"]
        assert rotation_error(res.T_kf, G) < np.radians(0.2)  # measured: 0.07 deg, 0.7 mm either way
        assert np.linalg.norm(res.T_kf[:3, 3] - G[:3, 3]) < 0.002
        poses[iters] = res.T_kf
    assert rounds[1] == 1 < rounds[4]
    assert rotation_error(poses[1], poses[4]) < np.radians(0.05)
    assert np.linalg.norm(poses[1][:3, 3] - poses[4][:3, 3]) < 0.0005
