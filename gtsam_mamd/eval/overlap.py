"""Ground-truth overlap of two RGB-D views: which surface points of one view the other sees."""

from __future__ import annotations

import numpy as np

from factors import sim3
from gtsam_mamd.data.camera import Camera


def depth_correspondence(depth_i: np.ndarray, T_wi: np.ndarray, camera_i: Camera, depth_j: np.ndarray,
                         T_wj: np.ndarray, camera_j: Camera, rel_tol: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of view j, the pixel of view i that sees its surface point, by ground truth.

    Returns:
        (H_j*W_j,) int64 pixel index into view i (row-major; 0 where not seen) and (H_j*W_j,) bool:
        the point is in front of i, inside its image, and i's depth there is within ``rel_tol`` of
        its depth.
    """
    X = camera_j.backproject(depth_j).reshape(-1, 3).astype(np.float64)
    has = depth_j.reshape(-1) > 0
    P = sim3.act(sim3.relative(T_wi, T_wj), X)
    z = P[:, 2]
    front = has & (z > 1e-3)
    zs = np.where(front, z, 1.0)
    u = np.round(P[:, 0] / zs * camera_i.fx + camera_i.cx)
    v = np.round(P[:, 1] / zs * camera_i.fy + camera_i.cy)
    inside = front & (u >= 0) & (u < camera_i.width) & (v >= 0) & (v < camera_i.height)
    m = np.where(inside, v * camera_i.width + u, 0).astype(np.int64)
    seen = inside & (np.abs(depth_i.reshape(-1)[m] - z) < rel_tol * np.abs(z))
    return m, seen


def depth_overlap(depth_i: np.ndarray, T_wi: np.ndarray, camera_i: Camera, depth_j: np.ndarray, T_wj: np.ndarray,
                  camera_j: Camera, rel_tol: float = 0.02) -> float:
    """Fraction of view j's pixels with depth whose point view i sees at a consistent depth.

    Args:
        depth_i, depth_j: (H, W) depth in metres, 0 where missing.
        T_wi, T_wj: (4, 4) camera-to-world poses of the views (ground truth).
        camera_i, camera_j: their pinhole cameras.
        rel_tol: a projected point is seen when view i's depth at its pixel is within ``rel_tol`` of its depth.
    """
    _, seen = depth_correspondence(depth_i, T_wi, camera_i, depth_j, T_wj, camera_j, rel_tol)
    return float(seen.sum()) / max(int((depth_j > 0).sum()), 1)
