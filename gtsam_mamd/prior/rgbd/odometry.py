"""The rgbd prior's dense alignment of a pair from a pose guess (Open3D's hybrid RGB-D odometry), and the
photometric and depth consistency that scores a pose hypothesis."""

from __future__ import annotations

from typing import Optional

import numpy as np
import open3d as o3d

from factors import sim3
from gtsam_mamd.config import DenseAlignParams, DepthNoise
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.prior.rgbd.measured import Measured


#: Open3D's odometry sums its normal equations in an order that varies from call to call, even on one
#: thread (two runs' poses differ by about 1e-15). The refined pose is snapped to this grid (its
#: quaternion, and its translation in metres), so that a pair's refinement, and every decision the
#: pipeline takes after it, is the same in every run.
SNAP = 2.0 ** -26


def snapped(T: np.ndarray) -> np.ndarray:
    """The rigid (4, 4) pose ``T`` with its unit quaternion and translation rounded to :data:`SNAP`."""
    t, q = sim3.to_tum(T)
    q = np.round(q / SNAP) * SNAP
    return sim3.from_tum(np.round(t / SNAP) * SNAP, q / np.linalg.norm(q))


def odometry_option(noise: DepthNoise, dense: DenseAlignParams) -> o3d.pipelines.odometry.OdometryOption:
    """Open3D's odometry settings: ``dense.iterations`` per pyramid level, the depth range of ``noise``."""
    return o3d.pipelines.odometry.OdometryOption(
        iteration_number_per_pyramid_level=o3d.utility.IntVector(list(dense.iterations)),
        depth_diff_max=dense.depth_diff_max, depth_min=noise.min_depth, depth_max=noise.max_depth)


def dense_refine(m_i: Measured, m_j: Measured, camera: Camera, T_ij: np.ndarray, dense: DenseAlignParams,
                 option: o3d.pipelines.odometry.OdometryOption) -> Optional[np.ndarray]:
    """Dense RGB-D alignment of camera j in camera i from the guess ``T_ij`` (4, 4), both frames seen by
    ``camera`` (their measurements ``m_i``, ``m_j``).

    Open3D's multi-scale odometry (photometric + depth terms, Gauss-Newton on SE(3)); the guess's
    scale, if any, is dropped. Returns the refined (4, 4) SE(3) (:func:`snapped`), or None when fewer than
    ``dense.min_overlap`` of j's valid pixels correspond.
    """
    intrinsic = o3d.camera.PinholeCameraIntrinsic(camera.width, camera.height, camera.fx, camera.fy, camera.cx,
                                                  camera.cy)
    R, t, _ = sim3.decompose(np.asarray(T_ij, dtype=np.float64))
    # Open3D aligns source (j) to target (i): p_i = T p_j
    ok, T, info = o3d.pipelines.odometry.compute_rgbd_odometry(
        m_j.rgbd, m_i.rgbd, intrinsic, sim3.make(R, t), o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(),
        option)
    n_valid = len(m_j.X_valid)
    # the information matrix's translation block counts the correspondences at the final pose
    if not ok or n_valid == 0 or float(np.asarray(info)[5, 5]) < dense.min_overlap * n_valid:
        return None
    return snapped(np.asarray(T, dtype=np.float64))


def consistency(m_i: Measured, m_j: Measured, camera_i: Camera, T_ij: np.ndarray, noise: DepthNoise,
                dense: DenseAlignParams) -> float:
    """Fraction of frame j's valid pixels that frame i (seen by ``camera_i``) confirms at the pose ``T_ij`` (4, 4).

    A pixel of j is confirmed when its point, moved into camera i, projects inside i's image
    onto a valid, non-edge depth within ``dense.consistency_rel`` of its own depth (and at
    least three sigma of the depth noise), with an intensity within ``dense.consistency_gray``
    (on [0, 1]) of i's after a global gain (the ratio of the two frames' median intensities
    there, for auto-exposure). The photometric test rejects the poses that slide along a
    plane, which depth alone accepts.
    """
    n_valid = len(m_j.X_valid)
    if n_valid == 0:
        return 0.0
    cam, T = camera_i, np.asarray(T_ij, dtype=np.float64)
    Y = m_j.X_valid @ T[:3, :3].T + T[:3, 3]
    z = Y[:, 2]
    front = z > noise.min_depth
    zc = np.where(front, z, 1.0)
    u = np.rint(cam.fx * Y[:, 0] / zc + cam.cx).astype(np.int64)
    v = np.rint(cam.fy * Y[:, 1] / zc + cam.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    u, v, z, k = u[inside], v[inside], z[inside], np.nonzero(inside)[0]
    ok = m_i.valid[v, u] & ~m_i.edge[v, u]
    tol = np.maximum(dense.consistency_rel * z, 3.0 * noise.sigma(z))
    ok &= np.abs(m_i.z[v, u] - z) < tol
    if not ok.any():
        return 0.0
    vj, uj = m_j.vu
    g_i = m_i.gray[v[ok], u[ok]].astype(np.float64) / 255.0
    g_j = m_j.gray[vj[k[ok]], uj[k[ok]]].astype(np.float64) / 255.0
    gain = np.median(g_i) / max(float(np.median(g_j)), 1e-3)  # auto-exposure changes the brightness
    return float((np.abs(g_i - gain * g_j) < dense.consistency_gray).sum()) / n_valid
