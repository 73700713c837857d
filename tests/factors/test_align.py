"""Umeyama alignment and its RANSAC wrapper (``factors.align``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from factors import sim3
from factors.align import ransac_umeyama, umeyama, umeyama_batch


def _scene(seed: int, n: int, outliers: float, noise: float = 0.003):
    """Points src (N, 3), their images dst under a random SE(3), and the outlier mask."""
    rng = np.random.default_rng(seed)
    src = rng.uniform(-1, 1, (n, 3)) + [0, 0, 2.5]
    T = sim3.make(Rotation.random(random_state=seed).as_matrix(), rng.normal(size=3) * 0.3)
    dst = sim3.act(T, src) + rng.normal(size=(n, 3)) * noise
    bad = rng.random(n) < outliers
    dst[bad] = rng.uniform(-1, 1, (int(bad.sum()), 3)) + [0, 0, 2.5]
    return src, dst, T, bad


@pytest.mark.parametrize("with_scale", [True, False])
def test_umeyama_recovers_an_exact_transform(with_scale):
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    T = sim3.make(Rotation.random(random_state=1).as_matrix(), [0.3, -1.0, 2.0], 1.7 if with_scale else 1.0)
    np.testing.assert_allclose(umeyama(src, sim3.act(T, src), with_scale), T, atol=1e-12)


def test_umeyama_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(30, 3))
    dst = src * [1, 1, -1]  # a mirror: the best proper rotation is not the mirror itself
    R = sim3.decompose(umeyama(src, dst, False))[0]
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_batch_equals_one_by_one_with_weights():
    rng = np.random.default_rng(3)
    src, dst, w = rng.normal(size=(6, 40, 3)), rng.normal(size=(6, 40, 3)), rng.random((6, 40))
    for with_scale in (True, False):
        batch = umeyama_batch(src, dst, with_scale, w)
        for b in range(6):
            np.testing.assert_allclose(batch[b], umeyama(src[b], dst[b], with_scale, w[b]), rtol=0, atol=1e-12)


def _ransac_one_by_one(src, dst, threshold, iterations, min_inliers, seed):
    """The reference rule: samples in order, a strict ``>`` on the inlier count, then the refits."""
    rng = np.random.default_rng(seed)
    tol = threshold * np.linalg.norm(dst, axis=1)
    best, best_count = None, 0
    for _ in range(iterations):
        idx = rng.choice(len(src), 3, replace=False)
        a, b, c = src[idx]
        if np.linalg.norm(np.cross(b - a, c - a)) < 1e-9:
            continue
        inl = np.linalg.norm(sim3.act(umeyama(src[idx], dst[idx], False), src) - dst, axis=1) < tol
        if inl.sum() > best_count:
            best, best_count = inl, int(inl.sum())
    if best is None or best_count < min_inliers:
        return None
    for _ in range(3):
        inl = np.linalg.norm(sim3.act(umeyama(src[best], dst[best], False), src) - dst, axis=1) < tol
        if inl.sum() < 3:
            break
        best = inl
    return best


@pytest.mark.parametrize("seed", range(6))
def test_ransac_picks_the_first_best_sample_as_one_by_one(seed):
    n = [15, 40, 130, 400, 700, 1000][seed]
    src, dst, _, _ = _scene(seed, n, outliers=[0.1, 0.5, 0.8, 0.3, 0.6, 0.9][seed])
    res = ransac_umeyama(src, dst, 0.02, with_scale=False, iterations=300, min_inliers=6, seed=seed,
                         relative_threshold=True)
    ref = _ransac_one_by_one(src, dst, 0.02, 300, 6, seed)
    assert (res is None) == (ref is None)
    if res is not None:
        np.testing.assert_array_equal(res.inliers, ref)


def test_ransac_finds_the_transform_among_outliers():
    src, dst, T, bad = _scene(7, 600, outliers=0.6)
    res = ransac_umeyama(src, dst, 0.02, with_scale=False, iterations=500, min_inliers=12, seed=0,
                         relative_threshold=True)
    assert res is not None
    assert np.mean(res.inliers[~bad]) > 0.95 and np.mean(res.inliers[bad]) < 0.05
    assert np.abs(res.T - T).max() < 5e-3 and res.rmse < 0.01


def test_ransac_without_enough_points_or_inliers_returns_none():
    src, dst, _, _ = _scene(8, 40, outliers=1.0)
    assert ransac_umeyama(src[:2], dst[:2], 0.01) is None
    assert ransac_umeyama(src, dst, 0.001, iterations=50, min_inliers=20) is None
    collinear = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    assert ransac_umeyama(collinear, collinear, 0.01, iterations=20) is None
