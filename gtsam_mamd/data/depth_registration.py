"""Depth-to-colour registration: a depth image taken by its own camera, reprojected into the colour camera.

Sensors whose raw streams are not registered (Kinect v1 raw data, many time-of-flight modules)
have a depth camera with its own intrinsics, image size and pose. Every valid depth pixel is
back-projected by the depth camera, moved into the colour camera (``p_c = T_cd p_d``), projected
by the colour camera and written to the nearest colour pixel; where several land on one pixel the
nearest to the camera wins (a z-buffer), so a foreground surface is never seen through. Colour
pixels that no depth pixel reaches stay 0 (invalid), as in the sensors' own registered output.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtsam_mamd.data.camera import Camera


@dataclass(frozen=True)
class DepthToColour:
    """The depth camera of an unregistered RGB-D pair.

    Attributes:
        K_depth: (3, 3) intrinsics of the depth camera, pixels of the depth image.
        T_cd: (4, 4) rigid pose of the depth camera in the colour camera (``p_c = T_cd p_d``), metres.
    """

    K_depth: np.ndarray
    T_cd: np.ndarray


def register_depth(depth: np.ndarray, reg: DepthToColour, K_colour: np.ndarray, shape: tuple[int, int]
                   ) -> np.ndarray:
    """The (H, W) = ``shape`` float32 depth (metres, 0 where invalid) of the colour camera ``K_colour``
    (3, 3) from an (H_d, W_d) depth image of the depth camera ``reg`` (metres, 0 or non-finite invalid):
    z-buffered nearest-pixel reprojection."""
    H, W = shape
    valid = np.isfinite(depth) & (depth > 0)
    depth_camera = Camera.from_K(reg.K_depth, depth.shape[1], depth.shape[0])
    P = depth_camera.backproject(np.where(valid, depth, 0.0))[valid].astype(np.float64)
    T = np.asarray(reg.T_cd, dtype=np.float64)
    Q = P @ T[:3, :3].T + T[:3, 3]
    zc = Q[:, 2]
    front = zc > 0
    Q, zc = Q[front], zc[front]
    K_c = np.asarray(K_colour, dtype=np.float64)
    uc = np.rint(K_c[0, 0] * Q[:, 0] / zc + K_c[0, 2]).astype(np.int64)
    vc = np.rint(K_c[1, 1] * Q[:, 1] / zc + K_c[1, 2]).astype(np.int64)
    inside = (uc >= 0) & (uc < W) & (vc >= 0) & (vc < H)
    uc, vc, zc = uc[inside], vc[inside], zc[inside]
    out = np.full(H * W, np.inf)
    np.minimum.at(out, vc * W + uc, zc)
    out[~np.isfinite(out)] = 0.0
    return out.reshape(H, W).astype(np.float32)
