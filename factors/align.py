"""Closed-form point-set alignment (Umeyama 1991) and a RANSAC wrapper, in our Sim(3) convention."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .sim3 import act, make


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True,
            weights: Optional[np.ndarray] = None) -> np.ndarray:
    """The (4, 4) Sim(3) (or SE(3) when ``with_scale`` is false) that maps src onto dst.

    Minimises ``sum_n w_n |dst_n - (s R src_n + t)|^2``.

    Args:
        src, dst: (N, 3) corresponding points, N >= 3 and not collinear.
        weights: optional (N,) non-negative weights.

    Returns:
        (4, 4) float64 ``T`` with ``dst ~ T * src``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"umeyama needs two (N>=3, 3) arrays, got {src.shape} and {dst.shape}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mu_s = w @ src
    mu_d = w @ dst
    xs = src - mu_s
    xd = dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / (w @ np.sum(xs * xs, axis=1))) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return make(R, t, s)


@dataclass
class RansacResult:
    """A robust alignment: the pose, the inlier mask (N,) and the inlier RMSE in dst units."""

    T: np.ndarray
    inliers: np.ndarray
    rmse: float


def ransac_umeyama(src: np.ndarray, dst: np.ndarray, threshold: float, with_scale: bool = True,
                   iterations: int = 200, min_inliers: int = 3, seed: int = 0,
                   relative_threshold: bool = False) -> Optional[RansacResult]:
    """Umeyama inside RANSAC over 3-point samples, refitted on the best inlier set.

    Args:
        src, dst: (N, 3) putative correspondences.
        threshold: inlier distance ``|dst - T src|`` in dst units; with ``relative_threshold`` it
            is a fraction of ``|dst|`` (for pointmaps whose error grows with depth).
        iterations: number of minimal samples.
        min_inliers: fewest inliers for a valid model.
        seed: RNG seed, so results are reproducible.

    Returns:
        The best model, or None when no sample reaches ``min_inliers``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    n = len(src)
    if n < 3:
        return None
    rng = np.random.default_rng(seed)
    tol = threshold * np.linalg.norm(dst, axis=1) if relative_threshold else np.full(n, threshold)
    best: Optional[np.ndarray] = None
    best_count = 0
    for _ in range(iterations):
        idx = rng.choice(n, 3, replace=False)
        a, b, c = src[idx]
        if np.linalg.norm(np.cross(b - a, c - a)) < 1e-9:
            continue
        T = umeyama(src[idx], dst[idx], with_scale)
        inl = np.linalg.norm(act(T, src) - dst, axis=1) < tol
        count = int(inl.sum())
        if count > best_count:
            best, best_count = inl, count
    if best is None or best_count < max(min_inliers, 3):
        return None
    for _ in range(3):
        T = umeyama(src[best], dst[best], with_scale)
        inl = np.linalg.norm(act(T, src) - dst, axis=1) < tol
        if inl.sum() < 3:
            break
        best = inl
    T = umeyama(src[best], dst[best], with_scale)
    err = np.linalg.norm(act(T, src[best]) - dst[best], axis=1)
    return RansacResult(T=T, inliers=best, rmse=float(np.sqrt(np.mean(err ** 2))))
