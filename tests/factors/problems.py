"""Synthetic match problems shared by the factor tests."""

from __future__ import annotations

import gtsam
import numpy as np

from factors import sim3


def random_pose(rng: np.random.Generator, scale_range=(0.2, 5.0), trans: float = 1.0) -> np.ndarray:
    """A random (4, 4) Sim(3) with scale drawn log-uniformly from scale_range."""
    R = gtsam.Rot3.Expmap(rng.normal(size=3)).matrix()
    s = float(np.exp(rng.uniform(np.log(scale_range[0]), np.log(scale_range[1]))))
    return sim3.make(R, rng.normal(size=3) * trans, s)


def points_in_front(rng: np.random.Generator, n: int, depth=(1.0, 5.0)) -> np.ndarray:
    """(n, 3) points in a camera's field of view, z in ``depth``."""
    z = rng.uniform(*depth, n)
    xy = rng.uniform(-0.6, 0.6, (n, 2)) * z[:, None]
    return np.column_stack([xy, z])


def make_matches(rng, T_ij, n=2000, noise=1e-3, outlier_frac=0.0):
    """Matches ``X_i ~ T_ij X_j`` with isotropic point noise and a fraction of wrong correspondences."""
    X_j = points_in_front(rng, n)
    X_i = sim3.act(T_ij, X_j) + rng.normal(size=(n, 3)) * noise
    n_out = int(round(outlier_frac * n))
    if n_out:
        # Gross outliers are wrong correspondences: another scene point of image i.
        bad = rng.choice(n, n_out, replace=False)
        X_i[bad] = X_i[rng.permutation(bad)]
    q = rng.uniform(1.5, 3.0, n)
    return X_i, X_j, q


def ring_poses(n: int, radius: float = 2.0) -> list[np.ndarray]:
    """n camera-to-world poses on a circle in the xy-plane, turning about z."""
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        out.append(sim3.make(gtsam.Rot3.Ypr(a, 0.0, 0.0).matrix(), [radius * np.cos(a), radius * np.sin(a), 0.0]))
    return out


def pose_errors(est: gtsam.Values, poses) -> np.ndarray:
    """Per-key norm of the tangent error ``Log(T_true^-1 T_est)`` (keys 0..n-1)."""
    return np.array([np.linalg.norm(sim3.log(sim3.inverse(T) @ sim3.from_gtsam(est.atSimilarity3(k))))
                     for k, T in enumerate(poses)])
