"""IRLS Gauss-Newton on one Sim(3) pose, over the residual kernels of :mod:`factors.kernels`.

The tracker estimates ``T_kf``, the frame's camera in the keyframe's camera, from the dense
matches of the frame against its keyframe. Each iteration linearises the residuals at the
current pose, freezes the robust weights (IRLS), solves the 7x7 normal equations by Cholesky and
retracts on the right, ``T <- T Exp(xi)``, with GTSAM's tangent order; undamped, as MASt3R-SLAM.
With ``fix_scale`` (metric priors) the log-scale row and column are dropped: a 6x6 SE(3) solve
that keeps the initial scale. The relative-cost stopping test compares, by default, the IRLS cost
``1/2 sum w (s e)^2`` of successive linearisations, as MASt3R-SLAM's ``FrameTracker.solve`` and
``check_convergence`` do (``mast3r_slam/tracker.py``, ``nonlinear_optimizer.py``); ``stop_cost="robust"``
compares the true robust cost ``sum rho(s e)`` instead (docs/fidelity.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from factors import sim3
from factors.kernels import normal_equations, pixel_logdepth_residual, ray_dist_residual

#: Costs of the relative-cost stopping test: MASt3R-SLAM's IRLS cost, or the true robust cost.
STOP_COSTS = ("irls", "robust")

#: ``residual(T) -> (e (N, C), J (N, C, 7), sqrt_info (N, C))`` at the pose ``T`` (4, 4).
ResidualFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


@dataclass
class PoseSolveResult:
    """Outcome of :func:`solve_pose`.

    Attributes:
        T: (4, 4) float64 final pose.
        cost: cost (``stop_cost``) at the last linearisation point.
        iterations: Gauss-Newton iterations run.
        converged: a convergence test passed before ``max_iters``.
        ok: every normal-equation system was positive definite (False means tracking failed).
    """

    T: np.ndarray
    cost: float
    iterations: int
    converged: bool
    ok: bool


def solve_pose(residual: ResidualFn, T_init: np.ndarray, huber: float, max_iters: int = 50,
               rel_error: float = 1e-3, delta_norm: float = 1e-3, loss: str = "huber",
               dtype: torch.dtype = torch.float32, device: Optional[torch.device] = None,
               fix_scale: bool = False, stop_cost: str = "irls") -> PoseSolveResult:
    """Minimise ``sum rho(sqrt_info * e(T))`` over T by IRLS Gauss-Newton.

    ``fix_scale``: optimise rotation and translation only (the scale of ``T_init`` is kept).
    Stops when ``|cost - cost_prev| / cost_prev < rel_error`` or ``|xi| < delta_norm``, the cost
    being ``stop_cost`` (one of :data:`STOP_COSTS`) at each linearisation point.
    """
    if stop_cost not in STOP_COSTS:
        raise ValueError(f"unknown tracking.stop_cost '{stop_cost}'; choose one of {', '.join(STOP_COSTS)}")
    T = np.asarray(T_init, dtype=np.float64).copy()
    cost_prev: Optional[float] = None
    cost = float("nan")
    n = 6 if fix_scale else 7
    for it in range(1, max_iters + 1):
        e, J, s = residual(torch.as_tensor(T, dtype=dtype, device=device))
        G, c = normal_equations(e, J, s, huber, loss)
        G = G.double().cpu().numpy()
        cost = 0.5 * float(G[7, 7]) if stop_cost == "irls" else float(c)
        try:
            L = np.linalg.cholesky(G[:n, :n])
        except np.linalg.LinAlgError:
            return PoseSolveResult(T, cost, it, False, False)
        xi = np.zeros(7)
        xi[:n] = -np.linalg.solve(L.T, np.linalg.solve(L, G[:n, 7]))
        if not np.all(np.isfinite(xi)):
            return PoseSolveResult(T, cost, it, False, False)
        T = sim3.retract(T, xi)
        rel = abs(cost - cost_prev) / cost_prev if cost_prev else float("inf")
        if rel < rel_error or np.linalg.norm(xi) < delta_norm:
            return PoseSolveResult(T, cost, it, True, True)
        cost_prev = cost
    return PoseSolveResult(T, cost, max_iters, False, True)


def ray_residual_fn(X_k: torch.Tensor, X_f: torch.Tensor, sqrt_q: torch.Tensor, sigma_ray: float,
                    sigma_dist: float) -> ResidualFn:
    """Ray + distance residuals of frame points ``X_f`` (N, 3) against keyframe points ``X_k`` (N, 3).

    ``sqrt_q`` (N,) is ``sqrt(q)`` with 0 for excluded matches.
    """
    inv = torch.tensor([1 / sigma_ray] * 3 + [1 / sigma_dist], dtype=X_k.dtype, device=X_k.device)
    s = sqrt_q[:, None] * inv

    def residual(T: torch.Tensor):
        e, J = ray_dist_residual(X_k, X_f, T)
        return e, J, s

    return residual


def pixel_residual_fn(X_f: torch.Tensor, uv_k: torch.Tensor, logz_k: torch.Tensor, sqrt_q: torch.Tensor,
                      K: torch.Tensor, size: tuple[int, int], sigma_pixel: float, sigma_depth: float,
                      border: float, depth_eps: float) -> ResidualFn:
    """Pixel + log-depth residuals of frame points ``X_f`` (N, 3) against keyframe pixels ``uv_k``
    (N, 2) and log depths ``logz_k`` (N,), in the keyframe's image of intrinsics K and size (W, H)."""
    inv = torch.tensor([1 / sigma_pixel] * 2 + [1 / sigma_depth], dtype=X_f.dtype, device=X_f.device)
    s = sqrt_q[:, None] * inv

    def residual(T: torch.Tensor):
        e, J, valid = pixel_logdepth_residual(X_f, uv_k, logz_k, T, K, size, border, depth_eps)
        return e, J, s * valid[:, None]

    return residual
