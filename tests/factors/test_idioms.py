"""The dense factors as GTSAM objects: memory, strict inputs, GTSAM types, printing and copying."""

import copy
import gc
import pickle
import tracemalloc
import weakref

import gtsam
import numpy as np
import pytest
import torch

from factors import AnchoredPixelDepthFactor, AnchoredRayFactor, PixelDepthFactor, RayFactor, fast, sim3
from tests.factors.problems import make_matches, points_in_front, random_pose

M = gtsam.noiseModel.mEstimator
X1, X2 = gtsam.symbol("x", 1), gtsam.symbol("x", 2)


def values_of(T_i, T_j, keys=(X1, X2)):
    v = gtsam.Values()
    v.insert(keys[0], sim3.to_gtsam(T_i))
    v.insert(keys[1], sim3.to_gtsam(T_j))
    return v


@pytest.fixture
def problem(rng):
    T_i, T_j = random_pose(rng), random_pose(rng)
    X_i, X_j, q = make_matches(rng, sim3.relative(T_i, T_j), n=400, noise=0.02, outlier_frac=0.2)
    return T_i, T_j, X_i, X_j, q


def pixel_problem(rng, n=500):
    T_ij = sim3.make(gtsam.Rot3.Ypr(0.05, -0.03, 0.02).matrix(), [0.1, -0.05, 0.08], 1.3)
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    X_j = points_in_front(rng, n, depth=(1.0, 4.0))
    P = sim3.act(T_ij, X_j)
    uv = P[:, :2] / P[:, 2:] * 300.0 + [159.5, 119.5] + rng.normal(size=(n, 2)) * 0.5
    uv[: n // 10] = rng.uniform(0, 320, (n // 10, 2))
    return T_ij, X_j, uv, np.log(P[:, 2]), rng.uniform(1.5, 3.0, n), K


# ---- memory ------------------------------------------------------------------------------------

def test_fifty_dropped_graphs_free_their_factors(rng):
    n = 50_000
    T_ij = random_pose(rng, scale_range=(0.5, 2.0), trans=0.3)
    X_i, X_j, q = make_matches(rng, T_ij, n=n)
    _, Xp, uv, logz, qp, K = pixel_problem(rng, n=20_000)
    v = values_of(np.eye(4), T_ij)

    def build_and_drop():
        g = gtsam.NonlinearFactorGraph()
        fs = [RayFactor(X1, X2, X_i, X_j, q), PixelDepthFactor(X1, X2, Xp, uv, logz, qp, K, size=(320, 240))]
        for f in fs:
            g.add(f)
        g.linearize(v)
        return [weakref.ref(f.model) for f in fs]

    build_and_drop()  # warm-up: caches, compiled kernels
    gc.collect()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        n_obj = len(gc.get_objects())
        refs = []
        for _ in range(50):
            refs += build_and_drop()
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - base
        obj_grown = len(gc.get_objects()) - n_obj
    finally:
        tracemalloc.stop()
    alive = sum(r() is not None for r in refs)
    one_graph = X_i.nbytes * 4 + Xp.nbytes * 4
    assert alive == 0, f"{alive} of {len(refs)} factor models still alive"
    assert grown < 0.5 * one_graph, f"traced memory grew by {grown / 1e6:.1f} MB (one graph holds {one_graph / 1e6:.1f})"
    assert obj_grown < 200, f"{obj_grown} more live objects after 50 graphs"


# ---- strict inputs -----------------------------------------------------------------------------

def test_inputs_are_checked_by_name():
    P = np.ones((5, 3))
    with pytest.raises(ValueError, match=r"X_i must have shape \(N, 3\).*transposed"):
        RayFactor(X1, X2, P.T, P)
    with pytest.raises(TypeError, match="X_j must hold real numbers"):
        RayFactor(X1, X2, P, P.astype(str))
    with pytest.raises(TypeError, match="X_j must be a real float tensor"):
        RayFactor(X1, X2, P, torch.ones(5, 3, dtype=torch.bool))
    bad = P.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="X_j has 1 non-finite rows.*row 2"):
        RayFactor(X1, X2, P, bad)
    with pytest.raises(TypeError, match="key_i must be an integer GTSAM key"):
        RayFactor(1.0, X2, P, P)
    with pytest.raises(ValueError, match="key_i and key_j must differ"):
        RayFactor(X1, X1, P, P)
    with pytest.raises(ValueError, match="q must be >= 0"):
        RayFactor(X1, X2, P, P, -np.ones(5))
    with pytest.raises(ValueError, match="q has 4 values for 5 matches"):
        RayFactor(X1, X2, P, P, np.ones(4))
    with pytest.raises(ValueError, match="sigma_ray must be positive"):
        RayFactor(X1, X2, P, P, None, 0.0)
    with pytest.raises(ValueError, match="noise has dimension 3"):
        RayFactor(X1, X2, P, P, noise=gtsam.noiseModel.Isotropic.Sigma(3, 0.1))
    with pytest.raises(ValueError, match="unknown robust loss"):
        RayFactor(X1, X2, P, P, loss="bisquare")
    with pytest.raises(ValueError, match="mEstimator Fair is not supported"):
        RayFactor(X1, X2, P, P, loss=M.Fair.Create(1.0))
    with pytest.raises(ValueError, match="T_wi must be a finite Sim"):
        AnchoredRayFactor(X2, -np.eye(4), P, P)
    with pytest.raises(ValueError, match="K must have zero skew"):
        PixelDepthFactor(X1, X2, P, np.ones((5, 2)), np.zeros(5), None, gtsam.Cal3_S2(300, 300, 1.0, 160, 120))
    with pytest.raises(ValueError, match="weight must be non-negative"):
        RayFactor(X1, X2, P, P, weight=-1.0)


def test_equals_compares_data_and_parameters(problem):
    _, _, X_i, X_j, q = problem
    f = RayFactor(X1, X2, X_i, X_j, q)
    assert f.equals(RayFactor(X1, X2, X_i.copy(), X_j.copy(), q.copy()), 1e-12)
    moved = X_j.copy()
    moved[7, 0] += 1e-3
    assert not f.equals(RayFactor(X1, X2, X_i, moved, q), 1e-9)
    assert not f.equals(RayFactor(X1, X2, X_i, X_j, q * 2), 1e-9)
    assert not f.equals(RayFactor(X1, X2, X_i, X_j, q, 0.004), 1e-9)
    assert not f.equals(RayFactor(X1, X2, X_i, X_j, q, loss="cauchy"), 1e-9)
    assert not f.equals(RayFactor(X2, X1, X_i, X_j, q), 1e-9)


# ---- GTSAM types -------------------------------------------------------------------------------

def test_noise_models_and_mestimators_match_numbers(problem):
    T_i, T_j, X_i, X_j, q = problem
    v = values_of(T_i, T_j)
    ref = RayFactor(X1, X2, X_i, X_j, q, 0.003, 10.0, 1.345)
    diag = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.003, 0.003, 0.003, 10.0]))
    assert RayFactor(X1, X2, X_i, X_j, q, diag).error(v) == pytest.approx(ref.error(v), rel=1e-12)
    assert RayFactor(X1, X2, X_i, X_j, q, noise=diag, loss=M.Huber.Create(1.345)).error(v) == pytest.approx(
        ref.error(v), rel=1e-12)
    robust = gtsam.noiseModel.Robust.Create(M.Huber.Create(1.345), diag)
    assert RayFactor(X1, X2, X_i, X_j, q, robust).equals(ref, 1e-12)
    iso = gtsam.noiseModel.Isotropic.Sigma(4, 0.01)
    assert RayFactor(X1, X2, X_i, X_j, q, iso).error(v) == pytest.approx(
        RayFactor(X1, X2, X_i, X_j, q, 0.01, 0.01).error(v), rel=1e-12)


@pytest.mark.parametrize("m", [M.Huber.Create(1.345), M.Cauchy.Create(0.5), M.Tukey.Create(4.6851),
                               M.GemanMcClure.Create(2.0)], ids=lambda m: type(m).__name__)
def test_mestimator_cost_equals_gtsam_loss_per_component(problem, m):
    T_i, T_j, X_i, X_j, q = problem
    v = values_of(T_i, T_j)
    f = RayFactor(X1, X2, X_i, X_j, q, loss=m, weight=1.0)
    expected = sum(m.loss(float(x)) for x in f.residuals(v).ravel())
    assert f.error(v) == pytest.approx(expected, rel=1e-9)
    f_torch = RayFactor(X1, X2, X_i, X_j, q, loss=m, weight=1.0, backend="torch")
    assert f_torch.error(v) == pytest.approx(expected, rel=1e-9)


def test_anchors_intrinsics_and_default_q(rng, problem):
    T_i, T_j, X_i, X_j, _ = problem
    v = gtsam.Values()
    v.insert(X2, sim3.to_gtsam(T_j))
    ref = AnchoredRayFactor(X2, T_i, X_i, X_j, np.ones(len(X_i)))
    assert AnchoredRayFactor(X2, sim3.to_gtsam(T_i), X_i, X_j).error(v) == pytest.approx(ref.error(v), rel=1e-10)
    assert AnchoredRayFactor(X2, T_i, X_i, X_j, 1.0).equals(ref, 1e-12)
    R, t, _ = sim3.decompose(T_i)
    rigid = sim3.make(R, t)
    assert AnchoredRayFactor(X2, gtsam.Pose3(rigid), X_i, X_j).error(v) == pytest.approx(
        AnchoredRayFactor(X2, rigid, X_i, X_j).error(v), rel=1e-10)
    T_ij, Xp, uv, logz, qp, K = pixel_problem(rng)
    vp = gtsam.Values()
    vp.insert(X2, sim3.to_gtsam(T_ij))
    cal = gtsam.Cal3_S2(300.0, 300.0, 0.0, 159.5, 119.5)
    a = AnchoredPixelDepthFactor(X2, gtsam.Similarity3(), Xp, uv, logz, qp, cal, size=(320, 240))
    b = AnchoredPixelDepthFactor(X2, np.eye(4), Xp, uv, logz, qp, K, size=(320, 240))
    assert a.equals(b, 1e-12) and a.error(vp) == pytest.approx(b.error(vp), rel=1e-12)


# ---- printing, residuals -----------------------------------------------------------------------

def test_repr_and_print_show_keys_rays_sigmas_and_loss(problem, capsys):
    _, _, X_i, X_j, q = problem
    q = q.copy()
    q[:10] = 0
    f = RayFactor(X1, X2, X_i, X_j, q, loss=M.Cauchy.Create(2.0))
    text = repr(f)
    for part in ("RayFactor", "x1, x2", "matches=400 (390 active)", "ray=0.003", "dist=10", "cauchy(k=2)",
                 "rows=8 compressed"):
        assert part in text, text
    f.print("edge: ")
    assert capsys.readouterr().out.strip() == "edge: " + text


def test_residuals_chi2_and_dim_semantics(problem):
    T_i, T_j, X_i, X_j, q = problem
    v = values_of(T_i, T_j)
    f = RayFactor(X1, X2, X_i, X_j, q, loss="l2", weight=1.0)
    r = f.residuals(v)
    assert r.shape == (400, 4) and r.dtype == np.float64
    chi2, dof = f.chi2(v)
    assert dof == 1600 and chi2 == pytest.approx(float((r ** 2).sum()), rel=1e-12)
    assert f.dim() == 8
    assert f.error(v) == pytest.approx(0.5 * chi2, rel=1e-10)  # l2: error is half the chi-square
    assert RayFactor(X1, X2, X_i, X_j, q, compress=False).dim() == 1600


# ---- copies ------------------------------------------------------------------------------------

def test_pickle_deepcopy_clone_and_rekey(rng, problem):
    T_i, T_j, X_i, X_j, q = problem
    v = values_of(T_i, T_j)
    T_ij, Xp, uv, logz, qp, K = pixel_problem(rng)
    for f in (RayFactor(X1, X2, X_i, X_j, q, weight=0.5),
              AnchoredRayFactor(X2, T_i, X_i, X_j, q),
              PixelDepthFactor(X1, X2, Xp, uv, logz, qp, K, size=(320, 240), loss="tukey", huber=4.0)):
        e = f.error(v)
        for g in (pickle.loads(pickle.dumps(f)), copy.deepcopy(f), f.clone(), copy.copy(f)):
            assert type(g) is type(f) and g.equals(f, 0.0) and g.keys() == f.keys()
            assert g.error(v) == pytest.approx(e, rel=1e-12)
    f = RayFactor(X1, X2, X_i, X_j, q, weight=1.0)
    c = f.clone()
    c.weight = 2.0
    assert f.weight == 1.0 and c.error(v) == pytest.approx(2 * f.error(v), rel=1e-12)
    Y1, Y2 = gtsam.symbol("y", 1), gtsam.symbol("y", 2)
    for g in (f.rekey({X1: Y1, X2: Y2}), f.rekey([Y1, Y2])):
        assert g.keys() == [Y1, Y2]
        assert g.error(values_of(T_i, T_j, (Y1, Y2))) == pytest.approx(f.error(v), rel=1e-12)
    assert f.rekey({X1: Y1}).keys() == [Y1, X2]


# ---- compiled kernels against torch ------------------------------------------------------------

def _normal_equations(f, v):
    A, b = f.linearize(v).jacobian()
    return A.T @ A, A.T @ b, b @ b


@pytest.mark.skipif(not fast.AVAILABLE, reason="numba is not installed (pip install gtsam-mamd[fast])")
@pytest.mark.parametrize("loss", ["huber", "cauchy", "tukey", "geman_mcclure", "l2"])
@pytest.mark.parametrize("n", [300, 6000])
def test_compiled_system_equals_torch(rng, monkeypatch, loss, n):
    monkeypatch.setattr(fast, "MIN_PARALLEL", 5000)  # 6000 matches take the multi-threaded kernel
    T_i, T_j = random_pose(rng), random_pose(rng)
    X_i, X_j, q = make_matches(rng, sim3.relative(T_i, T_j), n=n, noise=0.02, outlier_frac=0.2)
    v = values_of(T_i, sim3.retract(T_j, rng.normal(size=7) * 0.01))
    T_ij, Xp, uv, logz, qp, K = pixel_problem(rng, n)
    vp = values_of(np.eye(4), sim3.retract(T_ij, rng.normal(size=7) * 0.01))
    cases = [(lambda be: RayFactor(X1, X2, X_i, X_j, q, loss=loss, huber=2.0, weight=0.7, backend=be), v),
             (lambda be: AnchoredRayFactor(X2, T_i, X_i, X_j, q, loss=loss, huber=2.0, backend=be), v),
             (lambda be: PixelDepthFactor(X1, X2, Xp, uv, logz, qp, K, size=(320, 240), loss=loss, huber=2.0,
                                          backend=be), vp)]
    for make, vals in cases:
        fast_f, torch_f = make("fast"), make("torch")
        assert fast_f.error(vals) == pytest.approx(torch_f.error(vals), rel=1e-9)
        for a, b in zip(_normal_equations(fast_f, vals), _normal_equations(torch_f, vals)):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())
