"""Keyframes and the keyframe-selection rule (MASt3R-SLAM's ``FrameTracker.track``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gtsam_mamd.data.frame import Frame
from gtsam_mamd.frontend.fusion import CanonicalPointmap


@dataclass
class Keyframe:
    """A keyframe of one agent.

    Attributes:
        id: keyframe index within its agent (0 is the gauge).
        frame: the network-resolution frame, carrying its prior encoding.
        T_wc: (4, 4) float64 Sim(3) camera-to-world pose.
        pointmap: the fused canonical pointmap ``X~``, ``C_sum``, ``N`` in the keyframe's camera.
    """

    id: int
    frame: Frame
    T_wc: np.ndarray
    pointmap: CanonicalPointmap


def keyframe_fractions(valid_kf: torch.Tensor, idx_f2k: torch.Tensor, valid_match: torch.Tensor,
                       n_pixels: int) -> tuple[float, float]:
    """The two overlap measures of the keyframe rule.

    Args:
        valid_kf: (H*W,) matches of keyframe pixels that are valid and confident (q > Q_conf).
        idx_f2k: (H*W,) frame pixel matched to each keyframe pixel.
        valid_match: (H*W,) geometrically valid matches.
        n_pixels: H*W of the frame.

    Returns:
        ``match_frac_k = mean(valid_kf)`` and ``unique_frac_f``, the fraction of frame pixels that
        at least one valid match lands on.
    """
    match_frac = float(valid_kf.float().mean())
    unique_frac = float(torch.unique(idx_f2k[valid_match]).numel()) / n_pixels
    return match_frac, unique_frac


def is_new_keyframe(match_frac: float, unique_frac: float, threshold: float = 0.333) -> bool:
    """New keyframe iff ``min(match_frac, unique_frac) < threshold``."""
    return min(match_frac, unique_frac) < threshold
