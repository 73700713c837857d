"""Sim(3) in one convention: camera-to-world 4x4 matrices ``T = [[s R, t], [0, 1]]``.

A pose maps camera points to world points as ``p_w = s R p_c + t``. Composition is the matrix
product and ``T_ij = T_wi^-1 T_wj`` maps points of camera j into camera i.

``gtsam.Similarity3`` stores the same transform differently: it acts as ``p' = s (R p + t_g)``,
its matrix is ``[[R, t_g], [0, 1/s]]`` (ours divided by s), its tangent vector is
``xi = [omega, u, lambda]`` and it retracts on the right, ``T <- T Exp(xi)``. The functions here
convert exactly between the two (``t = s t_g``), so a user never handles GTSAM's form:
:func:`to_gtsam`, :func:`from_gtsam`, and :func:`exp`, :func:`retract`, :func:`log`,
:func:`adjoint`, which use GTSAM's tangent order and right retraction so that Jacobians computed
here match what GTSAM's optimisers apply.

Array functions accept numpy arrays or torch tensors of any float dtype and device, with any
leading batch shape.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np

from . import arrays

#: A numpy array or a torch tensor.
Array = Any
_is_torch = arrays.is_tensor


def make(R: np.ndarray, t: np.ndarray, s: float = 1.0) -> np.ndarray:
    """(4, 4) float64 pose from a rotation (3, 3), translation (3,) in metres and scale s > 0."""
    T = np.eye(4)
    T[:3, :3] = float(s) * np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def scale(T: Array) -> Array:
    """Scale s of (..., 4, 4) poses, as the cube root of det(s R); shape (...)."""
    A = T[..., :3, :3]
    if _is_torch(T):
        d = arrays.torch().linalg.det(A)
        return d.sign() * d.abs() ** (1.0 / 3.0)
    return np.cbrt(np.linalg.det(A))


def decompose(T: Array) -> tuple[Array, Array, Array]:
    """Split (..., 4, 4) poses into (R (..., 3, 3), t (..., 3), s (...))."""
    s = scale(T)
    R = T[..., :3, :3] / s[..., None, None]
    return R, T[..., :3, 3], s


def rotation_angle(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle in radians of the rotation between two (4, 4) Sim(3) poses, scale ignored."""
    R_a, R_b = decompose(T_a)[0], decompose(T_b)[0]
    return float(np.arccos(np.clip((np.trace(R_a.T @ R_b) - 1.0) / 2.0, -1.0, 1.0)))


def inverse(T: Array) -> Array:
    """Inverse of (..., 4, 4) poses: ``(s R, t)^-1 = (R^T / s, -R^T t / s)``."""
    sR = T[..., :3, :3]
    s2 = scale(T) ** 2
    if _is_torch(T):
        inv_sR = sR.transpose(-1, -2) / s2[..., None, None]
        out = arrays.torch().zeros_like(T)
        out[..., :3, :3] = inv_sR
        out[..., :3, 3] = -(inv_sR @ T[..., :3, 3:4])[..., 0]
    else:
        inv_sR = np.swapaxes(sR, -1, -2) / s2[..., None, None]
        out = np.zeros_like(T)
        out[..., :3, :3] = inv_sR
        out[..., :3, 3] = -(inv_sR @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def relative(T_wi: Array, T_wj: Array) -> Array:
    """``T_ij = T_wi^-1 T_wj``, camera j expressed in camera i."""
    return inverse(T_wi) @ T_wj


def act(T: Array, X: Array) -> Array:
    """Apply poses to points: ``s R X + t``.

    Args:
        T: (4, 4) pose, or (B..., 4, 4) poses applied to points (B..., M..., 3).
        X: (..., 3) points.

    Returns:
        (..., 3) transformed points, in X's dtype.
    """
    if _is_torch(X):
        T = arrays.as_like(T, X)
    else:
        T = np.asarray(T).astype(X.dtype, copy=False)
    A, t = T[..., :3, :3], T[..., :3, 3]
    if T.ndim == 2:
        return X @ A.T + t
    extra = X.ndim - T.ndim + 1
    if extra < 0 or tuple(X.shape[:T.ndim - 2]) != tuple(T.shape[:-2]):
        raise ValueError(f"act: points of shape {tuple(X.shape)} do not match poses {tuple(T.shape)}")
    shape = tuple(A.shape[:-2]) + (1,) * extra
    A = A.reshape(shape + (3, 3))
    t = t.reshape(shape + (3,))
    return (A @ X[..., None])[..., 0] + t


def psi(X: Array, eps: float = 1e-12) -> Array:
    """Unit rays ``X / |X|`` of (..., 3) points (0 stays 0)."""
    return X / arrays.norm(X, eps)


def to_gtsam(T: np.ndarray) -> gtsam.Similarity3:
    """Our (4, 4) pose as a ``gtsam.Similarity3`` acting identically on points."""
    T = np.asarray(T, dtype=np.float64)
    R, t, s = decompose(T)
    return gtsam.Similarity3(gtsam.Rot3(_nearest_rotation(R)), t / s, float(s))


def from_gtsam(S: gtsam.Similarity3) -> np.ndarray:
    """A ``gtsam.Similarity3`` as our (4, 4) pose (``t = s t_g``)."""
    M = S.matrix()
    return M / M[3, 3]


def exp(xi: np.ndarray) -> np.ndarray:
    """Sim(3) exponential of a GTSAM-ordered tangent ``[omega, u, lambda]`` (7,), as our (4, 4)."""
    return from_gtsam(gtsam.Similarity3.Expmap(np.asarray(xi, dtype=np.float64)))


def log(T: np.ndarray) -> np.ndarray:
    """GTSAM-ordered tangent ``[omega, u, lambda]`` (7,) of our (4, 4) pose."""
    return np.asarray(gtsam.Similarity3.Logmap(to_gtsam(T)))


def retract(T: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """GTSAM's retraction ``T Exp(xi)`` (right perturbation), as our (4, 4)."""
    return np.asarray(T, dtype=np.float64) @ exp(xi)


def adjoint(T: np.ndarray) -> np.ndarray:
    """(7, 7) adjoint in GTSAM's tangent order: ``T Exp(xi) T^-1 = Exp(Ad_T xi)``.

    Closed form (no SVD): with ``T = [[s R, t], [0, 1]]`` the blocks are
    ``[[R, 0, 0], [[t]x R, s R, -t], [0, 0, 1]]`` (GTSAM's ``Similarity3.AdjointMap`` with
    ``t = s t_g``).
    """
    T = np.asarray(T, dtype=np.float64)
    sR, t = T[:3, :3], T[:3, 3]
    R = sR / np.cbrt(np.linalg.det(sR))
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    Ad = np.zeros((7, 7))
    Ad[:3, :3] = R
    Ad[3:6, :3] = tx @ R
    Ad[3:6, 3:6] = sR
    Ad[3:6, 6] = -t
    Ad[6, 6] = 1.0
    return Ad


def to_tum(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TUM pose of our (4, 4): position t (3,) with the scale kept in it, and unit quaternion
    ``[qx, qy, qz, qw]`` (4,) of R, as MASt3R-SLAM writes trajectories."""
    R, t, _ = decompose(np.asarray(T, dtype=np.float64))
    q = gtsam.Rot3(_nearest_rotation(R)).toQuaternion().coeffs()
    return np.asarray(t, dtype=np.float64), np.asarray(q, dtype=np.float64)


def from_tum(t: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """Rigid (4, 4) pose from a TUM position (3,) and quaternion ``[qx, qy, qz, qw]`` (4,)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    R = gtsam.Rot3.Quaternion(w, x, y, z).matrix()
    return make(R, t, 1.0)


def _nearest_rotation(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
