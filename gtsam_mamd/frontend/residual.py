"""The residual model of a run, resolved once from the configuration and the prior.

Dense matches become residuals in one of two ways (MASt3R-SLAM's ``tracker.py`` and
``global_opt.py``), and poses live in one of two groups:

- uncalibrated: ray + distance (:attr:`ResidualKind.RAY_DIST`) of the pointmaps as predicted;
- calibrated (``use_calib``): pixel + log-depth (:attr:`ResidualKind.PIXEL_LOGDEPTH`), the points
  first put on the rays of the known camera (:func:`~gtsam_mamd.frontend.geometry.constrain_to_rays`);
- Sim(3), or SE(3) with the scale held at 1 when ``fix_scale`` (metric priors, e.g. rgbd depth);
- the distance / log-depth row whitened by the configured ``sigma_dist`` / ``sigma_depth`` (MASt3R's
  weak 10), or per match by the depth noise the prior declares (``capabilities.depth_noise``, the
  rgbd prior's ``sigma_z = a + b z^2``): the distance of a point X along its ray has the sigma
  ``sigma_z(z) |X| / z``, its log-depth ``sigma_z(z) / z``, and a match's row the root-sum-square
  of its two points'. A declared noise is absolute: that row's information is ``1 / sigma^2`` whatever
  the match confidence q, which weights the other rows as MASt3R-SLAM does.

The tracker, the graph builder, the robust stage and the server all take the one
:class:`ResidualModel` built by :meth:`ResidualModel.resolve`; the submap's manifest records it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Union

import torch

from gtsam_mamd.config import Config, DepthNoise
from gtsam_mamd.frontend.geometry import constrain_to_rays
from gtsam_mamd.kinds import ResidualKind
from gtsam_mamd.prior.base import PointmapPrior


@dataclass(frozen=True)
class ResidualModel:
    """Which residual and which pose group.

    Attributes:
        calibrated: pixel + log-depth on constrained points (else ray + distance).
        fix_scale: poses are SE(3) (tracking solves 6 DOF; keyframes get a unit-scale prior).
        depth_noise: the prior's declared depth noise, or None for the configured sigmas.
    """

    calibrated: bool = False
    fix_scale: bool = False
    depth_noise: Optional[DepthNoise] = None

    @classmethod
    def resolve(cls, cfg: Config, prior: PointmapPrior) -> "ResidualModel":
        """The model of a run: ``use_calib``, ``fix_scale`` or else whether the prior is metric, and
        the prior's declared depth noise."""
        return cls(calibrated=bool(cfg.use_calib), fix_scale=prior.fixes_scale(cfg.fix_scale),
                   depth_noise=prior.capabilities.depth_noise)

    def depth_sigma(self, X_t: torch.Tensor, X_s: torch.Tensor, q: torch.Tensor, sigma: float
                    ) -> Union[float, torch.Tensor]:
        """The sigma of the distance (or, calibrated, log-depth) row of N matches ``X_t`` <-> ``X_s``
        ((N, 3) points, metres, each in its own camera) of confidences q (N,): ``sigma`` (the config's)
        without a declared noise, else (N,) from it, times ``sqrt(q)`` so that the row's
        information does not depend on q."""
        if self.depth_noise is None:
            return sigma
        var = torch.zeros_like(q)
        for X in (X_t, X_s):
            z = X[:, 2].clamp_min(self.depth_noise.min_depth)
            rel = self.depth_noise.sigma(z) / z  # sigma of log z, and of |X| relative to |X|
            var = var + (rel * rel if self.calibrated else (rel * X.norm(dim=1)) ** 2)
        return torch.sqrt(var * q.clamp_min(1e-12))

    @property
    def kind(self) -> ResidualKind:
        """The residual of the dense matches."""
        return ResidualKind.PIXEL_LOGDEPTH if self.calibrated else ResidualKind.RAY_DIST

    def points(self, X: torch.Tensor, K) -> torch.Tensor:
        """The pointmap X (..., H, W, 3) as the residuals use it: on the rays of intrinsics K (3, 3)
        when calibrated, else unchanged."""
        return constrain_to_rays(X, K) if self.calibrated else X
