"""Keyframes and the keyframe-selection rule (MASt3R-SLAM's ``FrameTracker.track``), and the choice of
an existing keyframe to track against instead of a new one (``tracking.keyframe_rule: reuse``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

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
    hit = torch.zeros(n_pixels, dtype=torch.bool, device=idx_f2k.device)
    hit[idx_f2k[valid_match]] = True  # a scatter, not a sort: linear in the pixels
    return match_frac, float(hit.sum()) / n_pixels


def is_new_keyframe(match_frac: float, unique_frac: float, threshold: float = 0.333) -> bool:
    """New keyframe iff ``min(match_frac, unique_frac) < threshold``."""
    return keyframe_overlap(match_frac, unique_frac) < threshold


def keyframe_overlap(match_frac: float, unique_frac: float) -> float:
    """The keyframe rule's overlap measure ``min(match_frac, unique_frac)`` (a keyframe is kept while it
    reaches the threshold)."""
    return min(match_frac, unique_frac)


def near_keyframes(T_wf: np.ndarray, proposals: dict[int, np.ndarray], radius: float, max_angle_deg: float,
                   limit: int) -> list[int]:
    """The proposed keyframes whose poses lie near a frame's pose estimate, nearest first.

    Args:
        T_wf: (4, 4) the frame's camera-to-world pose estimate.
        proposals: keyframe id -> (4, 4) camera-to-world pose.
        radius: largest distance between camera centres, in world units.
        max_angle_deg: largest angle between the optical axes, degrees.
        limit: most keyframes returned.

    Returns:
        the ids within ``radius`` and ``max_angle_deg``, by increasing centre distance (ties by id).
    """
    def axis(T: np.ndarray) -> np.ndarray:
        z = np.asarray(T, dtype=np.float64)[:3, 2]
        return z / np.linalg.norm(z)

    c, z = np.asarray(T_wf, dtype=np.float64)[:3, 3], axis(T_wf)
    cos_max = np.cos(np.radians(max_angle_deg))
    near = []
    for k, T in proposals.items():
        d = float(np.linalg.norm(np.asarray(T, dtype=np.float64)[:3, 3] - c))
        if d <= radius and float(axis(T) @ z) >= cos_max:
            near.append((d, k))
    return [k for _, k in sorted(near)[:max(0, int(limit))]]


def choose_reference(overlaps: dict[int, float], threshold: float = 0.333) -> Optional[int]:
    """The keyframe to track against next among tried ones, or None when a new keyframe is needed.

    Args:
        overlaps: keyframe id -> :func:`keyframe_overlap` of the frame tracked against it (unset for
            keyframes where tracking failed).
        threshold: the keyframe rule's threshold (``tracking.match_frac_thresh``).

    Returns:
        the id of largest overlap among those that pass the keyframe rule (``not``
        :func:`is_new_keyframe`; ties by the smaller id), else None.
    """
    passing = [(-o, k) for k, o in overlaps.items() if o >= threshold]
    return min(passing)[1] if passing else None
