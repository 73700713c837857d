"""IRLS Gauss-Newton on one Sim(3) pose, over the residual kernels of :mod:`factors.kernels`.

The tracker estimates ``T_kf``, the frame's camera in the keyframe's camera, from the dense
matches of the frame against its keyframe. Each iteration linearises the residuals at the
current pose, freezes the robust weights (IRLS), solves the 7x7 normal equations by Cholesky and
retracts on the right, ``T <- T Exp(xi)``, with GTSAM's tangent order; undamped, as MASt3R-SLAM,
unless the float64 system is not positive definite, when Levenberg damping takes its place.
With ``fix_scale`` (metric priors) the log-scale row and column are dropped: a 6x6 SE(3) solve
that keeps the initial scale.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from factors import sim3
from factors.kernels import normal_equations, pixel_logdepth_residual, ray_dist_residual, robust_cost

#: ``residual(T) -> (e (N, C), J (N, C, 7), sqrt_info (N, C))`` at the pose ``T`` (4, 4).
ResidualFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


#: Levenberg damping tried, in turn, when the Gauss-Newton Hessian H is not positive definite:
#: ``H + lambda (diag(H) + mean(diag(H)) I)``; the first that lowers the cost is taken.
DAMPING_STEPS = (1e-6, 1e-4, 1e-2, 1.0, 1e2)
#: A solve that did not converge and whose cost rose above the first linearisation's by more than
#: this fraction is a tracking loss: the data, not round-off, says the pose is not observable.
MAX_COST_RISE = 0.1


@dataclass
class PoseSolveResult:
    """Outcome of :func:`solve_pose`.

    Attributes:
        T: (4, 4) float64 final pose.
        cost: robust cost at the last linearisation point.
        iterations: Gauss-Newton iterations run.
        converged: a convergence test passed before ``max_iters``.
        ok: the pose was estimated; False only when the data gives no pose (no information in
            the matches, or a cost that rose instead of falling), see ``reason``.
        reason: why ``ok`` is False, or "".
        damped: iterations whose Hessian was not positive definite and that took a damped step.
    """

    T: np.ndarray
    cost: float
    iterations: int
    converged: bool
    ok: bool
    reason: str = ""
    damped: int = 0


def gauss_newton_step(G: np.ndarray, n: int, damping: float = 0.0) -> Optional[np.ndarray]:
    """The step ``xi`` (n,) minimising ``[xi; 1]^T G [xi; 1]`` over the first n tangent directions.

    Args:
        G: (8, 8) float64 normal equations of :func:`factors.kernels.normal_equations`.
        n: 7 (Sim(3)) or 6 (SE(3), the scale row dropped).
        damping: Levenberg's lambda (0: Gauss-Newton), relative to the diagonal of the Hessian.

    Returns:
        ``xi``, or None when the (damped) Hessian is not positive definite or has no information.
    """
    H, g = G[:n, :n], G[:n, 7]
    scale = float(np.mean(np.abs(np.diag(H))))
    if not np.isfinite(scale) or scale <= 0.0:
        return None
    H = H + damping * (np.diag(np.diag(H)) + scale * np.eye(n)) if damping else H
    try:
        L = np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return None
    xi = -np.linalg.solve(L.T, np.linalg.solve(L, g))
    return xi if np.all(np.isfinite(xi)) else None


def _padded(xi: np.ndarray) -> np.ndarray:
    out = np.zeros(7)
    out[:len(xi)] = xi
    return out


def solve_pose(residual: ResidualFn, T_init: np.ndarray, huber: float, max_iters: int = 50,
               rel_error: float = 1e-3, delta_norm: float = 1e-3, loss: str = "huber",
               dtype: torch.dtype = torch.float32, device: Optional[torch.device] = None,
               fix_scale: bool = False) -> PoseSolveResult:
    """Minimise ``sum rho(sqrt_info * e(T))`` over T by IRLS Gauss-Newton.

    ``fix_scale``: optimise rotation and translation only (the scale of ``T_init`` is kept).
    Stops when ``|cost - cost_prev| / cost_prev < rel_error`` or ``|xi| < delta_norm`` (spec §4.2).
    The residuals are evaluated in ``dtype``; the normal equations are float64. A system that is
    still not positive definite (ill-conditioned, so at round-off level) takes the first damped
    step of :data:`DAMPING_STEPS` that lowers the cost, and is counted in ``damped``; when none
    does, the pose is at a numerical minimum and the solve has converged. So an ill-conditioned
    system is never a failure by itself.
    """
    T = np.asarray(T_init, dtype=np.float64).copy()
    cost_first: Optional[float] = None
    cost_prev: Optional[float] = None
    cost = float("nan")
    damped = 0
    n = 6 if fix_scale else 7

    def cost_at(T_c: np.ndarray) -> float:
        e, _, s = residual(torch.as_tensor(T_c, dtype=dtype, device=device))
        return float(robust_cost(e.double(), s.double(), huber, loss))

    for it in range(1, max_iters + 1):
        e, J, s = residual(torch.as_tensor(T, dtype=dtype, device=device))
        G, c = normal_equations(e, J, s, huber, loss)
        G = G.cpu().numpy()
        cost = float(c)
        cost_first = cost if cost_first is None else cost_first
        xi = gauss_newton_step(G, n)
        if xi is None:
            if gauss_newton_step(G, n, DAMPING_STEPS[-1]) is None:
                return PoseSolveResult(T, cost, it, False, False, "no pose information in the matches", damped)
            damped += 1
            xi = next((x for x in (gauss_newton_step(G, n, lam) for lam in DAMPING_STEPS)
                       if x is not None and cost_at(sim3.retract(T, _padded(x))) <= cost), None)
            if xi is None:
                return PoseSolveResult(T, cost, it, True, True, "", damped)
        xi = _padded(xi)
        T = sim3.retract(T, xi)
        rel = abs(cost - cost_prev) / cost_prev if cost_prev else float("inf")
        if rel < rel_error or np.linalg.norm(xi) < delta_norm:
            return PoseSolveResult(T, cost, it, True, True, "", damped)
        cost_prev = cost
    if cost > (1.0 + MAX_COST_RISE) * cost_first:
        return PoseSolveResult(T, cost, max_iters, False, False,
                               f"cost rose from {cost_first:.4g} to {cost:.4g}", damped)
    return PoseSolveResult(T, cost, max_iters, False, True, "", damped)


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
