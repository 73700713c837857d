"""The rgbd prior's dense alignment of a pair from a pose guess (Open3D's hybrid RGB-D odometry), and the
photometric and depth consistency that scores a pose hypothesis."""

from __future__ import annotations

from typing import Optional

import cv2
import numpy as np
import open3d as o3d

from factors import sim3
from gtsam_mamd.config import DenseAlignParams, DepthNoise
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.prior.rgbd.depth import depth_masks, frame_depth


def odometry_option(noise: DepthNoise, dense: DenseAlignParams) -> o3d.pipelines.odometry.OdometryOption:
    """Open3D's odometry settings: ``dense.iterations`` per pyramid level, the depth range of ``noise``."""
    return o3d.pipelines.odometry.OdometryOption(
        iteration_number_per_pyramid_level=o3d.utility.IntVector(list(dense.iterations)),
        depth_diff_max=dense.depth_diff_max, depth_min=noise.min_depth, depth_max=noise.max_depth)


def dense_refine(frame_i: Frame, frame_j: Frame, T_ij: np.ndarray, noise: DepthNoise, dense: DenseAlignParams,
                 option: o3d.pipelines.odometry.OdometryOption) -> Optional[np.ndarray]:
    """Dense RGB-D alignment of camera j in camera i from the guess ``T_ij`` (4, 4).

    Open3D's multi-scale odometry (photometric + depth terms, Gauss-Newton on SE(3)); the guess's
    scale, if any, is dropped. Returns the refined (4, 4) SE(3), or None when the two frames'
    cameras differ or fewer than ``dense.min_overlap`` of j's valid pixels correspond.
    """
    if frame_i.camera != frame_j.camera:
        return None
    cam = frame_i.camera
    intrinsic = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    R, t, _ = sim3.decompose(np.asarray(T_ij, dtype=np.float64))
    init = sim3.make(R, t)
    images = []
    for frame in (frame_j, frame_i):  # Open3D aligns source (j) to target (i): p_i = T p_j
        z, valid, _ = depth_masks(frame_depth(frame), noise)
        depth = np.ascontiguousarray(np.where(valid, z, 0.0), dtype=np.float32)
        images.append(o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(frame.rgb)), o3d.geometry.Image(depth), depth_scale=1.0,
            depth_trunc=noise.max_depth, convert_rgb_to_intensity=True))
        if frame is frame_j:
            n_valid = int(valid.sum())
    ok, T, info = o3d.pipelines.odometry.compute_rgbd_odometry(
        images[0], images[1], intrinsic, init, o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(), option)
    # the information matrix's translation block counts the correspondences at the final pose
    if not ok or n_valid == 0 or float(np.asarray(info)[5, 5]) < dense.min_overlap * n_valid:
        return None
    return np.asarray(T, dtype=np.float64)


def consistency(frame_i: Frame, frame_j: Frame, T_ij: np.ndarray, noise: DepthNoise, dense: DenseAlignParams) -> float:
    """Fraction of frame j's valid pixels that frame i confirms at the pose ``T_ij`` (4, 4).

    A pixel of j is confirmed when its point, moved into camera i, projects inside i's image
    onto a valid, non-edge depth within ``dense.consistency_rel`` of its own depth (and at
    least three sigma of the depth noise), with an intensity within ``dense.consistency_gray``
    (on [0, 1]) of i's after a global gain (the ratio of the two frames' median intensities
    there, for auto-exposure). The photometric test rejects the poses that slide along a
    plane, which depth alone accepts.
    """
    z_i, valid_i, edge_i = depth_masks(frame_depth(frame_i), noise)
    z_j, valid_j, _ = depth_masks(frame_depth(frame_j), noise)
    n_valid = int(valid_j.sum())
    if n_valid == 0:
        return 0.0
    cam = frame_i.camera
    vj, uj = np.nonzero(valid_j)
    X = frame_j.camera.backproject(z_j)[vj, uj].astype(np.float64)
    T = np.asarray(T_ij, dtype=np.float64)
    Y = X @ T[:3, :3].T + T[:3, 3]
    z = Y[:, 2]
    front = z > noise.min_depth
    zc = np.where(front, z, 1.0)
    u = np.rint(cam.fx * Y[:, 0] / zc + cam.cx).astype(np.int64)
    v = np.rint(cam.fy * Y[:, 1] / zc + cam.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    u, v, z, k = u[inside], v[inside], z[inside], np.nonzero(inside)[0]
    ok = valid_i[v, u] & ~edge_i[v, u]
    tol = np.maximum(dense.consistency_rel * z, 3.0 * noise.sigma(z))
    ok &= np.abs(z_i[v, u] - z) < tol
    if not ok.any():
        return 0.0
    g_i = cv2.cvtColor(np.asarray(frame_i.rgb), cv2.COLOR_RGB2GRAY)[v[ok], u[ok]].astype(np.float64) / 255.0
    g_j = cv2.cvtColor(np.asarray(frame_j.rgb), cv2.COLOR_RGB2GRAY)[vj[k[ok]], uj[k[ok]]].astype(np.float64) / 255.0
    gain = np.median(g_i) / max(float(np.median(g_j)), 1e-3)  # auto-exposure changes the brightness
    return float((np.abs(g_i - gain * g_j) < dense.consistency_gray).sum()) / n_valid
