"""The keyframe ring of loop_closure_gnc.py (true loops only), solved incrementally with iSAM2.

One keyframe and its odometry RayFactor per update, the loop closure with the last keyframe.
Dense factors carry a great deal of information (thousands of rays with sigma 0.003), so a
linearisation point that is 0.05 rad off already biases the solution. With iSAM2's defaults
(relinearizeThreshold 0.1, relinearizeSkip 10) the factors are rarely relinearised and the ring
stays tens of centimetres off after the loop closure. factors.isam2_params() relinearises eagerly
(threshold 0.001, every update, no wildfire cut-off); with a few extra update() calls after a
loop closure (each is one Gauss-Newton step on the affected part of the tree) the result then
matches batch Levenberg-Marquardt: the cost gap is printed relative to the batch optimum.

    python examples/loop_closure_isam2.py [--matches 800]
"""

from __future__ import annotations

import argparse

import gtsam
import numpy as np

from factors import RayFactor, isam2_params, sim3
from synthetic import matches, max_error, perturbed, ring


def run_isam2(poses, odometry, loop, params: gtsam.ISAM2Params, extra_updates: int, rng) -> gtsam.Values:
    """Feed the ring to iSAM2 keyframe by keyframe, then ``extra_updates`` empty updates."""
    isam = gtsam.ISAM2(params)
    for k in range(len(poses)):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if k == 0:
            graph.add(gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(poses[0]),
                                                   gtsam.noiseModel.Isotropic.Sigma(7, 1e-6)))
            values.insert(0, sim3.to_gtsam(poses[0]))
        else:
            graph.add(odometry[k - 1])
            previous = sim3.from_gtsam(isam.calculateEstimate().atSimilarity3(k - 1))
            guess = previous @ sim3.relative(poses[k - 1], poses[k]) @ sim3.exp(rng.normal(size=7) * 0.02)
            values.insert(k, sim3.to_gtsam(guess))
        if k == len(poses) - 1:
            graph.add(loop)
        isam.update(graph, values)
    for _ in range(extra_updates):
        isam.update()
    return isam.calculateEstimate()


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--matches", type=int, default=800)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(2)
    poses = ring(8)
    odometry = [RayFactor(k, k + 1, *matches(rng, sim3.relative(poses[k], poses[k + 1]), args.matches))
                for k in range(7)]
    loop = RayFactor(7, 0, *matches(rng, sim3.relative(poses[7], poses[0]), args.matches))

    batch = gtsam.NonlinearFactorGraph()
    batch.add(gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(poses[0]), gtsam.noiseModel.Isotropic.Sigma(7, 1e-6)))
    for f in odometry + [loop]:
        batch.add(f)
    lm_params = gtsam.LevenbergMarquardtParams()
    lm_params.setRelativeErrorTol(1e-10)
    lm = gtsam.LevenbergMarquardtOptimizer(batch, perturbed(rng, poses), lm_params).optimize()
    default = run_isam2(poses, odometry, loop, gtsam.ISAM2Params(), 3, rng)
    tuned = run_isam2(poses, odometry, loop, isam2_params(), 3, rng)
    gap = {name: (batch.error(v) - batch.error(lm)) / batch.error(lm) for name, v in (("default", default),
                                                                                     ("tuned", tuned))}
    e_lm, e_default, e_tuned = (max_error(v, poses) for v in (lm, default, tuned))
    print(f"batch LM:                               max pose error {e_lm:.2e}")
    print(f"iSAM2, default parameters, +3 updates:  max pose error {e_default:.2e}, cost gap {gap['default']:.1e}")
    print(f"iSAM2, isam2_params(), +3 updates:      max pose error {e_tuned:.2e}, cost gap {gap['tuned']:.1e}")
    return {"lm_error": e_lm, "default_error": e_default, "tuned_error": e_tuned, "default_gap": gap["default"],
            "tuned_gap": gap["tuned"]}


if __name__ == "__main__":
    main()
