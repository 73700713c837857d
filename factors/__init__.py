"""Dense Sim(3) ray factors for GTSAM, the Sim(3) maths they use, and GNC for graphs that hold them.

Standalone (the ``gtsam-dense-factors`` distribution): needs gtsam and numpy only. numba
(``[fast]``) compiles the CPU kernels (:mod:`factors.fast`); torch (``[torch]``) is imported only
for tensor inputs, a torch ``dtype``/``device`` or ``backend="torch"``. See :mod:`factors.sim3`
for the pose convention (camera-to-world ``p_w = s R p_c + t``) and how it maps to
``gtsam.Similarity3``, and docs/factors.md for the API. If a local module of yours is called
``factors``, import ``gtsam_mamd.factors`` instead (with gtsam-mamd installed).
"""

from .align import ransac_umeyama, umeyama
from .dense_factor import DenseMatchFactor, dense_factor_of
from .gnc import GncOptimizer, GncParams
from .inputs import DEFAULT_EFFECTIVE_MATCHES
from .isam2 import isam2_params
from .kernels import normal_equations, pixel_logdepth_residual, ray_dist_residual, robust_cost
from .optimizers import GaussNewton, LevenbergMarquardt, LevenbergMarquardtParams, optimize_as_gtsam
from .pixel_depth_factor import AnchoredPixelDepthFactor, PixelDepthFactor
from .ray_factor import AnchoredRayFactor, RayFactor
from .sim3 import act, from_gtsam, inverse, psi, relative, to_gtsam

__all__ = [
    "RayFactor", "AnchoredRayFactor", "PixelDepthFactor", "AnchoredPixelDepthFactor", "DenseMatchFactor",
    "dense_factor_of", "DEFAULT_EFFECTIVE_MATCHES", "GncOptimizer", "GncParams", "isam2_params",
    "LevenbergMarquardt", "GaussNewton", "LevenbergMarquardtParams", "optimize_as_gtsam",
    "ray_dist_residual", "pixel_logdepth_residual", "normal_equations", "robust_cost",
    "act", "inverse", "relative", "psi", "to_gtsam", "from_gtsam", "umeyama", "ransac_umeyama",
]
