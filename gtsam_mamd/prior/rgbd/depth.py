"""The rgbd prior's depth view: a frame's measured depth as a pointmap with MASt3R-scaled confidences.

A valid depth z (metres, ``min_depth < z < max_depth``) gets ``C = Q = C_floor + (C_max - C_floor) a /
sigma_z(z)``; a depth discontinuity ``C_edge``, ``Q_edge``; an invalid pixel ``C = 1``, ``Q = Q_invalid``,
its point placed :data:`~gtsam_mamd.config.FAR_DEPTH` along its ray (see :mod:`gtsam_mamd.prior.rgbd`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np
import torch

from gtsam_mamd.config import FAR_DEPTH, DepthNoise
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import DataError

#: Period (pixels) of the projective descriptors; their score falls monotonically out to half of it.
DESC_PERIOD = 64.0


@dataclass
class DepthView:
    """One frame's measured pointmap on the prior's device.

    Attributes:
        X: (H, W, 3) float32 points in the frame's camera, metres (holes at ``FAR_DEPTH``).
        C: (H, W) float32 point confidence (>= 1).
        Q: (H, W) float32 match confidence (> 0).
    """

    X: torch.Tensor
    C: torch.Tensor
    Q: torch.Tensor


def frame_name(frame: Frame) -> str:
    """How an error names the frame: its source file, else its index."""
    return frame.source or f"frame {frame.index}"


def frame_depth(frame: Frame) -> np.ndarray:
    """The frame's (H, W) float32 depth in metres (from its encoding when rebuilt from a submap).

    Raises:
        DataError: naming the frame, when it has no depth or one that does not fit its image.
    """
    if frame.encoding is not None and "depth" in frame.encoding.arrays:
        depth = frame.encoding.arrays["depth"]
    elif frame.depth is not None:
        depth = frame.depth
    else:
        raise DataError(f"{frame_name(frame)}: the rgbd prior needs depth, but this frame has none; "
                        "use an RGB-D sequence or --prior mast3r")
    depth = np.asarray(depth)
    if depth.shape != tuple(frame.shape) or depth.dtype.kind not in "fiu":
        raise DataError(f"{frame_name(frame)}: depth of shape {depth.shape} and dtype {depth.dtype} does not fit the "
                        f"{frame.shape[1]}x{frame.shape[0]} image (expected a float (H, W) map in metres)")
    return depth.astype(np.float32, copy=False)


def depth_masks(depth: np.ndarray, noise: DepthNoise) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(z, valid, edge)`` of an (H, W) depth map (metres): depth with holes at FAR_DEPTH, the validity
    and discontinuity masks (H, W)."""
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > noise.min_depth) & (depth < noise.max_depth)
    z = np.where(valid, depth, np.float32(FAR_DEPTH)).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    # the depth range over each pixel's *valid* 3x3 neighbours: holes (e.g. the one-pixel cracks
    # that reprojecting a sensor's depth leaves) do not make their neighbours edges
    z_max = cv2.dilate(np.where(valid, z, np.float32(0.0)), kernel)
    z_min = cv2.erode(z, kernel)
    edge = valid & (z_max - z_min > noise.edge_rel * z)
    return z, valid, edge


def depth_view(X: np.ndarray, z: np.ndarray, valid: np.ndarray, edge: np.ndarray, noise: DepthNoise,
               device: Optional[torch.device | str] = None) -> DepthView:
    """The measured pointmap ``X`` (H, W, 3) float32 (the camera's back-projection of the depth ``z``
    with its masks, :func:`depth_masks`) with its ``C`` and ``Q``, on ``device``."""
    C = noise.C_floor + (noise.C_max - noise.C_floor) * noise.a / noise.sigma(z.astype(np.float64))
    C = C.astype(np.float32)
    Q = np.where(valid, np.where(edge, noise.Q_edge, C), noise.Q_invalid).astype(np.float32)
    C = np.where(valid, np.where(edge, noise.C_edge, C), 1.0).astype(np.float32)
    return DepthView(torch.from_numpy(X).to(device), torch.from_numpy(C).to(device), torch.from_numpy(Q).to(device))


def projective_descriptors(X: torch.Tensor, camera: Camera) -> torch.Tensor:
    """(H, W, 4) unit descriptors of points (H, W, 3) in a camera: where they project in its image.

    ``[cos wu, sin wu, cos wv, sin wv] / sqrt(2)`` with ``w = 2 pi / DESC_PERIOD`` at the point's
    pixel ``(u, v)``, so two descriptors score ``(cos w du + cos w dv) / 2``: symmetric and
    decreasing in ``|du|, |dv|`` out to ``DESC_PERIOD / 2`` pixels. Matching refinement therefore
    moves each match to the frame pixel *nearest* to where the predicted point projects; the
    projective matcher alone floors its sub-pixel result, a systematic half-pixel bias that a
    metric prior's exact predictions would otherwise carry into every pose. Points at or behind
    the camera get the descriptor of a far-off pixel (finite, matching nothing nearby).
    """
    z = X[..., 2].clamp_min(1e-6)
    u = (camera.fx * X[..., 0] / z + camera.cx).clamp(-1e4, 1e4)
    v = (camera.fy * X[..., 1] / z + camera.cy).clamp(-1e4, 1e4)
    w = 2.0 * np.pi / DESC_PERIOD
    return torch.stack((torch.cos(w * u), torch.sin(w * u), torch.cos(w * v), torch.sin(w * v)), -1) / np.sqrt(2.0)
