"""Optimisers on ray factors: the Python-side LM and GN against GTSAM's, and GNC against false loop
closures (iSAM2: tests/examples)."""

import gtsam
import numpy as np
import pytest

from factors import GncOptimizer, GncParams, RayFactor, sim3
from factors.optimizers import GaussNewton, LevenbergMarquardt, LevenbergMarquardtParams, optimize_as_gtsam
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


def scrambled_pose2_ring(seed: int = 2, n: int = 8) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """A ring of Pose2 odometry started from random poses: LM rejects tries and raises its damping."""
    rng = np.random.default_rng(seed)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
    graph, init = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(0, 0, 0), noise))
    for k in range(n):
        graph.add(gtsam.BetweenFactorPose2(k, (k + 1) % n, gtsam.Pose2(1, 0, 2 * np.pi / n), noise))
        init.insert(k, gtsam.Pose2(*rng.normal(size=2) * 2, rng.uniform(-np.pi, np.pi)))
    return graph, init


@pytest.mark.parametrize("problem", ["rays", "scrambled"])
def test_python_side_steps_are_gtsams(loop_problem, problem):
    """Step for step the same estimate, cost and damping as GTSAM's optimisers: on ray factors, and on
    a scrambled pose ring where LM rejects tries."""
    if problem == "rays":
        _, prior, good, _, init = loop_problem
        graph = graph_of([prior] + good)
    else:
        graph, init = scrambled_pose2_ring()
    ours_lm, theirs_lm = LevenbergMarquardt(graph, init), gtsam.LevenbergMarquardtOptimizer(graph, init)
    ours_gn, theirs_gn = GaussNewton(graph, init), gtsam.GaussNewtonOptimizer(graph, init, gtsam.GaussNewtonParams())
    lambdas = []
    for _ in range(8):
        moving = ours_lm.iterations()
        for ours, theirs in ((ours_lm, theirs_lm), (ours_gn, theirs_gn)):
            ours.iterate()
            theirs.iterate()
            assert ours.values().equals(theirs.values(), 1e-9)
            assert ours.error() == pytest.approx(theirs.error(), rel=1e-9)
            assert ours.iterations() == theirs.iterations()
        if ours_lm.iterations() > moving:  # at the optimum the damping follows rounding noise
            assert ours_lm.lambda_ == pytest.approx(theirs_lm.lambda_(), rel=1e-12)
            lambdas.append(ours_lm.lambda_)
    assert len(lambdas) >= 3
    if problem == "scrambled":
        assert max(lambdas) > LevenbergMarquardtParams().lambda_initial, "no try was rejected: the test lost its point"


def test_factors_see_the_optimizers_values_not_copies(loop_problem):
    """Every factor evaluated in one linearisation gets the optimiser's own ``Values`` object (GTSAM's
    optimisers hand each Python factor a fresh copy of all the variables)."""
    _, prior, good, _, init = loop_problem
    seen: list[gtsam.Values] = []

    def spy(this, values, H):
        seen.append(values)
        if H is not None:
            H[0] = np.zeros((1, 7))
        return np.zeros(1)

    graph = graph_of([prior] + good)
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], spy))
    opt = LevenbergMarquardt(graph, init)
    seen.clear()
    opt.graph.linearize(opt.values())
    assert len(seen) == 1 and seen[0] is opt.values()
    seen.clear()
    theirs = gtsam.LevenbergMarquardtOptimizer(graph, init)
    theirs.iterate()
    assert len({id(v) for v in seen}) == len(seen) > 1, "GTSAM's optimiser no longer copies: factors.optimizers may go"


@pytest.mark.parametrize("params", [gtsam.LevenbergMarquardtParams(), gtsam.GaussNewtonParams()],
                         ids=["lm", "gn"])
def test_optimize_as_gtsam_ends_where_gtsam_does(loop_problem, params):
    poses, prior, good, _, init = loop_problem
    graph = graph_of([prior] + good)
    est = optimize_as_gtsam(graph, init, params)
    ref = (gtsam.LevenbergMarquardtOptimizer(graph, init, params) if isinstance(params, gtsam.LevenbergMarquardtParams)
           else gtsam.GaussNewtonOptimizer(graph, init, params)).optimize()
    assert est.equals(ref, 1e-9)
    assert pose_errors(est, poses).max() < 0.01


def test_lm_params_are_checked():
    with pytest.raises(ValueError, match="lambda_factor"):
        LevenbergMarquardtParams(lambda_factor=0.0)
