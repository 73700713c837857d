"""GTSAM's optimisers on ray factors: GNC against false loop closures (iSAM2: tests/examples)."""

import gtsam
import numpy as np
import pytest

from factors import GncOptimizer, GncParams, RayFactor, sim3
from tests.factors.problems import make_matches, pose_errors, ring_poses

N_KF = 6
ODOMETRY = [(k, k + 1) for k in range(N_KF - 1)]
TRUE_LOOPS = [(5, 0), (0, 3), (1, 4)]
FALSE_LOOPS = [(0, 2), (2, 5), (1, 3)]


def ray_edge(rng, poses, i, j, n=600, wrong=None):
    """A RayFactor i <- j; with ``wrong`` the matches follow a wrong relative pose (a false loop)."""
    T_ij = sim3.relative(poses[i], poses[j])
    if wrong is not None:
        T_ij = T_ij @ sim3.exp(wrong)
    X_i, X_j, q = make_matches(rng, T_ij, n=n, noise=1e-3, outlier_frac=0.05)
    return RayFactor(i, j, X_i, X_j, q)


@pytest.fixture(scope="module")
def loop_problem():
    rng = np.random.default_rng(7)
    poses = ring_poses(N_KF)
    prior = gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(poses[0]), gtsam.noiseModel.Isotropic.Sigma(7, 1e-6))
    good = [ray_edge(rng, poses, i, j) for i, j in ODOMETRY + TRUE_LOOPS]
    bad = [ray_edge(rng, poses, i, j, wrong=np.array([0.2, -0.1, 0.15, 0.4, -0.3, 0.2, 0.0])) for i, j in FALSE_LOOPS]
    init = gtsam.Values()
    for k, T in enumerate(poses):
        init.insert(k, sim3.to_gtsam(T if k == 0 else sim3.retract(T, rng.normal(size=7) * 0.02)))
    return poses, prior, good, bad, init


def graph_of(factors):
    g = gtsam.NonlinearFactorGraph()
    for f in factors:
        g.add(f)
    return g


def test_gtsam_gnc_cannot_clone_custom_factors(loop_problem):
    _, prior, good, _, init = loop_problem
    with pytest.raises(RuntimeError, match="clone"):
        gtsam.GncLMOptimizer(graph_of([prior] + good), init, gtsam.GncLMParams()).optimize()


@pytest.mark.parametrize("loss", [gtsam.GncLossType.TLS, gtsam.GncLossType.GM])
def test_gnc_rejects_half_false_loops(loop_problem, loss):
    poses, prior, good, bad, init = loop_problem
    clean = gtsam.LevenbergMarquardtOptimizer(graph_of([prior] + good), init).optimize()
    e_clean = pose_errors(clean, poses).max()
    factors = [prior] + good + bad
    plain = gtsam.LevenbergMarquardtOptimizer(graph_of(factors), init).optimize()
    e_plain = pose_errors(plain, poses).max()
    params = gtsam.GncLMParams()
    params.setLossType(loss)
    gnc = GncOptimizer(graph_of(factors), init, params)
    est = gnc.optimize()
    e_gnc = pose_errors(est, poses).max()
    w = gnc.getWeights()
    n_good = 1 + len(good)
    print(f"{loss}: clean {e_clean:.2e}, plain LM {e_plain:.2e}, GNC {e_gnc:.2e}; weights {np.round(w, 3)}")
    assert e_plain > 10 * e_clean, f"the false loops should bias a plain solve: {e_plain:.2e} vs {e_clean:.2e}"
    assert np.all(w[n_good:] < 0.05), f"false loop weights {w[n_good:]}"
    assert np.all(w[:n_good] > 0.9), f"true edge weights {w[:n_good]}"
    assert abs(e_gnc - e_clean) < 0.1 * e_clean, f"GNC {e_gnc:.3e} against the clean solve {e_clean:.3e}"


def test_gnc_params_known_inliers_and_thresholds(loop_problem):
    poses, prior, good, bad, init = loop_problem
    factors = [prior] + good + bad
    gnc = GncOptimizer(factors, init, GncParams(knownInliers=[0]))
    th = gnc.getInlierCostThresholds()
    assert th[0] == pytest.approx(0.5 * 18.475, rel=1e-2)  # 0.5 chi2inv(0.99, 7) for the prior
    assert th[1] == pytest.approx(th[0])  # a ray factor is judged as the 7-DOF relative pose it measures
    est = gnc.optimize()
    assert gnc.getWeights()[0] == 1.0
    assert pose_errors(est, poses).max() < 0.01
