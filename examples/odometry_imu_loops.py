"""Your own odometry and IMU-like priors, with dense ray loop closures at the default weight.

Twelve keyframes on a ring. A user's graph: BetweenFactorSimilarity3 odometry (0.01 rad, 5 cm,
1 % scale per step), an IMU-like attitude prior on every keyframe (roll and pitch to 0.005 rad
from gravity, heading and position free), and a prior on the first pose. Eight RayFactor loop
closures of a few thousand matches join keyframes across the ring: four true, four false (their
matches follow a wrong relative pose, as perceptual aliasing gives). factors.GncOptimizer with
GTSAM's default parameters decides which loops to keep.

At the default ``weight="auto"`` each dense factor carries the information of
``factors.DEFAULT_EFFECTIVE_MATCHES`` independent matches, not of its thousands of correlated
rays, so it is balanced against the calibrated odometry: GNC keeps the true loops and rejects
the false ones. With ``--weight 1`` (every ray counted as independent evidence) the false loops
outweigh the odometry and GNC rejects odometry instead.

    python examples/odometry_imu_loops.py [--matches 3000] [--weight auto]
"""

from __future__ import annotations

import argparse

import gtsam
import numpy as np

from factors import GncOptimizer, RayFactor, sim3
from synthetic import matches, max_error, ring

#: Odometry noise: 0.01 rad, 0.05 m per axis, 1 % in scale (GTSAM's Similarity3 tangent order).
ODOMETRY_SIGMAS = np.array([0.01] * 3 + [0.05] * 3 + [0.01])
#: Attitude prior of an IMU: roll and pitch (the camera turns about its z axis here), nothing else.
ATTITUDE_SIGMAS = np.array([0.005, 0.005, 1e3, 1e3, 1e3, 1e3, 1e3])
TRUE_LOOPS = [(0, 6), (3, 9), (2, 8), (11, 5)]
FALSE_LOOPS = [(1, 4), (4, 10), (7, 1), (10, 2)]
#: The relative pose error of a false loop's matches.
WRONG = np.array([0.2, -0.1, 0.15, 0.4, -0.3, 0.2, 0.0])


def build(rng: np.random.Generator, n_matches: int, weight) -> tuple[list, gtsam.Values, list]:
    """The factors (prior, odometry, attitude priors, 4 true then 4 false loops), initial values
    (odometry dead reckoning) and the true poses."""
    poses = ring(12)
    factors = [gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(poses[0]), gtsam.noiseModel.Isotropic.Sigma(7, 1e-4))]
    odometry = []
    for k in range(len(poses) - 1):
        measured = sim3.retract(sim3.relative(poses[k], poses[k + 1]), rng.normal(size=7) * ODOMETRY_SIGMAS)
        odometry.append(measured)
        factors.append(gtsam.BetweenFactorSimilarity3(k, k + 1, sim3.to_gtsam(measured),
                                                      gtsam.noiseModel.Diagonal.Sigmas(ODOMETRY_SIGMAS)))
    attitude = gtsam.noiseModel.Diagonal.Sigmas(ATTITUDE_SIGMAS)
    factors += [gtsam.PriorFactorSimilarity3(k, sim3.to_gtsam(T), attitude) for k, T in enumerate(poses)]
    for (i, j), false in [(e, False) for e in TRUE_LOOPS] + [(e, True) for e in FALSE_LOOPS]:
        T_ij = sim3.relative(poses[i], poses[j]) @ (sim3.exp(WRONG) if false else np.eye(4))
        factors.append(RayFactor(i, j, *matches(rng, T_ij, n_matches), weight=weight))
    initial = gtsam.Values()
    T = poses[0]
    for k in range(len(poses)):
        initial.insert(k, sim3.to_gtsam(T))
        if k < len(odometry):
            T = T @ odometry[k]
    return factors, initial, poses


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--matches", type=int, default=3000)
    parser.add_argument("--weight", default="auto", help="'auto' (default) or a number")
    args = parser.parse_args(argv)
    weight = args.weight if args.weight == "auto" else float(args.weight)
    factors, initial, poses = build(np.random.default_rng(5), args.matches, weight)
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        graph.add(f)
    clean = gtsam.NonlinearFactorGraph()
    for f in factors[:-len(FALSE_LOOPS)]:
        clean.add(f)
    e_clean = max_error(gtsam.LevenbergMarquardtOptimizer(clean, initial).optimize(), poses)
    gnc = GncOptimizer(graph, initial, gtsam.GncLMParams())
    result = gnc.optimize()
    weights = gnc.getWeights()
    loops = weights[-len(TRUE_LOOPS) - len(FALSE_LOOPS):]
    e_gnc = max_error(result, poses)
    print(f"dense factor weight {factors[-1].weight:g} ({args.weight})")
    print(f"odometry dead reckoning:     max pose error {max_error(initial, poses):.3f}")
    print(f"without the false loops, LM: max pose error {e_clean:.3f}")
    print(f"GNC, all loops:              max pose error {e_gnc:.3f}")
    print("GNC weights of the loops (4 true, then 4 false):", np.round(loops, 3))
    print("GNC weights below 0.5 among the other factors:", int((weights[:-len(loops)] < 0.5).sum()))
    return {"loop_weights": loops, "other_weights": weights[:-len(loops)], "gnc_error": e_gnc,
            "clean_error": e_clean, "dead_reckoning_error": max_error(initial, poses)}


if __name__ == "__main__":
    main()
