"""The rgbd prior's feature registration of a pair without a pose guess: SIFT keypoints with their
measured 3D points, mutual ratio-test matches of their RootSIFT descriptors, and a RANSAC SE(3)
(:func:`factors.align.ransac_umeyama`) of the matched points."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

from factors.align import ransac_umeyama
from gtsam_mamd.config import DepthNoise, RegistrationParams
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import DataError
from gtsam_mamd.prior.base import Encoding
from gtsam_mamd.prior.rgbd.depth import depth_masks, frame_depth, frame_name

#: Dimension of the SIFT descriptors.
SIFT_DIM = 128
#: The arrays of an encoding: what ``pair`` needs from a frame rebuilt from a submap.
ENCODING_ARRAYS = ("depth", "keypoints", "descriptors", "points")


@dataclass
class Registration:
    """A successful feature registration of the pair (i, j).

    Attributes:
        T_ij: (4, 4) float64 SE(3), camera j in camera i (``p_i = T_ij p_j``).
        matches: putative feature matches.
        inliers: RANSAC inliers among them.
        rmse: inlier RMSE, metres.
    """

    T_ij: np.ndarray
    matches: int
    inliers: int
    rmse: float


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """(M, 128) SIFT descriptors as float32 RootSIFT: L1-normalised, square-rooted, so unit L2."""
    d = np.asarray(descriptors, dtype=np.float32)
    return np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12))


def mutual_ratio_matches(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours of two unit-norm descriptor sets that pass Lowe's ratio test.

    Args:
        desc_a: (A, d), desc_b: (B, d) unit-norm float32 descriptors, B >= 2.

    Returns:
        indices (K,) into a and (K,) into b of the matches.
    """
    d2 = np.maximum(2.0 - 2.0 * desc_a @ desc_b.T, 0.0)  # squared distances of unit vectors
    nn = np.argmin(d2, axis=1)
    two = np.partition(d2, 1, axis=1)[:, :2]
    ia = np.arange(len(desc_a))
    keep = (np.argmin(d2, axis=0)[nn] == ia) & (two[:, 0] < ratio ** 2 * two[:, 1])
    return ia[keep], nn[keep]


def sift_encoding(sift: cv2.SIFT, frame: Frame, noise: DepthNoise, retrieval_tokens: int) -> Encoding:
    """The frame's SIFT keypoints (strongest first) on valid, non-edge depth, with their 3D points in
    the camera, and its first ``retrieval_tokens`` RootSIFT descriptors for retrieval.

    Raises:
        DataError: naming the frame, when its image is not (H, W, 3) uint8 or its depth does not fit.
    """
    depth = frame_depth(frame)
    rgb = np.asarray(frame.rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise DataError(f"{frame_name(frame)}: the rgbd prior needs an (H, W, 3) uint8 image, got {rgb.dtype} "
                        f"{rgb.shape}")
    keypoints, descriptors = sift.detectAndCompute(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), None)
    if descriptors is None or not keypoints:
        uv = np.zeros((0, 2), np.float32)
        desc = np.zeros((0, SIFT_DIM), np.uint8)
    else:
        order = np.argsort([-k.response for k in keypoints], kind="stable")
        uv = np.array([keypoints[k].pt for k in order], dtype=np.float32).reshape(-1, 2)
        desc = np.clip(np.rint(descriptors[order]), 0, 255).astype(np.uint8)
    retrieval = root_sift(desc[:retrieval_tokens]) if len(desc) else np.zeros((1, SIFT_DIM), np.float32)
    z, valid, edge = depth_masks(depth, noise)
    u = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, depth.shape[1] - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, depth.shape[0] - 1)
    ok = valid[v, u] & ~edge[v, u]
    uv = uv[ok]
    cam = frame.camera
    zk = z[v[ok], u[ok]].astype(np.float32)  # a keypoint's point: its sub-pixel ray at its pixel's depth
    points = np.stack([(uv[:, 0] - cam.cx) / cam.fx * zk, (uv[:, 1] - cam.cy) / cam.fy * zk, zk],
                      -1).astype(np.float32).reshape(-1, 3)
    return checked_encoding({"depth": depth, "keypoints": uv, "descriptors": desc[ok], "points": points}, retrieval)


def checked_encoding(arrays: dict[str, np.ndarray], retrieval: np.ndarray) -> Encoding:
    """An encoding from its arrays, checked: ``depth`` (H, W) float32 metres, ``keypoints`` (M, 2)
    float32 pixels (u, v), ``descriptors`` (M, 128) uint8 SIFT, ``points`` (M, 3) float32 in the
    camera; ``retrieval`` (T, 128) float32 RootSIFT.

    Raises:
        DataError: a missing array or inconsistent shapes, named.
    """
    for key in ENCODING_ARRAYS:
        if key not in arrays:
            raise DataError(f"rgbd encoding: missing array '{key}' (has {', '.join(sorted(arrays)) or 'none'})")
    depth, kp, desc, pts = (np.asarray(arrays[k]) for k in ENCODING_ARRAYS)
    m = len(kp)
    if depth.ndim != 2 or kp.shape != (m, 2) or desc.shape != (m, SIFT_DIM) or pts.shape != (m, 3):
        raise DataError(f"rgbd encoding: inconsistent arrays: depth {depth.shape}, keypoints {kp.shape}, "
                        f"descriptors {desc.shape}, points {pts.shape} (expected (H, W), (M, 2), "
                        f"(M, {SIFT_DIM}), (M, 3))")
    retrieval = np.asarray(retrieval, dtype=np.float32)
    if retrieval.ndim != 2 or retrieval.shape[1] != SIFT_DIM or len(retrieval) < 1:
        raise DataError(f"rgbd encoding: retrieval descriptors must be (T >= 1, {SIFT_DIM}), got {retrieval.shape}")
    arrays = {"depth": depth.astype(np.float32, copy=False), "keypoints": kp.astype(np.float32, copy=False),
              "descriptors": desc.astype(np.uint8, copy=False), "points": pts.astype(np.float32, copy=False)}
    return Encoding(arrays=arrays, retrieval=retrieval)


def register_encodings(a_i: dict[str, np.ndarray], a_j: dict[str, np.ndarray], params: RegistrationParams,
                       seed: int) -> Optional[Registration]:
    """Camera j in camera i from two encodings' arrays (:func:`sift_encoding`): mutual ratio-test
    matches, RANSAC SE(3) on their points, and a check that the inliers are not collinear; None when
    any step fails."""
    if len(a_i["points"]) < 3 or len(a_j["points"]) < 3:
        return None
    m_i, m_j = mutual_ratio_matches(root_sift(a_i["descriptors"]), root_sift(a_j["descriptors"]), params.ratio)
    if len(m_i) < max(params.min_inliers, 3):
        return None
    P_i = a_i["points"][m_i].astype(np.float64)
    P_j = a_j["points"][m_j].astype(np.float64)
    res = ransac_umeyama(P_j, P_i, params.inlier_rel, with_scale=False, iterations=params.iterations,
                         min_inliers=params.min_inliers, seed=seed, relative_threshold=True)
    if res is None or int(res.inliers.sum()) < params.min_inliers:
        return None
    spread = np.linalg.svd(P_i[res.inliers] - P_i[res.inliers].mean(axis=0), compute_uv=False)
    if spread[1] / np.sqrt(res.inliers.sum()) < params.min_spread:
        return None
    return Registration(res.T, len(m_i), int(res.inliers.sum()), res.rmse)
