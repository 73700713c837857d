"""A frame's measurements as the rgbd prior uses them, computed once per frame and kept for its pairs.

Tracking pairs every frame with its keyframe in up to ``tracking.reassoc_iters`` rounds, and a keyframe
with every frame tracked against it, so the per-frame work (depth masks, back-projection, grey levels,
the depth view and its descriptors, Open3D's RGB-D image) is done once per frame rather than once per
pair and hypothesis. Everything here is a pure function of the frame's image and depth, so a cached
result is bit for bit the one recomputed; a frame's image and depth are taken as fixed once it is made.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np
import open3d as o3d
import torch

from gtsam_mamd.config import DepthNoise
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.prior.rgbd.depth import DepthView, depth_masks, depth_view, frame_depth, projective_descriptors

#: Frames whose measurements :class:`MeasuredCache` keeps (the tracked frame, its keyframe, reuse candidates).
CACHED_FRAMES = 6


@dataclass
class Measured:
    """One frame's measurements.

    Attributes:
        z: (H, W) float32 depth in metres, holes at ``FAR_DEPTH``.
        valid, edge: (H, W) bool validity and depth-discontinuity masks.
        vu: the (N,) rows and (N,) columns of the valid pixels, row-major.
        X_valid: (N, 3) float64 back-projected points of the valid pixels, in the frame's camera.
        gray: (H, W) uint8 grey levels of the image (OpenCV's RGB to grey).
        view: the depth view (points, confidences) on the prior's device.
        D: (H, W, 4) projective descriptors of ``view.X`` in the frame's own camera.
        rgbd: Open3D's RGB-D image (intensity, depth in metres with holes at 0).
    """

    z: np.ndarray
    valid: np.ndarray
    edge: np.ndarray
    vu: tuple[np.ndarray, np.ndarray]
    X_valid: np.ndarray
    gray: np.ndarray
    view: DepthView
    D: torch.Tensor
    rgbd: o3d.geometry.RGBDImage


def measure(frame: Frame, noise: DepthNoise, device: Optional[torch.device | str] = None) -> Measured:
    """The frame's measurements under the depth model ``noise``, the view on ``device``."""
    z, valid, edge = depth_masks(frame_depth(frame), noise)
    vj, uj = np.nonzero(valid)
    X = frame.camera.backproject(z)
    X_valid = X[vj, uj].astype(np.float64)
    rgb = np.ascontiguousarray(frame.rgb)
    depth = np.ascontiguousarray(np.where(valid, z, 0.0), dtype=np.float32)
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(rgb), o3d.geometry.Image(depth), depth_scale=1.0, depth_trunc=noise.max_depth,
        convert_rgb_to_intensity=True)
    view = depth_view(X, z, valid, edge, noise, device)
    return Measured(z, valid, edge, (vj, uj), X_valid, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), view,
                    projective_descriptors(view.X, frame.camera), rgbd)


class MeasuredCache:
    """The measurements of the last :data:`CACHED_FRAMES` frames asked for, by frame identity."""

    def __init__(self, noise: DepthNoise, device: Optional[torch.device | str] = None):
        self.noise = noise
        self.device = device
        self._entries: list[tuple[Frame, Measured]] = []  # most recently used last

    def get(self, frame: Frame) -> Measured:
        """The frame's measurements, computed on its first use."""
        for k, (f, m) in enumerate(self._entries):
            if f is frame:
                self._entries.append(self._entries.pop(k))
                return m
        m = measure(frame, self.noise, self.device)
        self._entries = self._entries[-(CACHED_FRAMES - 1):] + [(frame, m)]
        return m
