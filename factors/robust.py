"""Per-component robust losses on whitened residuals, for IRLS.

For a whitened scalar residual ``x`` and threshold ``k`` (in sigmas), with the same definitions as
GTSAM's ``noiseModel.mEstimator`` classes of the same name:

- ``huber``:         rho = x^2/2 if |x| <= k else k|x| - k^2/2;       w = 1 or k/|x|
- ``cauchy``:        rho = k^2/2 log(1 + (x/k)^2);                    w = 1 / (1 + (x/k)^2)
- ``tukey``:         rho = k^2/6 (1 - (1 - (x/k)^2)^3) if |x| <= k else k^2/6;  w = (1 - (x/k)^2)^2 or 0
- ``geman_mcclure``: rho = k^2 x^2 / (2 (k^2 + x^2));                 w = k^4 / (k^2 + x^2)^2
- ``l2``:            rho = x^2/2;                                     w = 1

``w = rho'(x)/x`` is the IRLS weight, so ``sum_n w_n x_n dx_n`` is the gradient of ``sum_n rho(x_n)``.
Cauchy, Tukey and Geman-McClure are redescending (for gross outliers). :func:`from_mestimator`
maps a GTSAM ``mEstimator`` object onto one of these names and its threshold.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np

from . import arrays as xp

LOSSES = ("huber", "cauchy", "tukey", "geman_mcclure", "l2")
#: Integer codes of the losses for the compiled kernels (:mod:`factors.fast`).
LOSS_CODES = {name: code for code, name in enumerate(LOSSES)}

_M = gtsam.noiseModel.mEstimator
_MESTIMATORS = {_M.Huber: "huber", _M.Cauchy: "cauchy", _M.Tukey: "tukey", _M.GemanMcClure: "geman_mcclure"}


def check_loss(loss: str, k: float) -> None:
    """Raise ValueError for an unknown loss name or a non-positive (or non-finite) threshold."""
    if loss not in LOSSES:
        raise ValueError(f"unknown robust loss '{loss}'; choose one of {', '.join(LOSSES)} "
                         f"or pass a gtsam.noiseModel.mEstimator (Huber, Cauchy, Tukey, GemanMcClure)")
    if loss != "l2" and not (np.isfinite(k) and k > 0):
        raise ValueError(f"robust threshold k must be positive and finite, got {k}")


def _threshold(m, loss: str) -> float:
    """The parameter of a GTSAM mEstimator, recovered exactly from its weight function."""
    def k_at(x: float) -> float:
        w = float(m.weight(x))
        if loss == "huber":
            return w * x if w < 1.0 else float("nan")
        if loss == "cauchy":
            return x * np.sqrt(w / (1.0 - w)) if 0.0 < w < 1.0 else float("nan")
        if loss == "tukey":
            return x / np.sqrt(1.0 - np.sqrt(w)) if 0.0 < w < 1.0 else float("nan")
        r = np.sqrt(w)
        return x * np.sqrt(r / (1.0 - r)) if 0.0 < r < 1.0 else float("nan")

    x = 1e9 if loss == "huber" else 1.0
    for _ in range(200):  # find an x where the weight is informative, then refine at x ~ k
        k = k_at(x)
        if np.isfinite(k):
            return float(k) if loss == "huber" else float(k_at(k * 0.7))
        x = x * 0.5 if loss == "tukey" else x * 2.0
    raise ValueError(f"cannot read the threshold of {type(m).__name__}")


def from_mestimator(m) -> tuple[str, float]:
    """(loss name, threshold k) of a GTSAM ``noiseModel.mEstimator`` (Huber, Cauchy, Tukey,
    GemanMcClure; Null gives ``"l2"``). The mapping is checked against the object's own ``loss``."""
    if isinstance(m, _M.Null):
        return "l2", 1.0
    loss = next((name for cls, name in _MESTIMATORS.items() if isinstance(m, cls)), None)
    if loss is None:
        raise ValueError(f"mEstimator {type(m).__name__} is not supported by the dense factors; use "
                         f"Huber, Cauchy, Tukey, GemanMcClure or Null")
    k = _threshold(m, loss)
    xs = np.array([0.1, 1.0, 3.0, 20.0]) * k
    ours = rho(xs, k, loss)
    theirs = np.array([m.loss(float(x)) for x in xs])
    if not np.allclose(ours, theirs, rtol=1e-6, atol=1e-12):
        raise ValueError(f"{type(m).__name__}(k={k:g}) does not match the '{loss}' loss of the dense "
                         f"factors (GTSAM's {theirs} against {ours})")
    return loss, k


def irls_weight(x: Any, k: float, loss: str = "huber") -> Any:
    """IRLS weights ``w(x)`` of whitened residuals (numpy array or torch tensor), same shape as x."""
    ns = xp.namespace(x)
    if loss == "huber":
        a = abs(x)
        return ns.where(a <= k, ns.ones_like(a), k / xp.clamp_min(a, 1e-30))
    if loss == "cauchy":
        return 1.0 / (1.0 + (x / k) ** 2)
    if loss == "tukey":
        u = 1.0 - (x / k) ** 2
        return ns.where(u > 0, u * u, ns.zeros_like(u))
    if loss == "geman_mcclure":
        return k ** 4 / (k * k + x * x) ** 2
    if loss == "l2":
        return ns.ones_like(x)
    raise ValueError(f"unknown robust loss '{loss}'")


def rho(x: Any, k: float, loss: str = "huber") -> Any:
    """Robust cost ``rho(x)`` of whitened residuals (numpy array or torch tensor), same shape as x."""
    ns = xp.namespace(x)
    if loss == "huber":
        a = abs(x)
        return ns.where(a <= k, 0.5 * x * x, k * a - 0.5 * k * k)
    if loss == "cauchy":
        return 0.5 * k * k * ns.log1p((x / k) ** 2)
    if loss == "tukey":
        u = xp.clamp_min(1.0 - (x / k) ** 2, 0.0)
        return k * k / 6.0 * (1.0 - u ** 3)
    if loss == "geman_mcclure":
        return 0.5 * k * k * x * x / (k * k + x * x)
    if loss == "l2":
        return 0.5 * x * x
    raise ValueError(f"unknown robust loss '{loss}'")
