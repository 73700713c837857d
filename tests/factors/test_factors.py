"""RayFactor / PixelDepthFactor in GTSAM graphs: costs, Jacobians, compression and recovery."""

import gtsam
import numpy as np
import pytest
import torch

from factors import AnchoredPixelDepthFactor, AnchoredRayFactor, PixelDepthFactor, RayFactor, sim3
from factors.robust import rho
from tests.factors.problems import make_matches, points_in_front, random_pose

K1, K2 = 1, 2


def values_of(*poses):
    v = gtsam.Values()
    for k, T in enumerate(poses, start=1):
        v.insert(k, sim3.to_gtsam(T))
    return v


def perturb(T, rng, sigma=0.05):
    return sim3.retract(T, rng.normal(size=7) * sigma)


def pose_error(T_est, T_true):
    """Norm of the Logmap of T_true^-1 T_est (GTSAM tangent)."""
    return float(np.linalg.norm(sim3.log(sim3.inverse(T_true) @ T_est)))


@pytest.mark.parametrize("loss", ["huber", "cauchy", "l2"])
@pytest.mark.parametrize("compress", [True, False])
def test_error_equals_summed_robust_cost(rng, loss, compress):
    T_i, T_j = random_pose(rng), random_pose(rng)
    X_i, X_j, q = make_matches(rng, sim3.relative(T_i, T_j), n=300, noise=0.02, outlier_frac=0.2)
    f = RayFactor(K1, K2, X_i, X_j, q, loss=loss, compress=compress, weight=1.0)
    v = values_of(T_i, T_j)
    e, _, s = f.residual(torch.tensor(sim3.relative(T_i, T_j)), False)
    expected = float(rho(s * e, 1.345, loss).sum())
    assert f.error(v) == pytest.approx(expected, rel=1e-10)
    assert f.cost(v) == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("seed", range(4))
def test_factor_jacobians_match_values_retract(seed):
    rng = np.random.default_rng(seed)
    T_i, T_j = random_pose(rng), random_pose(rng)
    X_i, X_j, q = make_matches(rng, sim3.relative(T_i, T_j), n=40, noise=0.05)
    f = RayFactor(K1, K2, X_i, X_j, q, loss="l2", compress=False, weight=1.0)
    v = values_of(T_i, T_j)
    lin = f.linearize(v)
    A = lin.jacobian()[0]
    eps = 1e-6
    num = np.zeros_like(A)
    for col in range(14):
        d = gtsam.VectorValues()
        dk = np.zeros(14)
        dk[col] = eps
        d.insert(K1, dk[:7])
        d.insert(K2, dk[7:])
        wp = f.whitened(v.retract(d)).reshape(-1).numpy()
        d2 = gtsam.VectorValues()
        d2.insert(K1, -dk[:7])
        d2.insert(K2, -dk[7:])
        wm = f.whitened(v.retract(d2)).reshape(-1).numpy()
        num[:, col] = (wp - wm) / (2 * eps)
    np.testing.assert_allclose(A, num, rtol=1e-5, atol=1e-6 * np.abs(num).max())


def test_compressed_linear_model_equals_dense(rng):
    T_i, T_j = random_pose(rng), random_pose(rng)
    X_i, X_j, q = make_matches(rng, sim3.relative(T_i, T_j), n=500, noise=0.02, outlier_frac=0.1)
    v = values_of(perturb(T_i, rng), perturb(T_j, rng))
    lin_c = RayFactor(K1, K2, X_i, X_j, q).linearize(v)
    lin_d = RayFactor(K1, K2, X_i, X_j, q, compress=False).linearize(v)
    assert lin_c.jacobian()[0].shape == (8, 14)
    assert lin_d.jacobian()[0].shape == (4 * 500, 14)
    Ac, bc = lin_c.jacobian()
    Ad, bd = lin_d.jacobian()
    np.testing.assert_allclose(Ac.T @ Ac, Ad.T @ Ad, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(Ac.T @ bc, Ad.T @ bd, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(bc @ bc, bd @ bd, rtol=1e-10)


def _two_pose_graph(T_i, factor):
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.NonlinearEqualitySimilarity3(K1, sim3.to_gtsam(T_i)))
    g.add(factor)
    return g


def _solve(g, v, method):
    if method == "lm":
        return gtsam.LevenbergMarquardtOptimizer(g, v, gtsam.LevenbergMarquardtParams()).optimize()
    if method == "gn":
        p = gtsam.GaussNewtonParams()
        p.setMaxIterations(30)
        return gtsam.GaussNewtonOptimizer(g, v, p).optimize()
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-6)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    isam.update(g, v)
    for _ in range(10):
        isam.update()
    return isam.calculateEstimate()


@pytest.mark.parametrize("method", ["lm", "gn", "isam2"])
def test_recovers_relative_sim3_without_outliers(rng, method):
    T_i = random_pose(rng)
    T_ij = random_pose(rng, scale_range=(0.5, 2.0), trans=0.3)
    T_j = T_i @ T_ij
    X_i, X_j, q = make_matches(rng, T_ij, n=3000, noise=1e-3)
    g = _two_pose_graph(T_i, RayFactor(K1, K2, X_i, X_j, q))
    est = _solve(g, values_of(T_i, perturb(T_j, rng, 0.05)), method)
    T_est = sim3.from_gtsam(est.atSimilarity3(K2))
    assert pose_error(T_est, T_j) < 1e-3


@pytest.mark.parametrize("method", ["lm", "gn", "isam2"])
def test_huber_with_30_percent_outliers(rng, method):
    T_i = np.eye(4)
    T_ij = random_pose(rng, scale_range=(0.5, 2.0), trans=0.3)
    X_i, X_j, q = make_matches(rng, T_ij, n=10000, noise=1e-3, outlier_frac=0.3)
    g = _two_pose_graph(T_i, RayFactor(K1, K2, X_i, X_j, q))
    est = _solve(g, values_of(T_i, perturb(T_ij, rng, 0.03)), method)
    S_est, S_true = est.atSimilarity3(K2), sim3.to_gtsam(T_ij)
    rot_err = np.linalg.norm(gtsam.Rot3.Logmap(S_true.rotation().between(S_est.rotation())))
    # Rays see GTSAM's translation t_g (before scaling): it is the ray-observable part.
    t_err = np.linalg.norm(S_est.translation() - S_true.translation()) / np.linalg.norm(S_true.translation())
    scale_err = abs(S_est.scale() / S_true.scale() - 1)
    print(f"{method}: rotation {rot_err:.2e} rad, translation {t_err:.2e}, scale {scale_err:.2e}")
    assert rot_err < 1e-3
    assert t_err < 1e-2
    # Only the weak distance row (sigma_dist = 10) sees the scale, and the wrong matches' distance rows
    # stay in Huber's quadratic zone (|s e| < k), so they bias the scale: measured 2.6 % here.
    assert scale_err < 5e-2


def test_cauchy_removes_the_huber_bias_of_gross_outliers(rng):
    T_ij = random_pose(rng, scale_range=(0.5, 2.0), trans=0.3)
    X_i, X_j, q = make_matches(rng, T_ij, n=5000, noise=1e-3, outlier_frac=0.4)
    init = values_of(np.eye(4), perturb(T_ij, rng, 0.01))
    t_err = {}
    for loss in ("huber", "cauchy"):
        g = _two_pose_graph(np.eye(4), RayFactor(K1, K2, X_i, X_j, q, loss=loss))
        S = _solve(g, init, "lm").atSimilarity3(K2)
        t_err[loss] = np.linalg.norm(S.translation() - sim3.to_gtsam(T_ij).translation())
    assert t_err["cauchy"] < 0.1 * t_err["huber"]


def test_ten_keyframe_loop_with_prior(rng):
    n = 10
    poses = []
    for k in range(n):
        a = 2 * np.pi * k / n
        R = gtsam.Rot3.Ypr(-a, 0.0, 0.0).matrix()
        poses.append(sim3.make(R, [np.cos(a) * 2, np.sin(a) * 2, 0.0], 1.0))
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(poses[0]), gtsam.noiseModel.Isotropic.Sigma(7, 1e-6)))
    for k in range(n):
        i, j = k, (k + 1) % n
        X_i, X_j, q = make_matches(rng, sim3.relative(poses[i], poses[j]), n=1500, noise=1e-3, outlier_frac=0.05)
        g.add(RayFactor(i, j, X_i, X_j, q))
    v = gtsam.Values()
    for k, T in enumerate(poses):
        v.insert(k, sim3.to_gtsam(T if k == 0 else perturb(T, rng, 0.02)))
    est = gtsam.LevenbergMarquardtOptimizer(g, v, gtsam.LevenbergMarquardtParams()).optimize()
    assert g.error(est) < g.error(v)
    for k in range(n):
        S, S_true = est.atSimilarity3(k), sim3.to_gtsam(poses[k])
        assert np.linalg.norm(gtsam.Rot3.Logmap(S_true.rotation().between(S.rotation()))) < 1e-3
        assert np.linalg.norm(sim3.from_gtsam(S)[:3, 3] - poses[k][:3, 3]) < 0.02
        assert abs(S.scale() - 1) < 0.02


def test_anchored_ray_factor_equals_two_key_with_fixed_anchor(rng):
    T_i = random_pose(rng)
    T_ij = random_pose(rng, scale_range=(0.5, 2.0), trans=0.3)
    X_i, X_j, q = make_matches(rng, T_ij, n=2000, noise=1e-3, outlier_frac=0.1)
    T0 = perturb(T_i @ T_ij, rng, 0.03)
    g = gtsam.NonlinearFactorGraph()
    g.add(AnchoredRayFactor(K2, T_i, X_i, X_j, q))
    v = gtsam.Values()
    v.insert(K2, sim3.to_gtsam(T0))
    anchored = _solve(g, v, "lm")
    two_key = _solve(_two_pose_graph(T_i, RayFactor(K1, K2, X_i, X_j, q)), values_of(T_i, T0), "lm")
    assert g.error(v) == pytest.approx(RayFactor(K1, K2, X_i, X_j, q).error(values_of(T_i, T0)), rel=1e-12)
    assert pose_error(sim3.from_gtsam(anchored.atSimilarity3(K2)),
                      sim3.from_gtsam(two_key.atSimilarity3(K2))) < 1e-8


def _pixel_problem(rng, T_ij, n=3000, outlier_frac=0.0):
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    X_j = points_in_front(rng, n, depth=(1.0, 4.0))
    P = sim3.act(T_ij, X_j)
    uv = P[:, :2] / P[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    uv = uv + rng.normal(size=uv.shape) * 0.3
    logz = np.log(P[:, 2]) + rng.normal(size=n) * 1e-3
    n_out = int(outlier_frac * n)
    uv[:n_out] = rng.uniform(0, 320, (n_out, 2))
    return X_j, uv, logz, rng.uniform(1.5, 3.0, n), K


@pytest.mark.parametrize("method", ["lm", "gn", "isam2"])
def test_pixel_depth_factor_recovers_sim3(rng, method):
    T_ij = sim3.make(gtsam.Rot3.Ypr(0.05, -0.03, 0.02).matrix(), [0.1, -0.05, 0.08], 1.3)
    X_j, uv, logz, q, K = _pixel_problem(rng, T_ij)
    g = _two_pose_graph(np.eye(4), PixelDepthFactor(K1, K2, X_j, uv, logz, q, K, size=(320, 240)))
    est = _solve(g, values_of(np.eye(4), perturb(T_ij, rng, 0.01)), method)
    assert pose_error(sim3.from_gtsam(est.atSimilarity3(K2)), T_ij) < 1e-3


def test_pixel_depth_factor_with_outliers_keeps_rotation(rng):
    T_ij = sim3.make(gtsam.Rot3.Ypr(0.05, -0.03, 0.02).matrix(), [0.1, -0.05, 0.08], 1.3)
    X_j, uv, logz, q, K = _pixel_problem(rng, T_ij, n=10000, outlier_frac=0.2)
    g = _two_pose_graph(np.eye(4), PixelDepthFactor(K1, K2, X_j, uv, logz, q, K, size=(320, 240)))
    est = _solve(g, values_of(np.eye(4), perturb(T_ij, rng, 0.01)), "lm")
    err = sim3.log(sim3.inverse(T_ij) @ sim3.from_gtsam(est.atSimilarity3(K2)))
    # Uniform outlier pixels bias Huber's translation along z by about 0.25 %, not the rotation.
    assert np.linalg.norm(err[:3]) < 1e-3
    assert np.linalg.norm(err[3:]) < 1e-2


def test_pixel_depth_compressed_equals_dense_and_anchor(rng):
    T_ij = sim3.make(gtsam.Rot3.Ypr(0.05, -0.03, 0.02).matrix(), [0.1, -0.05, 0.08], 1.3)
    X_j, uv, logz, q, K = _pixel_problem(rng, T_ij, n=800, outlier_frac=0.1)
    v = values_of(np.eye(4), perturb(T_ij, rng, 0.01))
    fc = PixelDepthFactor(K1, K2, X_j, uv, logz, q, K, size=(320, 240))
    fd = PixelDepthFactor(K1, K2, X_j, uv, logz, q, K, size=(320, 240), compress=False)
    assert fc.error(v) == pytest.approx(fd.error(v), rel=1e-10)
    Ac, bc = fc.linearize(v).jacobian()
    Ad, bd = fd.linearize(v).jacobian()
    np.testing.assert_allclose(Ac.T @ Ac, Ad.T @ Ad, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(Ac.T @ bc, Ad.T @ bd, rtol=1e-8, atol=1e-6)
    fa = AnchoredPixelDepthFactor(K2, np.eye(4), X_j, uv, logz, q, K, size=(320, 240))
    assert fa.error(v) == pytest.approx(fc.error(v), rel=1e-10)


def test_compressed_and_dense_reach_the_same_optimum(rng):
    T_ij = random_pose(rng, scale_range=(0.5, 2.0), trans=0.3)
    X_i, X_j, q = make_matches(rng, T_ij, n=1000, noise=1e-3, outlier_frac=0.1)
    init = values_of(np.eye(4), perturb(T_ij, rng, 0.03))
    out = []
    for compress in (True, False):
        g = _two_pose_graph(np.eye(4), RayFactor(K1, K2, X_i, X_j, q, compress=compress))
        est = _solve(g, init, "lm")
        out.append((sim3.from_gtsam(est.atSimilarity3(K2)), g.error(est)))
    assert pose_error(out[0][0], out[1][0]) < 1e-9
    assert out[0][1] == pytest.approx(out[1][1], rel=1e-9)


def test_excluded_matches_may_hold_non_finite_points():
    f = RayFactor(K1, K2, np.array([[np.nan, 0, 1.0], [0, 0, 1.0]]), np.array([[0, 0, 1.0], [0, 0, 1.0]]),
                  np.array([0.0, 0.0]))
    assert float(np.abs(f.sqrt_info).sum()) == 0.0
    assert f.error(values_of(np.eye(4), np.eye(4))) == 0.0


def test_per_match_depth_sigmas_whiten_the_last_row(rng):
    """A depth sensor's sigma grows with range: given per match, it whitens the distance (log-depth)
    row of that match alone, the other rows keep their scalar sigma, and the cost follows."""
    T = sim3.make(gtsam.Rot3.Ypr(0.05, 0.02, 0.0).matrix(), [0.1, 0.0, 0.05])
    X_i, X_j, q = make_matches(rng, T, n=50, noise=1e-2)
    sig = rng.uniform(0.001, 0.02, 50)
    f = RayFactor(K1, K2, X_i, X_j, q, 0.003, sig)
    np.testing.assert_allclose(f.sqrt_info[:, :3], np.repeat(np.sqrt(q)[:, None] / 0.003, 3, axis=1))
    np.testing.assert_allclose(f.sqrt_info[:, 3], np.sqrt(q) / sig)
    v = values_of(np.eye(4), T)
    P = sim3.act(T, X_j)
    dist = np.linalg.norm(P, axis=1) - np.linalg.norm(X_i, axis=1)
    np.testing.assert_allclose(np.asarray(f.whitened(v))[:, 3], np.sqrt(q) * dist / sig, rtol=1e-9, atol=1e-12)
    assert f"dist={np.median(sig):g}" in str(f._describe(gtsam.DefaultKeyFormatter))
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    uv = (X_i[:, :2] / X_i[:, 2:]) * 300.0 + [160, 120]
    p = PixelDepthFactor(K1, K2, X_j, uv, np.log(X_i[:, 2]), q, K, 1.0, sig, size=(320, 240))
    np.testing.assert_allclose(p.sqrt_info[:, 2], np.sqrt(q) / sig)
    with pytest.raises(ValueError, match="sigma_dist has 3 per-match values for 50 matches"):
        RayFactor(K1, K2, X_i, X_j, q, 0.003, sig[:3])
    with pytest.raises(ValueError, match="sigma_depth must be positive"):
        PixelDepthFactor(K1, K2, X_j, uv, np.log(X_i[:, 2]), q, K, 1.0, -sig, size=(320, 240))
