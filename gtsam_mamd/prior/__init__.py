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
               retrieval_checkpoint: Optional[str | os.PathLike] = None,
               retrieval_method: Optional[str] = None) -> PointmapPrior:
    """Build a prior by name.

    Args:
        name: one of :data:`PRIORS`.
        checkpoint: MASt3R checkpoint path (``mast3r`` only; default ``$MAST3R_CHECKPOINT``).
        device: torch device; CUDA when available by default.
        seed: noise seed of the ``simulated`` prior.
        retrieval_checkpoint: MASt3R's retrieval head, codebook beside it (``mast3r`` only; default
            ``$MAST3R_RETRIEVAL_CHECKPOINT``); not loaded when ``retrieval_method`` is the fallback.
        retrieval_method: the configured ``retrieval.method`` (None: asmk when a retrieval checkpoint is found).
    """
    from gtsam_mamd.prior.retrieval_method import check_method, retrieval_checkpoint as resolve_retrieval

    check_method(retrieval_method)
    if name != "mast3r" and retrieval_checkpoint is not None:
        raise ConfigError(f"--retrieval-checkpoint: MASt3R's retrieval model needs the mast3r prior, not '{name}'")
    if name == "mast3r":
        from gtsam_mamd.prior.mast3r.prior import Mast3rPrior

        return Mast3rPrior(checkpoint, device,
                           retrieval_checkpoint=resolve_retrieval(retrieval_checkpoint, retrieval_method))
    if name == "rgbd":
        from gtsam_mamd.prior.rgbd import RGBDPrior

        return RGBDPrior(device)
    if name == "simulated":
        from gtsam_mamd.prior.simulated import SimulatedPrior

        return SimulatedPrior(device, seed=seed)
    raise ConfigError(f"unknown prior '{name}'; choose one of {', '.join(PRIORS)}")


__all__ = ["PRIORS", "make_prior", "PointmapPrior", "PairPrediction", "Encoding", "PriorCapabilities"]
