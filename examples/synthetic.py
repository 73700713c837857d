"""Synthetic dense matches for the examples: keyframes on a ring and noisy point matches between them."""

from __future__ import annotations

import gtsam
import numpy as np

from factors import sim3


def ring(n: int, radius: float = 2.0) -> list[np.ndarray]:
    """n camera-to-world (4, 4) poses on a circle, each turned by 360/n degrees about z."""
    poses = []
    for k in range(n):
        a = 2 * np.pi * k / n
        poses.append(sim3.make(gtsam.Rot3.Ypr(a, 0.0, 0.0).matrix(), [radius * np.cos(a), radius * np.sin(a), 0.0]))
    return poses


def matches(rng: np.random.Generator, T_ij: np.ndarray, n: int, noise: float = 1e-3, outliers: float = 0.05):
    """(X_i (n, 3), X_j (n, 3), q (n,)): points of camera j, the same points seen from camera i
    (``X_i = T_ij X_j`` plus noise in metres) with a fraction of wrong correspondences."""
    z = rng.uniform(1.0, 5.0, n)
    X_j = np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)) * z[:, None], z])
    X_i = sim3.act(T_ij, X_j) + rng.normal(size=(n, 3)) * noise
    bad = rng.choice(n, int(outliers * n), replace=False)
    X_i[bad] = X_i[rng.permutation(bad)]
    return X_i, X_j, rng.uniform(1.5, 3.0, n)


def perturbed(rng: np.random.Generator, poses, sigma: float = 0.02) -> gtsam.Values:
    """Initial values: the true poses (key k) moved by a random tangent step, the first one kept."""
    v = gtsam.Values()
    for k, T in enumerate(poses):
        v.insert(k, sim3.to_gtsam(T if k == 0 else sim3.retract(T, rng.normal(size=7) * sigma)))
    return v


def max_error(est: gtsam.Values, poses) -> float:
    """Largest ``|Log(T_true^-1 T_est)|`` over the keys 0..n-1 (rad and metres mixed, as GTSAM's tangent)."""
    return max(float(np.linalg.norm(sim3.log(sim3.inverse(T) @ sim3.from_gtsam(est.atSimilarity3(k)))))
               for k, T in enumerate(poses))
