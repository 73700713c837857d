"""Two-view Sim(3): recover keyframe 2's pose and relative scale from dense matches to keyframe 1.

Keyframe 1 is the gauge (all seven degrees of freedom fixed); one RayFactor holds the matches.
The calibrated variant, a PixelDepthFactor with a gtsam.Cal3_S2, solves the same problem from
pixels and log-depths.

    python examples/two_view_sim3.py [--matches 5000]
"""

from __future__ import annotations

import argparse

import gtsam
import numpy as np

from factors import PixelDepthFactor, RayFactor, sim3
from synthetic import matches


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--matches", type=int, default=5000)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    T_w1 = np.eye(4)
    T_12 = sim3.make(gtsam.Rot3.Ypr(0.1, -0.05, 0.02).matrix(), [0.3, 0.0, 0.1], 1.2)
    X_1, X_2, q = matches(rng, T_12, args.matches)

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.NonlinearEqualitySimilarity3(1, sim3.to_gtsam(T_w1)))
    ray = RayFactor(1, 2, X_1, X_2, q)  # sigma_ray 0.003, sigma_dist 10, Huber at 1.345 sigmas
    graph.add(ray)
    initial = gtsam.Values()
    initial.insert(1, sim3.to_gtsam(T_w1))
    initial.insert(2, sim3.to_gtsam(sim3.retract(T_w1 @ T_12, rng.normal(size=7) * 0.02)))
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
    ray.print("factor: ")
    S = result.atSimilarity3(2)
    err_ray = float(np.linalg.norm(sim3.log(sim3.inverse(T_w1 @ T_12) @ sim3.from_gtsam(S))))
    print(f"rays:   scale {S.scale():.5f} (true 1.2), pose error {err_ray:.2e}")

    # Calibrated: pixels and log-depths of keyframe 1 for the points of keyframe 2.
    K = gtsam.Cal3_S2(300.0, 300.0, 0.0, 160.0, 120.0)
    P = sim3.act(T_12, X_2)
    uv = P[:, :2] / P[:, 2:] * 300.0 + [160.0, 120.0] + rng.normal(size=(len(P), 2)) * 0.5
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.NonlinearEqualitySimilarity3(1, sim3.to_gtsam(T_w1)))
    graph.add(PixelDepthFactor(1, 2, X_2, uv, np.log(P[:, 2]), q, K, size=(320, 240)))
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
    S = result.atSimilarity3(2)
    err_px = float(np.linalg.norm(sim3.log(sim3.inverse(T_w1 @ T_12) @ sim3.from_gtsam(S))))
    print(f"pixels: scale {S.scale():.5f} (true 1.2), pose error {err_px:.2e}")
    return {"ray_error": err_ray, "pixel_error": err_px}


if __name__ == "__main__":
    main()
