"""Numerics of the pose solve that must not depend on the CPU.

The tracker's 7x7 normal equations are accumulated in float64 (a float32 sum's rounding depends on
the vector width of the CPU's kernels, enough to make the ill-conditioned default system
indefinite on one CPU and not another), and a system that is still not positive definite is
solved with Levenberg damping: it is never a tracking loss by itself. A loss is what the data
says: too few matches, or a cost that rises.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import gtsam_mamd.frontend.pose as pose
from factors import sim3
from factors.kernels import normal_equations, ray_dist_residual
from gtsam_mamd.config import load_config
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.pose import gauss_newton_step, ray_residual_fn, solve_pose
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.frontend.tracking import FrameTracker
from gtsam_mamd.prior.simulated import SimulatedPrior
from tests.frontend.synth_frames import frame, rotation_error


def _indefinite(normal_eqs):
    """``normal_equations`` whose Hessian is pushed just below positive definiteness: the
    smallest eigenvalue of ``G[:7, :7]`` becomes ``-1e-3`` of itself, the kind of indefiniteness a
    float32 sum produced on some CPUs."""
    def patched(*args, **kwargs):
        G, cost = normal_eqs(*args, **kwargs)
        H = G[:7, :7]
        lam_min = torch.linalg.eigvalsh(H)[0]
        G = G.clone()
        G[:7, :7] = H - (1.001 * lam_min) * torch.eye(7, dtype=G.dtype)
        return G, cost
    return patched


def _random_problem(n: int = 2000, seed: int = 0):
    rng = np.random.default_rng(seed)
    X_k = torch.as_tensor(rng.uniform([-1, -1, 1], [1, 1, 3], (n, 3)), dtype=torch.float32)
    T_true = sim3.exp(np.array([0.04, -0.02, 0.03, 0.05, -0.02, 0.03, 0.02]))
    X_f = sim3.act(torch.as_tensor(sim3.inverse(T_true), dtype=torch.float32), X_k)
    return X_k, X_f, T_true


def test_normal_equations_accumulate_in_float64():
    """float32 residuals give a float64 Gram equal to the float64 sum of the same float32 rows."""
    X_k, X_f, _ = _random_problem()
    T = torch.as_tensor(sim3.exp(np.full(7, 0.01)), dtype=torch.float32)
    e, J = ray_dist_residual(X_k, X_f, T)
    s = torch.tensor([1 / 0.003] * 3 + [1 / 10.0]).expand_as(e).contiguous()
    G, cost = normal_equations(e, J, s, 1.345)
    assert G.dtype == torch.float64 and cost.dtype == torch.float64
    b = (s * e).double().numpy().reshape(-1)
    A = np.concatenate([(s.double()[..., None] * J.double()).numpy().reshape(-1, 7), b[:, None]], axis=1)
    w = np.where(np.abs(b) <= 1.345, 1.0, 1.345 / np.abs(b))
    G_ref = A.T @ (A * w[:, None])
    rel = np.abs(G.numpy() - G_ref).max() / np.abs(G_ref).max()
    assert rel < 1e-12, f"float64 Gram differs from the numpy reference by {rel:.2e} (relative)"


def test_gauss_newton_step_is_undamped_when_positive_definite():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(50, 8))
    G = A.T @ A
    xi = gauss_newton_step(G, 7)
    np.testing.assert_allclose(xi, -np.linalg.solve(G[:7, :7], G[:7, 7]), rtol=1e-10)


def test_gauss_newton_step_damps_an_indefinite_system():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(50, 8))
    G = A.T @ A
    G[:7, :7] -= 1.001 * np.linalg.eigvalsh(G[:7, :7])[0] * np.eye(7)
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(G[:7, :7])
    assert gauss_newton_step(G, 7) is None, "Gauss-Newton needs a positive definite Hessian"
    xi = gauss_newton_step(G, 7, damping=1e-2)
    assert xi is not None and np.all(np.isfinite(xi))
    assert gauss_newton_step(np.zeros((8, 8)), 7, damping=1.0) is None, "no information gives no step"


def test_solve_pose_converges_through_indefinite_systems(monkeypatch):
    """Every iteration's Hessian indefinite: the damped solve still recovers the pose."""
    X_k, X_f, T_true = _random_problem()
    residual = ray_residual_fn(X_k, X_f, torch.ones(len(X_k)), 0.003, 10.0)
    monkeypatch.setattr(pose, "normal_equations", _indefinite(normal_equations))
    sol = solve_pose(residual, np.eye(4), 1.345, max_iters=100)
    assert sol.ok and sol.damped > 0, (sol.ok, sol.reason, sol.damped)
    err_R, err_t = rotation_error(T_true, sol.T), float(np.linalg.norm(sol.T[:3, 3] - T_true[:3, 3]))
    assert err_R < 1e-4 and err_t < 1e-4, f"rotation {err_R:.2e} rad, translation {err_t:.2e} m"


def test_solve_pose_reports_matches_without_information():
    X_k, X_f, _ = _random_problem(100)
    residual = ray_residual_fn(X_k, X_f, torch.zeros(len(X_k)), 0.003, 10.0)
    sol = solve_pose(residual, np.eye(4), 1.345)
    assert not sol.ok and "no pose information" in sol.reason


def _keyframe_and_tracker():
    cfg = load_config()
    prior = SimulatedPrior("cpu", seed=0)
    f_k = frame(0)
    X, C = prior.mono(f_k)
    kf = Keyframe(0, f_k, np.eye(4), CanonicalPointmap.first(X, C))
    return kf, FrameTracker(prior, cfg.tracking, cfg.matching, ResidualModel(cfg.use_calib))


def test_tracker_keeps_tracking_with_an_indefinite_system(monkeypatch):
    """A forced indefinite G is not a loss: the frame is tracked, with the damping recorded."""
    monkeypatch.setattr(pose, "normal_equations", _indefinite(normal_equations))
    kf, tracker = _keyframe_and_tracker()
    f = frame(3)
    res = tracker.track(f, kf, kf.T_wc)
    assert res.ok, res.reason
    assert res.damped > 0
    err = rotation_error(sim3.relative(kf.frame.T_wc_gt, f.T_wc_gt), res.T_kf)
    assert err < np.radians(0.5), f"rotation error {np.degrees(err):.3f} deg"


def test_tracker_still_loses_a_black_frame(monkeypatch):
    """With the same forced indefiniteness, a black frame is lost for what the data says."""
    monkeypatch.setattr(pose, "normal_equations", _indefinite(normal_equations))
    kf, tracker = _keyframe_and_tracker()
    f = frame(3)
    black = Frame(f.index, f.timestamp, np.zeros_like(f.rgb), f.camera, np.zeros_like(f.depth), f.T_wc_gt,
                  source=f.source)
    res = tracker.track(black, kf, kf.T_wc)
    assert not res.ok and "match fraction" in res.reason, res.reason
