"""Batched residual kernels of the dense factors, for numpy arrays or torch tensors.

These are the single implementation of the maths: the GTSAM factors, the frontend's tracker and
the keyframe graphs all call them. They run on numpy arrays (the numpy backend, no torch needed)
or on torch tensors of any float dtype and device (the torch backend), through the operations of
:mod:`factors.arrays`; the outputs have the type, dtype and device of the points.

Conventions: ``T_ij`` is our Sim(3) ``[[s R, t], [0, 1]]`` mapping camera-j points into camera i,
as a (4, 4) tensor or a batch (B, 4, 4) with points (B, N, 3). Jacobians are with respect to
GTSAM's right perturbation ``T_ij <- T_ij Exp(xi)``, ``xi = [omega, u, lambda]`` (7 columns),
so that they plug directly into GTSAM's optimisers. For a graph edge with poses ``T_wi``, ``T_wj``
and ``T_ij = T_wi^-1 T_wj``, the Jacobian w.r.t. key j is ``J`` and w.r.t. key i is
``-J Ad(T_ij^-1)``.
"""

from __future__ import annotations

from typing import Any, Optional

from . import arrays as xp
from .robust import irls_weight, rho

#: A numpy array or a torch tensor.
Array = Any


def _transform(T_ij: Array, X: Array) -> tuple[Array, Array]:
    """``P = s R X + t`` and the (.., 1, 3, 3) block ``s R`` broadcastable over (.., N, C, 3)."""
    sR = T_ij[..., :3, :3]
    t = T_ij[..., :3, 3]
    if T_ij.ndim == 2:
        return X @ sR.T + t, sR
    P = (X @ xp.swap(sR)) + t[..., None, :]
    return P, sR[..., None, :, :]


def _chain(D: Array, sR: Array, X: Array) -> Array:
    """Jacobian (.., N, C, 7) of residual rows with derivative ``D = de/dP`` (.., N, C, 3).

    Uses ``dP/dxi = s R [-[X]x, I, X]``: with ``a = D s R`` a row's blocks are
    ``[X x a, a, a . X]``.
    """
    A = D @ sR
    Xb = xp.broadcast_to(X[..., None, :], A)
    J = xp.empty(tuple(A.shape[:-1]) + (7,), A)
    J[..., 0:3] = xp.cross(Xb, A)
    J[..., 3:6] = A
    J[..., 6] = (A * Xb).sum(-1)
    return J


def ray_dist_residual(X_i: Array, X_j: Array, T_ij: Array,
                      jacobian: bool = True) -> tuple[Array, Optional[Array]]:
    """Uncalibrated ray + distance residual of MASt3R-SLAM (its ``tracker.py`` ``opt_pose_ray_dist_sim3``
    and the backend's ``gauss_newton_rays``; paper Eq. 6 plus the distance term).

    With ``P = T_ij X_j``: ``e = [psi(P) - psi(X_i), |P| - |X_i|]`` (prediction minus measurement).

    Args:
        X_i: (.., N, 3) measured points of keyframe i in camera i.
        X_j: (.., N, 3) matched points of keyframe j in camera j.
        T_ij: (4, 4) or (B, 4, 4) pose of camera j in camera i.
        jacobian: also return the Jacobian.

    Returns:
        e (.., N, 4) and J (.., N, 4, 7) w.r.t. the right perturbation of T_ij (or None).
    """
    T_ij = xp.as_like(T_ij, X_j)
    P, sR = _transform(T_ij, X_j)
    d = xp.norm(P)
    ray = P / d
    d_i = xp.norm(X_i)
    e = xp.cat([ray - X_i / d_i, d - d_i], -1)
    if not jacobian:
        return e, None
    D_ray = (xp.eye(3, P) - ray[..., :, None] * ray[..., None, :]) / d[..., None]
    D = xp.cat([D_ray, ray[..., None, :]], -2)
    return e, _chain(D, sR, X_j)


def pixel_logdepth_residual(X_j: Array, uv_i: Array, logz_i: Array, T_ij: Array, K: Array,
                            size: Optional[tuple[int, int]] = None, border: float = -10.0,
                            depth_eps: float = 1e-6, jacobian: bool = True
                            ) -> tuple[Array, Optional[Array], Array]:
    """Calibrated pixel + log-depth residual (MASt3R-SLAM's ``tracker.py``
    ``opt_pose_calib_sim3`` and the backend's ``gauss_newton_calib``).

    With ``P = T_ij X_j``: ``e = [fx Px/Pz + cx - u_i, fy Py/Pz + cy - v_i, log Pz - logz_i]``.

    Args:
        X_j: (.., N, 3) points of keyframe j in camera j.
        uv_i: (.., N, 2) measured pixels (u = column, v = row) in image i.
        logz_i: (.., N) measured log z-depth in camera i.
        T_ij: (4, 4) or (B, 4, 4) pose of camera j in camera i.
        K: (3, 3) intrinsics of image i at this resolution.
        size: (W, H) of image i for the border test, or None to skip it.
        border: a projection counts while ``b < u < W-1-b`` and ``b < v < H-1-b``; the default -10
            admits points up to 10 px outside the image.
        depth_eps: minimum predicted z-depth.

    Returns:
        e (.., N, 3), J (.., N, 3, 7) or None, and valid (.., N) bool: predicted depth above
        ``depth_eps`` and projection inside the border.
    """
    ns = xp.namespace(X_j)
    T_ij = xp.as_like(T_ij, X_j)
    K = xp.as_like(K, X_j)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P, sR = _transform(T_ij, X_j)
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    valid = z > depth_eps
    zs = ns.where(valid, z, ns.ones_like(z))
    inv_z = 1.0 / zs
    u = fx * x * inv_z + cx
    v = fy * y * inv_z + cy
    if size is not None:
        W, H = size
        valid = valid & (u > border) & (u < W - 1 - border) & (v > border) & (v < H - 1 - border)
    e = xp.stack([u - uv_i[..., 0], v - uv_i[..., 1], ns.log(zs) - logz_i], -1)
    valid = valid & ns.isfinite(e).all(-1)
    e = ns.where(valid[..., None], e, ns.zeros_like(e))
    if not jacobian:
        return e, None, valid
    zero = ns.zeros_like(z)
    D = xp.stack([
        xp.stack([fx * inv_z, zero, -fx * x * inv_z * inv_z], -1),
        xp.stack([zero, fy * inv_z, -fy * y * inv_z * inv_z], -1),
        xp.stack([zero, zero, inv_z], -1),
    ], -2)
    return e, _chain(D, sR, X_j), valid


def robust_cost(e: Array, sqrt_info: Array, k: float, loss: str = "huber") -> Array:
    """``sum rho(sqrt_info * e)`` over the last two dims: (.., N, C) -> (..)."""
    return rho(sqrt_info * e, k, loss).sum((-1, -2))


def normal_equations(e: Array, J: Array, sqrt_info: Array, k: float,
                     loss: str = "huber") -> tuple[Array, Array]:
    """IRLS-weighted Gram matrix of ``[J | e]`` and the robust cost, accumulated in float64.

    Whitens per component with ``sqrt_info`` (0 excludes a component), computes the IRLS weights
    ``w`` at this linearisation point, and returns ``G = [s J, s e]^T diag(w) [s J, s e]``:
    ``G[:7, :7]`` is the Gauss-Newton Hessian, ``G[:7, 7]`` the gradient and ``G[7, 7]`` the
    weighted squared error, so that ``sum w (s (e + J dx))^2 = [dx; 1]^T G [dx; 1]``.

    The residuals and Jacobians may be float32 (the per-pixel work), but the sum over N rows is
    always float64: with the default sigmas (ray 0.003 against distance 10) the 7x7 Hessian's
    condition number is close to float32's precision, and a float32 sum's rounding depends on the
    CPU's vector width, enough to make G indefinite on one CPU and not on another.

    Args:
        e: (.., N, C) residuals; J: (.., N, C, 7); sqrt_info: (.., N, C).

    Returns:
        G (.., 8, 8) float64 and the robust cost ``sum rho(s e)`` (..) float64.
    """
    b = xp.float64(sqrt_info * e)
    w = irls_weight(b, k, loss)
    A = xp.cat([xp.float64(sqrt_info[..., None]) * xp.float64(J), b[..., None]], -1)
    A = A.reshape(*A.shape[:-3], -1, 8)
    Aw = A * w.reshape(*w.shape[:-2], -1, 1)
    G = xp.swap(A) @ Aw
    return G, rho(b, k, loss).sum((-1, -2))
