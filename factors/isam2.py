"""iSAM2 parameters under which graphs of dense factors reach the batch optimum."""

from __future__ import annotations

import gtsam

from .inputs import number


def isam2_params(relinearize_threshold: float = 1e-3) -> gtsam.ISAM2Params:
    """``gtsam.ISAM2Params`` for graphs that hold dense factors.

    A dense factor is so informative that a stale linearisation point biases the estimate: with
    GTSAM's defaults (relinearise variables whose update exceeds 0.1, every 10th update) a ring
    of ray factors ends about 1e-2 relative above the batch optimum's cost. These parameters
    relinearise at every update any variable whose tangent update exceeds
    ``relinearize_threshold`` (rad, metres, log scale: GTSAM's Similarity3 tangent) and let
    Gauss-Newton's updates propagate through the whole Bayes tree (wildfire threshold 0).

    Each ``update()`` is still one Gauss-Newton step on the affected cliques: after a loop
    closure, call ``isam.update()`` two or three more times. On the ring of
    ``examples/loop_closure_isam2.py`` the cost then equals batch Levenberg-Marquardt's to 1e-12
    relative (about 1e-2 above it with the default parameters; docs/factors.md, iSAM2).
    """
    number("relinearize_threshold", relinearize_threshold, nonnegative=True)
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(float(relinearize_threshold))
    params.relinearizeSkip = 1
    params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(0.0))
    return params
