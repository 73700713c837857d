"""A keyframe chain closed by loops, half of which are false, solved with graduated non-convexity.

Six keyframes on a ring: RayFactors between consecutive keyframes (odometry) and six loop closures,
three true and three false (their matches follow a wrong relative pose, as perceptual aliasing
gives). Plain Levenberg-Marquardt is dragged away by the false loops. gtsam.GncLMOptimizer cannot
run here (it clones each factor, and CustomFactors cannot be cloned in C++), so factors.GncOptimizer
runs GTSAM's algorithm with GTSAM's parameters over the factors' weights.

    python examples/loop_closure_gnc.py [--matches 600]
"""

from __future__ import annotations

import argparse

import gtsam
import numpy as np

from factors import GncOptimizer, RayFactor, sim3
from synthetic import matches, max_error, perturbed, ring


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--matches", type=int, default=600)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(1)
    poses = ring(6)
    wrong = sim3.exp(np.array([0.2, -0.1, 0.15, 0.4, -0.3, 0.2, 0.0]))

    def edge(i, j, false=False):
        T_ij = sim3.relative(poses[i], poses[j]) @ (wrong if false else np.eye(4))
        return RayFactor(i, j, *matches(rng, T_ij, args.matches))

    factors = [gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(poses[0]), gtsam.noiseModel.Isotropic.Sigma(7, 1e-6))]
    factors += [edge(k, k + 1) for k in range(5)]
    factors += [edge(5, 0), edge(0, 3), edge(1, 4)]
    factors += [edge(0, 2, True), edge(2, 5, True), edge(1, 3, True)]
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:  # keep `factors`: the graph holds only the factors' C++ part
        graph.add(f)
    initial = perturbed(rng, poses)

    plain = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
    params = gtsam.GncLMParams()  # TLS loss, GTSAM's defaults
    gnc = GncOptimizer(graph, initial, params)
    result = gnc.optimize()
    weights = gnc.getWeights()
    print(f"plain LM: max pose error {max_error(plain, poses):.2e}")
    print(f"GNC:      max pose error {max_error(result, poses):.2e} after {gnc.iterations} iterations")
    print("GNC weights of the loop closures (3 true, then 3 false):", np.round(weights[-6:], 3))
    return {"plain_error": max_error(plain, poses), "gnc_error": max_error(result, poses), "weights": weights}


if __name__ == "__main__":
    main()
