"""Dense ray + distance factors between two Sim(3) keyframe poses (MASt3R-SLAM's uncalibrated residual)."""

from __future__ import annotations

from typing import Optional, Union

import numpy as np

from . import fast, inputs
from .dense_factor import DenseMatchFactor
from .residuals import DenseResiduals
from .kernels import ray_dist_residual


class RayResiduals(DenseResiduals):
    """Matches ``X_i <-> X_j`` and their sqrt-information, for :class:`RayFactor`."""

    rows = 4
    names = ("ray", "ray", "ray", "dist")
    arrays = ("X_i", "X_j", "sqrt_info")

    def __init__(self, keys, T_wi, X_i, X_j, q, sigma_ray, sigma_dist, huber, noise, loss, compress, weight,
                 effective_matches, dtype, device, backend):
        X_i = inputs.array("X_i", X_i, (-1, 3))
        X_j = inputs.array("X_j", X_j, (-1, 3))
        if len(X_i) != len(X_j):
            raise ValueError(f"X_i {X_i.shape} and X_j {X_j.shape} must have the same number of matches")
        if len(X_i) < 1:
            raise ValueError("a dense factor needs at least one match")
        q = inputs.confidences(q, len(X_i))
        used = q > 0
        inputs.finite_rows("X_i", X_i, used)
        inputs.finite_rows("X_j", X_j, used)
        sigma_dist, per_match = inputs.per_match_sigma("sigma_dist", sigma_dist, len(X_i))
        sigmas, loss, k = inputs.noise_and_loss(sigma_ray, sigma_dist, ("sigma_ray", "sigma_dist"), noise, loss,
                                                huber, self.rows, self.names)
        super().__init__(keys, T_wi, sigmas, loss, k, compress, *inputs.weight(weight, effective_matches, used),
                         dtype, device, backend)
        self.X_i = np.where(used[:, None], X_i, 1.0)
        self.X_j = np.where(used[:, None], X_j, 1.0)
        self.sqrt_info = inputs.sqrt_information(q, sigmas, per_match)
        self._unit_i: Optional[tuple[np.ndarray, np.ndarray]] = None

    def __getstate__(self) -> dict:
        state = super().__getstate__()
        state["_unit_i"] = None
        return state

    def kernel_residual(self, data, T_ij, jacobian):
        e, J = ray_dist_residual(data["X_i"], data["X_j"], T_ij, jacobian)
        return e, J, data["sqrt_info"]

    def fast_system(self, M, Ad, jacobian):
        if self._unit_i is None:
            d = np.maximum(np.linalg.norm(self.X_i, axis=1), 1e-12)
            self._unit_i = (np.ascontiguousarray(self.X_i / d[:, None]), d)
        Xu, d = self._unit_i
        return fast.ray_system(Xu, d, self.X_j, self.sqrt_info, M, Ad, self.k, self.loss_code, self.weight, jacobian)


class RayFactor(DenseMatchFactor):
    """Ray + distance residuals of N matches between keyframes i and j.

    Keys ``key_i``, ``key_j`` hold ``gtsam.Similarity3`` camera-to-world poses. With
    ``T_ij = T_wi^-1 T_wj`` and ``P = T_ij X_j``, each match contributes the 4 rows
    ``[psi(P) - psi(X_i), |P| - |X_i|]``, whitened by ``sqrt(q)/sigma_ray`` (3 ray rows) and
    ``sqrt(q)/sigma_dist`` (distance row), with the robust loss applied per row.

    Scale: rays do not see the relative scale. In GTSAM's ``s (R p + t)`` form, ``(s, t) -> (a s, a t)``
    leaves every ray unchanged; only the weak distance row (``sigma_dist = 10``) fixes it, so expect
    the relative scale to be far less certain than the rotation. Scale drift in a graph is
    corrected by loop edges (and the gauge fixes the first keyframe's scale).

    Args:
        key_i, key_j: the two integer pose keys (the anchor form :class:`AnchoredRayFactor` fixes i).
        X_i: (N, 3) points of keyframe i in camera i, matched row by row to
        X_j: (N, 3) points of keyframe j in camera j.
        q: (N,) match confidences >= 0, a scalar, or None for 1 (0 excludes a match; the points of
            an excluded match may be non-finite, any other non-finite value is an error).
        sigma_ray: ray noise (unit-vector units), or a ``gtsam.noiseModel`` of dimension 4
            (Diagonal/Isotropic, optionally Robust) giving the per-row sigmas (and loss);
        sigma_dist: distance noise (metres or prior units), or (N,) per match (a depth sensor's
            noise grows with range); the factor prints their median.
        huber: robust threshold in sigmas for a named loss.
        noise: a ``gtsam.noiseModel`` in place of ``sigma_ray``/``sigma_dist`` (keyword form).
        loss: ``"huber"`` (default, threshold ``huber``), ``"cauchy"``, ``"tukey"``, ``"geman_mcclure"``,
            ``"l2"``, or a ``gtsam.noiseModel.mEstimator`` (Huber, Cauchy, Tukey, GemanMcClure).
        compress: return the 8-row compressed system (default) instead of 4N rows.
        weight: factor-level multiplier (>= 0) of cost and information, or ``"auto"`` (default):
            the information of ``effective_matches`` independent matches,
            ``weight = min(1, effective_matches / matches with q > 0)``.
        effective_matches: for ``weight="auto"``; default ``factors.DEFAULT_EFFECTIVE_MATCHES`` (5).
        dtype, device: torch dtype and device for the torch kernels; None (default): numpy float64
            on the CPU.
        backend: ``"auto"`` (compiled kernels on CPU when numba is installed, else numpy, or torch
            for a torch dtype or device), ``"fast"``, ``"numpy"`` or ``"torch"``.
    """

    def __init__(self, key_i: int, key_j: int, X_i, X_j, q=None, sigma_ray=0.003, sigma_dist: float = 10.0,
                 huber: float = 1.345, *, noise=None, loss=None, compress: bool = True,
                 weight: Union[float, str] = "auto", effective_matches: Optional[float] = None, dtype=None,
                 device=None, backend: str = "auto"):
        keys = inputs.distinct_keys(("key_i", "key_j"), (key_i, key_j))
        super().__init__(RayResiduals(keys, None, X_i, X_j, q, sigma_ray, sigma_dist, huber, noise, loss, compress,
                                      weight, effective_matches, dtype, device, backend))


class AnchoredRayFactor(RayFactor):
    """:class:`RayFactor` with keyframe i fixed at the known pose ``T_wi``; one key, ``key_j``.

    ``T_wi`` is a (4, 4) camera-to-world Sim(3), a ``gtsam.Similarity3`` or a ``gtsam.Pose3``. For
    single-pose problems (tracking a frame j against a fixed keyframe i) and fixed anchors.
    """

    def __init__(self, key_j: int, T_wi, X_i, X_j, q=None, sigma_ray=0.003, sigma_dist: float = 10.0,
                 huber: float = 1.345, *, noise=None, loss=None, compress: bool = True,
                 weight: Union[float, str] = "auto", effective_matches: Optional[float] = None, dtype=None,
                 device=None, backend: str = "auto"):
        DenseMatchFactor.__init__(self, RayResiduals(
            [inputs.key("key_j", key_j)], inputs.pose("T_wi", T_wi), X_i, X_j, q, sigma_ray, sigma_dist, huber,
            noise, loss, compress, weight, effective_matches, dtype, device, backend))
