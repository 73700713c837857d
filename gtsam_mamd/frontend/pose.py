"""IRLS Gauss-Newton on one Sim(3) pose, over the residual kernels of :mod:`factors.kernels`.

The tracker estimates ``T_kf``, the frame's camera in the keyframe's camera, from the dense
matches of the frame against its keyframe. Each iteration linearises the residuals at the
current pose, freezes the robust weights (IRLS), solves the 7x7 normal equations by Cholesky and
retracts on the right, ``T <- T Exp(xi)``, with GTSAM's tangent order; undamped, as MASt3R-SLAM,
unless the float64 system is not positive definite, when Levenberg damping takes its place.
With ``fix_scale`` (metric priors) the log-scale row and column are dropped: a 6x6 SE(3) solve
that keeps the initial scale. The relative-cost stopping test compares, by default, the IRLS cost
``1/2 sum w (s e)^2`` of successive linearisations, as MASt3R-SLAM's ``FrameTracker.solve`` and
``check_convergence`` do (``mast3r_slam/tracker.py``, ``nonlinear_optimizer.py``); ``stop_cost="robust"``
compares the true robust cost ``sum rho(s e)`` instead (docs/fidelity.md).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import ModuleType
from typing import Callable, Optional, Union

import numpy as np
import torch

from factors import sim3
from factors.kernels import normal_equations, pixel_logdepth_residual, ray_dist_residual, robust_cost
from factors.robust import check_loss
from gtsam_mamd import kernels

#: Costs of the relative-cost stopping test: MASt3R-SLAM's IRLS cost, or the true robust cost.
STOP_COSTS = ("irls", "robust")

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
               fix_scale: bool = False, stop_cost: str = "irls") -> PoseSolveResult:
    """Minimise ``sum rho(sqrt_info * e(T))`` over T by IRLS Gauss-Newton.

    ``fix_scale``: optimise rotation and translation only (the scale of ``T_init`` is kept).
    ``max_iters`` 0: no step, ``T_init`` is returned as converged (the guess alone).
    Stops when ``|stop - stop_prev| / stop_prev < rel_error`` or ``|xi| < delta_norm``, ``stop``
    being the ``stop_cost`` (one of :data:`STOP_COSTS`) at each linearisation point.
    The residuals are evaluated in ``dtype``; the normal equations are float64. A system that is
    still not positive definite (ill-conditioned, so at round-off level) takes the first damped
    step of :data:`DAMPING_STEPS` that lowers the robust cost, and is counted in ``damped``; when
    none does, the pose is at a numerical minimum and the solve has converged. So an
    ill-conditioned system is never a failure by itself.
    """
    if stop_cost not in STOP_COSTS:
        raise ValueError(f"unknown tracking.stop_cost '{stop_cost}'; choose one of {', '.join(STOP_COSTS)}")
    T = np.asarray(T_init, dtype=np.float64).copy()
    cost_first: Optional[float] = None
    stop_prev: Optional[float] = None
    cost = float("nan")
    damped = 0
    n = 6 if fix_scale else 7
    if max_iters <= 0:
        return PoseSolveResult(T, cost, 0, True, True, "", damped)

    def cost_at(T_c: np.ndarray) -> float:
        if isinstance(residual, DenseResidual):
            return residual.gram(T_c, huber, loss, dtype, device)[1]
        e, _, s = residual(torch.as_tensor(T_c, dtype=dtype, device=device))
        return float(robust_cost(e.double(), s.double(), huber, loss))

    for it in range(1, max_iters + 1):
        if isinstance(residual, DenseResidual):
            G, cost = residual.gram(T, huber, loss, dtype, device)
        else:
            e, J, s = residual(torch.as_tensor(T, dtype=dtype, device=device))
            G, c = normal_equations(e, J, s, huber, loss)
            G, cost = G.cpu().numpy(), float(c)
        stop = 0.5 * float(G[7, 7]) if stop_cost == "irls" else cost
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
        rel = abs(stop - stop_prev) / stop_prev if stop_prev else float("inf")
        if rel < rel_error or np.linalg.norm(xi) < delta_norm:
            return PoseSolveResult(T, cost, it, True, True, "", damped)
        stop_prev = stop
    if cost > (1.0 + MAX_COST_RISE) * cost_first:
        return PoseSolveResult(T, cost, max_iters, False, False,
                               f"cost rose from {cost_first:.4g} to {cost:.4g}", damped)
    return PoseSolveResult(T, cost, max_iters, False, True, "", damped)


class DenseResidual(ABC):
    """A :data:`ResidualFn` over N matches that also gives its IRLS Gram matrix directly.

    Calling it returns the torch ``(e, J, sqrt_info)`` (the reference, any device);
    :meth:`gram` returns ``normal_equations`` of those as an (8, 8) float64 array and the cost,
    from the fused kernels of :mod:`gtsam_mamd.kernels.tracking` on CPU tensors when they are
    available (see :func:`gtsam_mamd.kernels.use_compiled`), else from the torch path.
    """

    @abstractmethod
    def __call__(self, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Torch residuals at the pose T (4, 4): e (N, C), J (N, C, 7), sqrt_info (N, C)."""

    @abstractmethod
    def _compiled_gram(self, compiled: ModuleType, T: np.ndarray, k: float, code: int) -> tuple[np.ndarray, float]:
        """The Gram and cost at T (float64 (4, 4)), loss ``code``, from the kernels of ``compiled``
        (:mod:`gtsam_mamd.kernels.tracking`)."""

    @abstractmethod
    def _tensors(self) -> tuple[torch.Tensor, ...]:
        """The input tensors (their device picks the path)."""

    def gram(self, T: np.ndarray, k: float, loss: str = "huber", dtype: torch.dtype = torch.float32,
             device: Optional[torch.device] = None) -> tuple[np.ndarray, float]:
        """(8, 8) float64 Gram of ``[s J | s e]`` and the robust cost at the pose T (4, 4)."""
        compiled = kernels.compiled("tracking", *self._tensors())
        if compiled is not None:
            check_loss(loss, k)
            with kernels.launch():
                G, cost = self._compiled_gram(compiled, np.ascontiguousarray(T, dtype=np.float64), float(k),
                                              kernels.LOSS_CODES[loss])
            return G, float(cost)
        e, J, s = self(torch.as_tensor(T, dtype=dtype, device=device))
        G, c = normal_equations(e, J, s, k, loss)
        return G.double().cpu().numpy(), float(c)


def _kernel_arrays(*tensors: torch.Tensor) -> tuple[np.ndarray, ...]:
    """C-contiguous numpy arrays of one dtype for the kernels: float64 when any tensor is float64,
    else float32 (the kernels convert float32 to float64 exactly, so no copy is made to widen)."""
    dtype = torch.float64 if any(t.dtype == torch.float64 for t in tensors) else torch.float32
    return tuple(t.detach().to(dtype).contiguous().numpy() for t in tensors)


def _whitening(sqrt_q: torch.Tensor, sigmas: list[float], last: Union[float, torch.Tensor]) -> torch.Tensor:
    """(N, rows) ``sqrt(q) / sigma`` of N matches: the first rows' sigmas, then the last row's, a number
    or (N,) per match (a depth sensor's noise)."""
    if not isinstance(last, torch.Tensor):  # a number: as the scalar sigmas, bit for bit
        return sqrt_q[:, None] * torch.tensor([1 / s for s in sigmas + [last]], dtype=sqrt_q.dtype,
                                              device=sqrt_q.device)
    inv = torch.tensor([1 / s for s in sigmas], dtype=sqrt_q.dtype, device=sqrt_q.device)
    return torch.cat([sqrt_q[:, None] * inv, (sqrt_q / last.to(sqrt_q.dtype))[:, None]], dim=1)


class RayResidual(DenseResidual):
    """Ray + distance residuals of frame points ``X_f`` (N, 3) against keyframe points ``X_k`` (N, 3);
    ``sqrt_q`` (N,) is ``sqrt(q)`` with 0 for excluded matches."""

    def __init__(self, X_k: torch.Tensor, X_f: torch.Tensor, sqrt_q: torch.Tensor, sigma_ray: float,
                 sigma_dist: Union[float, torch.Tensor]):
        self.X_k, self.X_f, self.s = X_k, X_f, _whitening(sqrt_q, [sigma_ray] * 3, sigma_dist)
        self._arrays: Optional[tuple[np.ndarray, ...]] = None

    def __call__(self, T: torch.Tensor):
        e, J = ray_dist_residual(self.X_k, self.X_f, T)
        return e, J, self.s

    def _tensors(self):
        return self.X_k, self.X_f, self.s

    def _compiled_gram(self, compiled, T, k, code):
        if self._arrays is None:  # once per solve: the keyframe's rays and distances, and the inputs
            X_k, X_f, s = _kernel_arrays(self.X_k, self.X_f, self.s)
            rays, dist = np.empty((len(X_k), 3)), np.empty(len(X_k))
            compiled.rays_and_distances(X_k, rays, dist)
            self._arrays = rays, dist, X_f, s
        return compiled.ray_dist_gram(*self._arrays, T, k, code)


class PixelResidual(DenseResidual):
    """Pixel + log-depth residuals of frame points ``X_f`` (N, 3) against keyframe pixels ``uv_k``
    (N, 2) and log depths ``logz_k`` (N,), in the keyframe's image of intrinsics K and size (W, H)."""

    def __init__(self, X_f: torch.Tensor, uv_k: torch.Tensor, logz_k: torch.Tensor, sqrt_q: torch.Tensor,
                 K: torch.Tensor, size: tuple[int, int], sigma_pixel: float, sigma_depth: Union[float, torch.Tensor],
                 border: float, depth_eps: float):
        self.X_f, self.uv_k, self.logz_k = X_f, uv_k, logz_k
        self.s = _whitening(sqrt_q, [sigma_pixel] * 2, sigma_depth)
        self.K, self.size, self.border, self.depth_eps = K, size, border, depth_eps
        self._arrays: Optional[tuple[np.ndarray, ...]] = None

    def __call__(self, T: torch.Tensor):
        e, J, valid = pixel_logdepth_residual(self.X_f, self.uv_k, self.logz_k, T, self.K, self.size, self.border,
                                              self.depth_eps)
        return e, J, self.s * valid[:, None]

    def _tensors(self):
        return self.X_f, self.uv_k, self.logz_k, self.s

    def _compiled_gram(self, compiled, T, k, code):
        K = np.asarray(torch.as_tensor(self.K).detach().cpu(), dtype=np.float64)
        W, H = self.size if self.size is not None else (0, 0)
        if self._arrays is None:
            self._arrays = _kernel_arrays(self.X_f, self.uv_k, self.logz_k, self.s)
        return compiled.pixel_logdepth_gram(*self._arrays, T, K, int(W), int(H), self.size is not None,
                                            float(self.border), float(self.depth_eps), k, code)


#: The names the tracker and tests have used for these residuals.
ray_residual_fn = RayResidual
pixel_residual_fn = PixelResidual
