"""The residual model of a run, resolved once from the configuration and the prior.

Dense matches become residuals in one of two ways (spec §4.1, §8.1), and poses live in one of two
groups:

- uncalibrated: ray + distance (:attr:`ResidualKind.RAY_DIST`) of the pointmaps as predicted;
- calibrated (``use_calib``): pixel + log-depth (:attr:`ResidualKind.PIXEL_LOGDEPTH`), the points
  first put on the rays of the known camera (:func:`~gtsam_mamd.frontend.geometry.constrain_to_rays`);
- Sim(3), or SE(3) with the scale held at 1 when ``fix_scale`` (metric priors, e.g. rgbd depth).

The tracker, the graph builder, the robust stage and the server all take the one
:class:`ResidualModel` built by :meth:`ResidualModel.resolve`; the submap's manifest records it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gtsam_mamd.config import Config
from gtsam_mamd.frontend.geometry import constrain_to_rays
from gtsam_mamd.kinds import ResidualKind
from gtsam_mamd.prior.base import PointmapPrior


@dataclass(frozen=True)
class ResidualModel:
    """Which residual and which pose group.

    Attributes:
        calibrated: pixel + log-depth on constrained points (else ray + distance).
        fix_scale: poses are SE(3) (tracking solves 6 DOF; keyframes get a unit-scale prior).
    """

    calibrated: bool = False
    fix_scale: bool = False

    @classmethod
    def resolve(cls, cfg: Config, prior: PointmapPrior) -> "ResidualModel":
        """The model of a run: ``use_calib``, and ``fix_scale`` or else whether the prior is metric."""
        return cls(calibrated=bool(cfg.use_calib), fix_scale=prior.fixes_scale(cfg.fix_scale))

    @property
    def kind(self) -> ResidualKind:
        """The residual of the dense matches."""
        return ResidualKind.PIXEL_LOGDEPTH if self.calibrated else ResidualKind.RAY_DIST

    def points(self, X: torch.Tensor, K) -> torch.Tensor:
        """The pointmap X (..., H, W, 3) as the residuals use it: on the rays of intrinsics K (3, 3)
        when calibrated, else unchanged."""
        return constrain_to_rays(X, K) if self.calibrated else X
