"""Batched residual kernels of the dense factors, in torch (any float dtype, any device).

These are the single implementation of the maths: the GTSAM factors, the frontend's tracker and
the keyframe graphs all call them.

Conventions: ``T_ij`` is our Sim(3) ``[[s R, t], [0, 1]]`` mapping camera-j points into camera i,
as a (4, 4) tensor or a batch (B, 4, 4) with points (B, N, 3). Jacobians are with respect to
GTSAM's right perturbation ``T_ij <- T_ij Exp(xi)``, ``xi = [omega, u, lambda]`` (7 columns),
so that they plug directly into GTSAM's optimisers. For a graph edge with poses ``T_wi``, ``T_wj``
and ``T_ij = T_wi^-1 T_wj``, the Jacobian w.r.t. key j is ``J`` and w.r.t. key i is
``-J Ad(T_ij^-1)``.
"""

from __future__ import annotations

from typing import Optional

import torch

from .robust import irls_weight, rho


def _as_pose(T: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(T, dtype=like.dtype, device=like.device)


def _transform(T_ij: torch.Tensor, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``P = s R X + t`` and the (.., 1, 3, 3) block ``s R`` broadcastable over (.., N, C, 3)."""
    sR = T_ij[..., :3, :3]
    t = T_ij[..., :3, 3]
    if T_ij.ndim == 2:
        return X @ sR.T + t, sR
    P = (X @ sR.transpose(-1, -2)) + t[..., None, :]
    return P, sR[..., None, :, :]


def _chain(D: torch.Tensor, sR: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """Jacobian (.., N, C, 7) of residual rows with derivative ``D = de/dP`` (.., N, C, 3).

    Uses ``dP/dxi = s R [-[X]x, I, X]``: with ``a = D s R`` a row's blocks are
    ``[X x a, a, a . X]``.
    """
    A = D @ sR
    Xb = X[..., None, :].expand_as(A)
    J = torch.empty(A.shape[:-1] + (7,), dtype=A.dtype, device=A.device)
    J[..., 0:3] = torch.linalg.cross(Xb, A, dim=-1)
    J[..., 3:6] = A
    J[..., 6] = (A * Xb).sum(-1)
    return J


def ray_dist_residual(X_i: torch.Tensor, X_j: torch.Tensor, T_ij: torch.Tensor,
                      jacobian: bool = True) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
    """Uncalibrated ray + distance residual of MASt3R-SLAM (spec §4.2, §8.2).

    With ``P = T_ij X_j``: ``e = [psi(P) - psi(X_i), |P| - |X_i|]`` (prediction minus measurement).

    Args:
        X_i: (.., N, 3) measured points of keyframe i in camera i.
        X_j: (.., N, 3) matched points of keyframe j in camera j.
        T_ij: (4, 4) or (B, 4, 4) pose of camera j in camera i.
        jacobian: also return the Jacobian.

    Returns:
        e (.., N, 4) and J (.., N, 4, 7) w.r.t. the right perturbation of T_ij (or None).
    """
    T_ij = _as_pose(T_ij, X_j)
    P, sR = _transform(T_ij, X_j)
    d = torch.linalg.norm(P, dim=-1, keepdim=True).clamp_min(1e-12)
    ray = P / d
    d_i = torch.linalg.norm(X_i, dim=-1, keepdim=True).clamp_min(1e-12)
    e = torch.cat([ray - X_i / d_i, d - d_i], dim=-1)
    if not jacobian:
        return e, None
    eye = torch.eye(3, dtype=P.dtype, device=P.device)
    D_ray = (eye - ray[..., :, None] * ray[..., None, :]) / d[..., None]
    D = torch.cat([D_ray, ray[..., None, :]], dim=-2)
    return e, _chain(D, sR, X_j)


def pixel_logdepth_residual(X_j: torch.Tensor, uv_i: torch.Tensor, logz_i: torch.Tensor,
                            T_ij: torch.Tensor, K: torch.Tensor, size: Optional[tuple[int, int]] = None,
                            border: float = -10.0, depth_eps: float = 1e-6, jacobian: bool = True
                            ) -> tuple[torch.Tensor, Optional[torch.Tensor], torch.Tensor]:
    """Calibrated pixel + log-depth residual (spec §4.3, §8.3).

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
    T_ij = _as_pose(T_ij, X_j)
    K = torch.as_tensor(K, dtype=X_j.dtype, device=X_j.device)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P, sR = _transform(T_ij, X_j)
    x, y, z = P.unbind(-1)
    valid = z > depth_eps
    zs = torch.where(valid, z, torch.ones_like(z))
    inv_z = 1.0 / zs
    u = fx * x * inv_z + cx
    v = fy * y * inv_z + cy
    if size is not None:
        W, H = size
        valid = valid & (u > border) & (u < W - 1 - border) & (v > border) & (v < H - 1 - border)
    e = torch.stack([u - uv_i[..., 0], v - uv_i[..., 1], torch.log(zs) - logz_i], dim=-1)
    valid = valid & torch.isfinite(e).all(-1)
    e = torch.where(valid[..., None], e, torch.zeros_like(e))
    if not jacobian:
        return e, None, valid
    zero = torch.zeros_like(z)
    D = torch.stack([
        torch.stack([fx * inv_z, zero, -fx * x * inv_z * inv_z], -1),
        torch.stack([zero, fy * inv_z, -fy * y * inv_z * inv_z], -1),
        torch.stack([zero, zero, inv_z], -1),
    ], dim=-2)
    return e, _chain(D, sR, X_j), valid


def robust_cost(e: torch.Tensor, sqrt_info: torch.Tensor, k: float, loss: str = "huber") -> torch.Tensor:
    """``sum rho(sqrt_info * e)`` over the last two dims: (.., N, C) -> (..)."""
    return rho(sqrt_info * e, k, loss).sum(dim=(-1, -2))


def normal_equations(e: torch.Tensor, J: torch.Tensor, sqrt_info: torch.Tensor, k: float,
                     loss: str = "huber") -> tuple[torch.Tensor, torch.Tensor]:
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
    b = (sqrt_info * e).double()
    w = irls_weight(b, k, loss)
    A = torch.cat([sqrt_info[..., None].double() * J.double(), b[..., None]], dim=-1)
    A = A.reshape(*A.shape[:-3], -1, 8)
    Aw = A * w.reshape(*w.shape[:-2], -1, 1)
    G = A.transpose(-1, -2) @ Aw
    return G, rho(b, k, loss).sum(dim=(-1, -2))
