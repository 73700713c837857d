"""What a GTSAM user meets adopting the factors: GTSAM types, the default weight, factors added
without a Python reference, matches that leave the image, and the numpy backend without torch."""

import os
import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest

from factors import (DEFAULT_EFFECTIVE_MATCHES, AnchoredRayFactor, GncOptimizer, PixelDepthFactor, RayFactor,
                     dense_factor_of, sim3)
from tests.factors.problems import make_matches, points_in_front, random_pose, ring_poses
from tests.factors.test_optimizers import FALSE_LOOPS, N_KF, ODOMETRY, TRUE_LOOPS, ray_edge

X1, X2, X3 = gtsam.symbol("x", 1), gtsam.symbol("x", 2), gtsam.symbol("x", 3)
P = np.ones((5, 3))
REPO = Path(__file__).resolve().parents[2]


def values_of(*poses):
    v = gtsam.Values()
    for k, T in zip((X1, X2, X3), poses):
        v.insert(k, sim3.to_gtsam(T))
    return v


# ---- GTSAM types and non-similarity anchors ----------------------------------------------------

def test_sheared_and_non_uniform_anchors_are_refused_by_name():
    shear = np.eye(4)
    shear[0, 1] = 0.2
    with pytest.raises(ValueError, match="T_wi is not a similarity.*shear"):
        AnchoredRayFactor(X2, shear, P, P)
    with pytest.raises(ValueError, match="T_wi is not a similarity"):
        AnchoredRayFactor(X2, np.diag([1.0, 2.0, 1.0, 1.0]), P, P)
    reflect = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="T_wi must be a Sim.*determinant -1"):
        AnchoredRayFactor(X2, reflect, P, P)
    T = random_pose(np.random.default_rng(0))
    f = AnchoredRayFactor(X2, T, P, P)
    np.testing.assert_array_equal(f.T_wi, T)  # a similarity is kept exactly, never projected


def test_gtsam_types_are_accepted_or_refused_by_name():
    rng = np.random.default_rng(1)
    T = random_pose(rng, scale_range=(1.0, 1.0))
    v = gtsam.Values()
    v.insert(X2, sim3.to_gtsam(random_pose(rng)))
    ref = AnchoredRayFactor(X2, T, P * [1, 2, 3], P).error(v)
    for anchor in (sim3.to_gtsam(T), gtsam.Pose3(T)):
        assert AnchoredRayFactor(X2, anchor, P * [1, 2, 3], P).error(v) == pytest.approx(ref, rel=1e-12)
    with pytest.raises(TypeError, match=r"got a gtsam\.Rot3: a rotation alone has no position"):
        AnchoredRayFactor(X2, gtsam.Rot3(), P, P)
    with pytest.raises(ValueError, match=r"position of shape \(3,\) \(a gtsam\.Point3\?\)"):
        AnchoredRayFactor(X2, gtsam.Point3(1, 2, 3), P, P)
    with pytest.raises(TypeError, match=r"T_wi .*got a gtsam\.Pose2"):
        AnchoredRayFactor(X2, gtsam.Pose2(), P, P)
    with pytest.raises(TypeError, match=r"X_i must be an array of shape \(N, 3\), got a gtsam\.Pose3"):
        RayFactor(X1, X2, gtsam.Pose3(), P)
    uv, logz = np.ones((5, 2)), np.zeros(5)
    with pytest.raises(TypeError, match=r"got a gtsam\.Cal3DS2: .*undistort"):
        PixelDepthFactor(X1, X2, P, uv, logz, None, gtsam.Cal3DS2(300, 300, 0, 160, 120, 0.1, 0.01))
    with pytest.raises(TypeError, match=r"got a gtsam\.Cal3Bundler"):
        PixelDepthFactor(X1, X2, P, uv, logz, None, gtsam.Cal3Bundler(300, 0.1, 0.01, 160, 120))
    K = PixelDepthFactor(X1, X2, P, uv, logz, None, gtsam.Cal3_S2(300, 310, 0, 160, 120)).K
    np.testing.assert_array_equal(K, [[300, 0, 160], [0, 310, 120], [0, 0, 1]])


def test_rekey_validates_like_the_constructor():
    f = RayFactor(X1, X2, P, P)
    with pytest.raises(ValueError, match="key_i and key_j must differ, got x1 twice"):
        f.rekey({X2: X1})
    with pytest.raises(ValueError, match="key_i and key_j must differ"):
        f.rekey([X3, X3])
    with pytest.raises(TypeError, match="key_j must be an integer GTSAM key"):
        f.rekey({X2: "x3"})
    assert f.rekey({X2: X3}).keys() == [X1, X3]
    assert AnchoredRayFactor(X2, np.eye(4), P, P).rekey([X1]).keys() == [X1]


# ---- the default weight ------------------------------------------------------------------------

def test_auto_weight_stands_for_the_effective_matches():
    rng = np.random.default_rng(2)
    X_i, X_j, q = make_matches(rng, random_pose(rng), n=400)
    q[:100] = 0
    f = RayFactor(X1, X2, X_i, X_j, q)
    assert f.weight == pytest.approx(DEFAULT_EFFECTIVE_MATCHES / 300)
    assert f"weight={f.weight:g} (auto: {DEFAULT_EFFECTIVE_MATCHES:g} effective matches)" in repr(f)
    assert RayFactor(X1, X2, X_i, X_j, q, effective_matches=60).weight == pytest.approx(0.2)
    assert RayFactor(X1, X2, P, P).weight == 1.0  # never more information than the matches have
    v = values_of(np.eye(4), random_pose(rng))
    assert f.error(v) == pytest.approx(f.weight * RayFactor(X1, X2, X_i, X_j, q, weight=1.0).error(v), rel=1e-12)
    f.weight = 0.5
    assert f.weight == 0.5 and "auto" not in repr(f)
    with pytest.raises(ValueError, match="weight must be a number >= 0 or 'auto', got 'half'"):
        RayFactor(X1, X2, P, P, weight="half")
    with pytest.raises(ValueError, match="effective_matches applies to weight='auto' only"):
        RayFactor(X1, X2, P, P, weight=1.0, effective_matches=10)
    with pytest.raises(ValueError, match="effective_matches must be positive"):
        RayFactor(X1, X2, P, P, effective_matches=0)


# ---- factors added the GTSAM way: graph.add(RayFactor(...)) ------------------------------------

def test_gnc_on_a_graph_that_keeps_no_python_reference():
    rng = np.random.default_rng(7)
    poses = ring_poses(N_KF)
    wrong = np.array([0.2, -0.1, 0.15, 0.4, -0.3, 0.2, 0.0])
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(poses[0]), gtsam.noiseModel.Isotropic.Sigma(7, 1e-6)))
    for i, j in ODOMETRY + TRUE_LOOPS:
        graph.add(ray_edge(rng, poses, i, j))
    for i, j in FALSE_LOOPS:
        graph.add(ray_edge(rng, poses, i, j, wrong=wrong))
    entry = graph.at(3)
    assert type(entry) is gtsam.CustomFactor  # the Python object is gone
    found = dense_factor_of(entry)
    assert isinstance(found, RayFactor) and found.keys() == list(ODOMETRY[2]) and found.n == 600
    assert dense_factor_of(graph.at(0)) is None
    foreign = gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], lambda this, v, H: np.zeros(1))
    assert dense_factor_of(foreign) is None
    init = gtsam.Values()
    for k, T in enumerate(poses):
        init.insert(k, sim3.to_gtsam(sim3.retract(T, rng.normal(size=7) * 0.02) if k else T))
    gnc = GncOptimizer(graph, init, gtsam.GncLMParams())
    gnc.optimize()
    n_true = 1 + len(ODOMETRY) + len(TRUE_LOOPS)
    assert list(gnc.getWeights().round()) == [1] * n_true + [0] * len(FALSE_LOOPS)


# ---- matches that leave the image --------------------------------------------------------------

def test_a_pixel_factor_whose_matches_all_leave_the_image_says_so():
    rng = np.random.default_rng(3)
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    X_j = points_in_front(rng, 200, depth=(2.0, 4.0)) * [0.7, 0.7, 1.0]  # all inside the 320 x 240 image
    uv = X_j[:, :2] / X_j[:, 2:] * 300 + [159.5, 119.5]
    f = PixelDepthFactor(X1, X2, X_j, uv, np.log(X_j[:, 2]), None, K, size=(320, 240))
    assert "matches=200 (200 with q > 0, not evaluated yet)" in repr(f)
    inside = values_of(np.eye(4), np.eye(4))
    f.error(inside)
    assert f.active() == 200 and "(200 active at the last evaluation)" in repr(f)
    away = values_of(np.eye(4), sim3.make(np.eye(3), [50.0, 0, 0]))  # every point 50 m to the side
    lin = f.linearize(away)
    assert f.error(away) == 0.0 and np.all(lin.jacobian()[0] == 0)
    assert f.active() == 0 and f.active(inside) == 200
    assert "0 active at the last evaluation: every match projects behind the camera or outside the image" in repr(f)


# ---- backends ----------------------------------------------------------------------------------

def _system(f, v):
    A, b = f.linearize(v).jacobian()
    return A.T @ A, A.T @ b


@pytest.mark.parametrize("compress", [True, False])
def test_numpy_backend_equals_torch(compress):
    rng = np.random.default_rng(4)
    T_i, T_j = random_pose(rng), random_pose(rng)
    X_i, X_j, q = make_matches(rng, sim3.relative(T_i, T_j), n=300, noise=0.02, outlier_frac=0.2)
    v = values_of(T_i, sim3.retract(T_j, rng.normal(size=7) * 0.01))
    a, b = (RayFactor(X1, X2, X_i, X_j, q, loss="cauchy", compress=compress, backend=be) for be in ("numpy", "torch"))
    assert a.kernel == "numpy" and b.kernel == "torch"
    assert a.error(v) == pytest.approx(b.error(v), rel=1e-12)
    for x, y in zip(_system(a, v), _system(b, v)):
        np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-10 * np.abs(y).max())
    np.testing.assert_allclose(a.residuals(v), b.residuals(v), rtol=1e-12, atol=1e-12)


def run_python(code: str, cwd: Path) -> str:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["OMP_NUM_THREADS"] = "1"
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_without_torch_and_numba_the_numpy_kernels_do_everything(tmp_path):
    """torch and numba made unimportable: the factors, LM, GNC and iSAM2 run on numpy; torch-only
    calls name the extra to install."""
    out = run_python((
        "import sys\n"
        "sys.modules['torch'] = None\n"
        "sys.modules['numba'] = None\n"
        "import gtsam, numpy as np, pytest, factors\n"
        "from factors import RayFactor, PixelDepthFactor, GncOptimizer, isam2_params, sim3\n"
        "X = np.random.default_rng(0).uniform(1, 2, (50, 3))\n"
        "g = gtsam.NonlinearFactorGraph()\n"
        "g.add(gtsam.PriorFactorSimilarity3(1, gtsam.Similarity3(), gtsam.noiseModel.Isotropic.Sigma(7, 1e-3)))\n"
        "g.add(RayFactor(1, 2, X, X))\n"
        "g.add(PixelDepthFactor(1, 2, X, X[:, :2] / X[:, 2:] * 100 + 50, np.log(X[:, 2]), None, np.eye(3) * 100 "
        "+ np.diag([0, 0, -99]) + [[0, 0, 50], [0, 0, 50], [0, 0, 0]], size=(100, 100)))\n"
        "v = gtsam.Values()\n"
        "v.insert(1, gtsam.Similarity3())\n"
        "v.insert(2, sim3.to_gtsam(sim3.exp(np.full(7, 0.01))))\n"
        "r = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()\n"
        "GncOptimizer(g, v).optimize()\n"
        "isam = gtsam.ISAM2(isam2_params())\n"
        "isam.update(g, v)\n"
        "assert not factors.fast.AVAILABLE and factors.dense_factor_of(g.at(1)).kernel == 'numpy'\n"
        "with pytest.raises(ImportError, match=r'needs torch, which is not installed: .*dense-factors\\[torch\\]'):\n"
        "    RayFactor(1, 2, X, X, backend='torch')\n"
        "with pytest.raises(ValueError, match=r'needs numba.*gtsam-dense-factors\\[fast\\]'):\n"
        "    RayFactor(1, 2, X, X, backend='fast')\n"
        "print(round(g.error(r), 9), 'torch' in sys.modules and sys.modules['torch'] is not None)\n"), tmp_path)
    assert out.split() == ["0.0", "False"]


def test_import_factors_imports_neither_torch_nor_the_slam(tmp_path):
    out = run_python("import sys, factors\nprint(sorted(m for m in ('torch', 'gtsam_mamd', 'cv2', 'open3d') "
                     "if m in sys.modules))", tmp_path)
    assert out.strip() == "[]"
