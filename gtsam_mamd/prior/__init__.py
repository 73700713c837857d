"""Pointmap priors behind one interface (:class:`~gtsam_mamd.prior.base.PointmapPrior`).

- ``mast3r``: the MASt3R network (our implementation; the official checkpoint is needed);
- ``rgbd``: measured depth, for RGB-D data (no network);
- ``simulated``: fabricated from synthetic ground truth, a test tool.

Which one, and its parameters, is the ``prior`` section of the run configuration
(:class:`gtsam_mamd.config.PriorConfig`).
"""

from __future__ import annotations

from typing import Optional, Union, get_args

import torch

from gtsam_mamd.config import Config, PriorName
from gtsam_mamd.prior.base import Encoding, PairPrediction, PointmapPrior, PriorCapabilities

PRIORS: tuple[str, ...] = get_args(PriorName)


def make_prior(cfg: Union[Config, str], device: Optional[torch.device | str] = None) -> PointmapPrior:
    """Build the prior of a run configuration.

    Args:
        cfg: the run configuration (its ``prior`` section; the rgbd prior's confidences are checked
            against ``tracking.Q_conf`` and ``local_opt.Q_conf``), or a prior name (one of
            :data:`PRIORS`) for that prior with the default configuration.
        device: torch device, overriding ``prior.device``; CUDA when available by default.
    """
    if isinstance(cfg, str):
        cfg = Config.from_dict({"prior": {"name": cfg}}, where="prior")
    p = cfg.prior
    device = p.device if device is None else device
    if p.name == "mast3r":
        from gtsam_mamd.prior.mast3r.prior import Mast3rPrior

        return Mast3rPrior(p.checkpoint, device, precision=p.precision, retrieval_tokens=p.retrieval_tokens,
                           batch_size=p.batch_size)
    if p.name == "rgbd":
        from gtsam_mamd.prior.rgbd import RGBDPrior

        for name, Q_conf in (("tracking.Q_conf", cfg.tracking.Q_conf), ("local_opt.Q_conf", cfg.local_opt.Q_conf)):
            p.rgbd.noise.check(Q_conf, name)
        return RGBDPrior(device, p.rgbd.noise, p.rgbd.registration, p.rgbd.dense, seed=p.seed,
                         Q_conf=cfg.tracking.Q_conf)
    from gtsam_mamd.prior.simulated import SimulatedPrior

    return SimulatedPrior(device, seed=p.seed, noise=p.simulated)


__all__ = ["PRIORS", "make_prior", "PointmapPrior", "PairPrediction", "Encoding", "PriorCapabilities"]
