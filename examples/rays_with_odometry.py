"""Ray factors beside odometry (IMU/wheel) BetweenFactorSimilarity3s: how the two are weighted.

GTSAM adds the factors' costs, so each factor counts through its information (inverse covariance).
A BetweenFactorSimilarity3 has the information of its noise model, ``diag(1/sigma^2)`` over the
tangent ``[omega (rad), u (m), lambda (log scale)]``. A dense factor's information is the sum over
its matches, ``sum_n q_n J_n^T J_n / sigma_ray^2``: it grows with the number of matches, so a
RayFactor of a few thousand rays pins rotation and translation direction far tighter than
odometry, while it sees scale only through its weak distance rows (sigma_dist = 10). This script
prints both as equivalent sigmas (``sqrt(diag(H^-1))`` of each factor's 7x7 Hessian), then solves
a chain whose odometry carries the metric scale and whose rays carry the geometry.

Rays from one image pair are not independent (their errors come from the same network output),
so their nominal information is optimistic. The factor's ``weight`` (a multiplier of its cost and
information) is the knob to balance them against calibrated odometry: weight = 1/c for errors
correlated over about c rays. ``--ray-weight`` sets it here.

    python examples/rays_with_odometry.py [--matches 3000] [--ray-weight 0.1]
"""

from __future__ import annotations

import argparse

import gtsam
import numpy as np

from factors import AnchoredRayFactor, RayFactor, sim3
from synthetic import matches, max_error, perturbed

#: Odometry noise: 0.01 rad, 0.05 m per axis, 1 % in scale.
ODOMETRY_SIGMAS = np.array([0.01] * 3 + [0.05] * 3 + [0.01])


def equivalent_sigmas(H: np.ndarray) -> np.ndarray:
    """Per-direction sigmas (7,) of a 7x7 information matrix."""
    return np.sqrt(np.diag(np.linalg.inv(H)))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--matches", type=int, default=3000)
    parser.add_argument("--ray-weight", type=float, default=0.1)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(3)
    poses = [sim3.make(gtsam.Rot3.Ypr(0.1 * k, 0.02 * k, 0.0).matrix(), [0.5 * k, 0.05 * k, 0.0]) for k in range(5)]
    odometry_noise = gtsam.noiseModel.Diagonal.Sigmas(ODOMETRY_SIGMAS)

    # Information of one edge's rays, seen from keyframe 0 (held fixed).
    X_0, X_1, q = matches(rng, sim3.relative(poses[0], poses[1]), args.matches)
    probe = AnchoredRayFactor(1, poses[0], X_0, X_1, q, weight=args.ray_weight)
    v = gtsam.Values()
    v.insert(1, sim3.to_gtsam(poses[1]))
    A = probe.linearize(v).jacobian()[0]
    names = ["rot x", "rot y", "rot z", "u x", "u y", "u z", "log s"]
    rays = equivalent_sigmas(A.T @ A)
    print(f"equivalent sigmas of one edge ({args.matches} rays, weight {args.ray_weight:g}) against odometry:")
    for name, r, o in zip(names, rays, ODOMETRY_SIGMAS):
        print(f"  {name:6s} rays {r:9.2e}   odometry {o:9.2e}")

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.NonlinearEqualitySimilarity3(0, sim3.to_gtsam(poses[0])))
    odo_only = gtsam.NonlinearFactorGraph()
    odo_only.add(gtsam.NonlinearEqualitySimilarity3(0, sim3.to_gtsam(poses[0])))
    for k in range(4):
        T_k = sim3.relative(poses[k], poses[k + 1])
        measured = sim3.retract(T_k, rng.normal(size=7) * ODOMETRY_SIGMAS)  # a noisy odometry reading
        between = gtsam.BetweenFactorSimilarity3(k, k + 1, sim3.to_gtsam(measured), odometry_noise)
        graph.add(between)
        odo_only.add(between)
        graph.add(RayFactor(k, k + 1, *matches(rng, T_k, args.matches), weight=args.ray_weight))
    initial = perturbed(rng, poses)
    fused = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
    alone = gtsam.LevenbergMarquardtOptimizer(odo_only, initial).optimize()
    e_fused, e_odo = max_error(fused, poses), max_error(alone, poses)
    print(f"odometry alone:   max pose error {e_odo:.2e}")
    print(f"odometry + rays:  max pose error {e_fused:.2e}")
    return {"ray_sigmas": rays, "odometry_error": e_odo, "fused_error": e_fused}


if __name__ == "__main__":
    main()
