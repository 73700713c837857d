"""Dense pixel + log-depth factors between two Sim(3) keyframe poses (MASt3R-SLAM's calibrated residual)."""

from __future__ import annotations

from typing import Optional, Union

import numpy as np

from . import fast, inputs
from .dense_factor import DenseMatchFactor
from .residuals import DenseResiduals
from .kernels import pixel_logdepth_residual


class PixelDepthResiduals(DenseResiduals):
    """Points ``X_j``, matched pixels and log-depths of keyframe i, for :class:`PixelDepthFactor`."""

    rows = 3
    names = ("u", "v", "logz")
    arrays = ("X_j", "uv_i", "logz_i", "sqrt_info")
    params = ("K", "size", "border", "depth_eps")
    masks_at_evaluation = True

    def __init__(self, keys, T_wi, X_j, uv_i, logz_i, q, K, sigma_pixel, sigma_depth, huber, border, size,
                 depth_eps, noise, loss, compress, weight, effective_matches, dtype, device, backend):
        X_j = inputs.array("X_j", X_j, (-1, 3))
        uv_i = inputs.array("uv_i", uv_i, (-1, 2))
        logz_i = inputs.array("logz_i", logz_i, (-1,))
        if not (len(X_j) == len(uv_i) == len(logz_i)):
            raise ValueError(f"X_j {X_j.shape}, uv_i {uv_i.shape} and logz_i {logz_i.shape} must have the same "
                             f"number of matches")
        if len(X_j) < 1:
            raise ValueError("a dense factor needs at least one match")
        q = inputs.confidences(q, len(X_j))
        used = q > 0
        for name, a in (("X_j", X_j), ("uv_i", uv_i), ("logz_i", logz_i)):
            inputs.finite_rows(name, a, used)
        sigma_depth, per_match = inputs.per_match_sigma("sigma_depth", sigma_depth, len(X_j))
        sigmas, loss, k = inputs.noise_and_loss(sigma_pixel, sigma_depth, ("sigma_pixel", "sigma_depth"), noise,
                                                loss, huber, self.rows, self.names)
        super().__init__(keys, T_wi, sigmas, loss, k, compress, *inputs.weight(weight, effective_matches, used),
                         dtype, device, backend)
        self.X_j = np.where(used[:, None], X_j, 1.0)
        self.uv_i = np.where(used[:, None], uv_i, 0.0)
        self.logz_i = np.where(used, logz_i, 0.0)
        self.sqrt_info = inputs.sqrt_information(q, sigmas, per_match)
        self.K = inputs.intrinsics(K)
        self.size = inputs.image_size(size)
        self.border = inputs.number("border", border)
        self.depth_eps = inputs.number("depth_eps", depth_eps)
        self._cam: Optional[np.ndarray] = None

    def kernel_residual(self, data, T_ij, jacobian):
        e, J, valid = pixel_logdepth_residual(data["X_j"], data["uv_i"], data["logz_i"], T_ij, self.K, self.size,
                                              self.border, self.depth_eps, jacobian)
        return e, J, data["sqrt_info"] * valid[:, None]

    def fast_system(self, M, Ad, jacobian):
        if self._cam is None:
            K, size = self.K, self.size
            W, H = size if size is not None else (0, 0)
            self._cam = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], W, H, self.border, self.depth_eps,
                                  float(size is not None)])
        return fast.pixel_system(self.X_j, self.uv_i, self.logz_i, self.sqrt_info, M, self._cam, Ad, self.k,
                                 self.loss_code, self.weight, jacobian)


class PixelDepthFactor(DenseMatchFactor):
    """Pixel + log-depth residuals of N matches of keyframe j projected into keyframe i.

    With ``T_ij = T_wi^-1 T_wj`` and ``P = T_ij X_j``, each match contributes the 3 rows
    ``[fx Px/Pz + cx - u_i, fy Py/Pz + cy - v_i, log Pz - logz_i]``, whitened by
    ``sqrt(q)/sigma_pixel`` (pixels) and ``sqrt(q)/sigma_depth`` (log depth), robust per row.

    Exclusion: at every evaluation (each linearisation and each error call) a match whose predicted
    depth ``Pz`` is at most ``depth_eps``, or whose projection falls outside the image shrunk by
    ``border`` pixels (``border < u < W-1-border``; the default -10 admits 10 px outside), gets zero
    weight in that evaluation. The set of active matches can therefore change between iterations,
    as in MASt3R-SLAM. The border test needs the image ``size``; without it only the depth test applies.
    When no match is left (every projection behind the camera or outside the image) the factor
    carries no information: ``error()`` is 0 and the Jacobians are zero. ``active(values)`` counts
    the matches in use, and ``repr`` shows that count at the last evaluation.

    Args:
        key_i, key_j: integer pose keys; :class:`AnchoredPixelDepthFactor` fixes i.
        X_j: (N, 3) points of keyframe j in camera j.
        uv_i: (N, 2) matched pixels (u = column, v = row) of keyframe i.
        logz_i: (N,) log z-depth of keyframe i at those pixels.
        q: (N,) match confidences >= 0, a scalar, or None for 1 (0 excludes a match).
        K: (3, 3) intrinsics of keyframe i's image, or a ``gtsam.Cal3_S2`` (zero skew); calibrations
            with distortion (``gtsam.Cal3DS2``, ...) are refused: undistort the pixels first.
        sigma_pixel: pixel noise, or a ``gtsam.noiseModel`` of dimension 3 (optionally Robust);
        sigma_depth: log-depth noise, or (N,) per match (``sigma_z / z`` of a depth sensor).
        size: (W, H) of keyframe i's image, for the border test.
        noise, loss, compress, weight, effective_matches, dtype, device, backend: as
            :class:`factors.RayFactor`.
    """

    def __init__(self, key_i: int, key_j: int, X_j, uv_i, logz_i, q, K, sigma_pixel=1.0,
                 sigma_depth: float = 10.0, huber: float = 1.345, border: float = -10.0, *,
                 size: Optional[tuple[int, int]] = None, depth_eps: float = 1e-6, noise=None, loss=None,
                 compress: bool = True, weight: Union[float, str] = "auto", effective_matches: Optional[float] = None,
                 dtype=None, device=None, backend: str = "auto"):
        keys = inputs.distinct_keys(("key_i", "key_j"), (key_i, key_j))
        super().__init__(PixelDepthResiduals(
            keys, None, X_j, uv_i, logz_i, q, K, sigma_pixel, sigma_depth, huber, border, size, depth_eps, noise,
            loss, compress, weight, effective_matches, dtype, device, backend))


class AnchoredPixelDepthFactor(PixelDepthFactor):
    """:class:`PixelDepthFactor` with keyframe i fixed at the known pose ``T_wi`` (array,
    ``gtsam.Similarity3`` or ``gtsam.Pose3``); one key, ``key_j``."""

    def __init__(self, key_j: int, T_wi, X_j, uv_i, logz_i, q, K, sigma_pixel=1.0,
                 sigma_depth: float = 10.0, huber: float = 1.345, border: float = -10.0, *,
                 size: Optional[tuple[int, int]] = None, depth_eps: float = 1e-6, noise=None, loss=None,
                 compress: bool = True, weight: Union[float, str] = "auto", effective_matches: Optional[float] = None,
                 dtype=None, device=None, backend: str = "auto"):
        DenseMatchFactor.__init__(self, PixelDepthResiduals(
            [inputs.key("key_j", key_j)], inputs.pose("T_wi", T_wi), X_j, uv_i, logz_i, q, K, sigma_pixel,
            sigma_depth, huber, border, size, depth_eps, noise, loss, compress,
            weight, effective_matches, dtype, device, backend))
