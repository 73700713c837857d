"""Pointmap priors behind one interface (:class:`~gtsam_mamd.prior.base.PointmapPrior`).

- ``mast3r``: the MASt3R network (our implementation; the official checkpoint is needed);
- ``rgbd``: measured depth, for RGB-D data (no network);
- ``simulated``: fabricated from synthetic ground truth, a test tool.
"""

from __future__ import annotations

import os
from typing import Optional

import torch

from gtsam_mamd.errors import ConfigError
from gtsam_mamd.prior.base import Encoding, PairPrediction, PointmapPrior, PriorCapabilities

PRIORS = ("mast3r", "rgbd", "simulated")


def make_prior(name: str, checkpoint: Optional[str | os.PathLike] = None,
               device: Optional[torch.device | str] = None, seed: int = 0,
               precision: Optional[str] = None) -> PointmapPrior:
    """Build a prior by name.

    Args:
        name: one of :data:`PRIORS`.
        checkpoint: MASt3R checkpoint path (``mast3r`` only; default ``$MAST3R_CHECKPOINT``).
        device: torch device; CUDA when available by default.
        seed: noise seed of the ``simulated`` prior.
        precision: MASt3R's encoder/decoder precision (``mast3r`` only; see
            :data:`gtsam_mamd.prior.mast3r.model.PRECISIONS`; default ``auto``).
    """
    if name == "mast3r":
        from gtsam_mamd.prior.mast3r.prior import Mast3rPrior

        return Mast3rPrior(checkpoint, device, precision=precision)
    if name == "rgbd":
        from gtsam_mamd.prior.rgbd import RGBDPrior

        return RGBDPrior(device)
    if name == "simulated":
        from gtsam_mamd.prior.simulated import SimulatedPrior

        return SimulatedPrior(device, seed=seed)
    raise ConfigError(f"unknown prior '{name}'; choose one of {', '.join(PRIORS)}")


__all__ = ["PRIORS", "make_prior", "PointmapPrior", "PairPrediction", "Encoding", "PriorCapabilities"]
