"""Closed-form point-set alignment (Umeyama 1991) and a RANSAC wrapper, in our Sim(3) convention."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .sim3 import act

#: RANSAC hypotheses fitted and scored together (bounds the (chunk, N, 3) work arrays).
_RANSAC_CHUNK = 64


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
    w = None if weights is None else np.asarray(weights, dtype=np.float64)[None]
    return umeyama_batch(src[None], dst[None], with_scale, w)[0]


def umeyama_batch(src: np.ndarray, dst: np.ndarray, with_scale: bool = True,
                  weights: Optional[np.ndarray] = None) -> np.ndarray:
    """:func:`umeyama` of B point sets at once: src, dst (B, N, 3) float64, weights (B, N) or None;
    returns (B, 4, 4) float64 poses with ``dst[b] ~ T[b] * src[b]``."""
    B, N = src.shape[:2]
    w = np.ones((B, N)) if weights is None else weights
    w = w / w.sum(axis=1, keepdims=True)
    mu_s = (w[:, None, :] @ src)[:, 0]
    mu_d = (w[:, None, :] @ dst)[:, 0]
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    cov = np.swapaxes(xd * w[..., None], 1, 2) @ xs
    U, D, Vt = np.linalg.svd(cov)
    S = np.ones((B, 3))
    S[np.linalg.det(U) * np.linalg.det(Vt) < 0, 2] = -1.0
    R = (U * S[:, None, :]) @ Vt
    if with_scale:
        s = (D * S).sum(axis=1) / (w[:, None, :] @ np.sum(xs * xs, axis=2)[..., None])[:, 0, 0]
    else:
        s = np.ones(B)
    T = np.zeros((B, 4, 4))
    T[:, :3, :3] = s[:, None, None] * R
    T[:, :3, 3] = mu_d - s[:, None] * (R @ mu_s[..., None])[..., 0]
    T[:, 3, 3] = 1.0
    return T


def _distances(T: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(B, N) distances ``|dst_n - T_b src_n|`` of poses T (B, 4, 4) and points src, dst (N, 3), in
    elementwise operations (no reduction order to depend on the CPU)."""
    d2 = np.zeros((len(T), len(src)))
    e, term = np.empty_like(d2), np.empty_like(d2)
    for r in range(3):
        np.subtract(T[:, r, 3, None], dst[None, :, r], out=e)
        for c in range(3):
            np.multiply(T[:, r, c, None], src[None, :, c], out=term)
            e += term
        np.multiply(e, e, out=term)
        d2 += term
    return np.sqrt(d2, out=d2)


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

    The samples are drawn one by one from ``seed`` and fitted and scored in batches; the first
    sample with the most inliers wins.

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
    samples = np.array([rng.choice(n, 3, replace=False) for _ in range(iterations)], dtype=np.int64).reshape(-1, 3)
    a, b, c = (src[samples[:, k]] for k in range(3))
    samples = samples[np.linalg.norm(np.cross(b - a, c - a), axis=1) >= 1e-9]
    best: Optional[np.ndarray] = None
    best_count = 0
    for start in range(0, len(samples), _RANSAC_CHUNK):
        idx = samples[start:start + _RANSAC_CHUNK]
        T = umeyama_batch(src[idx], dst[idx], with_scale)
        inl = _distances(T, src, dst) < tol
        counts = inl.sum(axis=1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best, best_count = inl[k], int(counts[k])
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
