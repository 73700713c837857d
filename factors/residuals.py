"""The data and GTSAM callback of a dense match factor: IRLS robustification, 8-row compression
and the backends.

A dense factor holds N matches between keyframes i and j and a residual kernel. Each call of
GTSAM's error function computes ``T_ij = T_wi^-1 T_wj`` from the two keys (or from a fixed anchor
pose), evaluates the kernel, and returns either

- **compressed** (default): the Gram matrix ``G = [J r]^T W [J r]`` (8 x 8, float64) of the
  IRLS-weighted system is factored as ``G = R^T R`` and the factor returns the 8-row residual
  ``R[:, 7]`` with Jacobian ``R[:, :7]`` for key j and ``-R[:, :7] Ad(T_ij^-1)`` for key i. The
  linear model is exactly the dense one, ``|R [dx; 1]|^2 = sum w |s (e + J dx)|^2``, so the optimum
  and every iterate are the same, while GTSAM sees 8 rows instead of ``C N``;
- **dense**: the ``C N`` rows ``sqrt(w) s e`` with Jacobian ``sqrt(w) s J``.

Robust losses are applied per residual component, inside the factor, with IRLS weights frozen at
the linearisation point. In error-only calls (``H is None``) the factor returns a vector whose
half squared norm is the true robust cost ``sum rho(s e)``: ``[0, ..., 0, sqrt(2 cost)]``
compressed, or ``sign(x) sqrt(2 rho(x))`` per row dense. So ``factor.error(values)`` is the true
cost and GTSAM's Levenberg-Marquardt accept/reject test is right.

Backends: ``"fast"`` (compiled CPU kernels, numba), ``"numpy"`` (the kernels of
:mod:`factors.kernels` on numpy float64 arrays; no torch or numba needed) and ``"torch"`` (the
same kernels on torch tensors, any dtype and device). ``"auto"`` takes ``fast`` when numba is
installed and the factor is compressed on the CPU, else ``numpy``, or ``torch`` when a torch
``dtype`` or a device other than the CPU was asked for.
"""

from __future__ import annotations

import copy
import threading
from typing import Any, Optional, Sequence

import gtsam
import numpy as np

from . import arrays, fast
from .kernels import normal_equations
from .robust import LOSS_CODES, irls_weight, rho
from .sim3 import inverse, to_gtsam

#: Rows of a compressed factor: 7 pose directions plus the residual norm.
COMPRESSED_DIM = 8
BACKENDS = ("auto", "fast", "numpy", "torch")
#: What to install for the compiled kernels.
FAST_EXTRA = "pip install 'gtsam-dense-factors[fast]'"

#: Set by :func:`factors.dense_factor.dense_factor_of` to ask a callback for its data object.
probe = threading.local()


def gram_sqrt(G: np.ndarray) -> np.ndarray:
    """An (8, 8) matrix R with ``R^T R = G`` for a symmetric PSD (8, 8) G.

    Cholesky when G is positive definite; otherwise a symmetric square root from the eigen
    decomposition (negative round-off eigenvalues clipped), which still satisfies
    ``|R[:, 7]|^2 = G[7, 7]``.
    """
    if fast.ready():
        R = fast.cholesky_upper(G)
        if R is not None:
            return R
    else:
        try:
            return np.linalg.cholesky(G).T
        except np.linalg.LinAlgError:
            pass
    lam, V = np.linalg.eigh(0.5 * (G + G.T))
    return (V * np.sqrt(np.clip(lam, 0.0, None))).T


def _device(device) -> str:
    """``"cpu"`` for None or the CPU, else torch's name of the device (imports torch)."""
    if device is None or (isinstance(device, str) and device == "cpu"):
        return "cpu"
    return str(arrays.torch(f"device={device!r}").device(device))


class DenseResiduals:
    """The data, parameters and GTSAM callback of one dense factor (no reference to the factor).

    Subclasses set ``rows``, ``names`` (row names), the numpy data arrays listed in ``arrays``,
    and implement :meth:`kernel_residual` and :meth:`fast_system`. ``factor_type`` is the factor
    class that wraps this object (a class, not an instance).
    """

    rows: int
    names: tuple[str, ...]
    arrays: tuple[str, ...]
    params: tuple[str, ...] = ()
    #: Whether matches can drop out at evaluation time (projections outside the image).
    masks_at_evaluation = False
    factor_type: type = None

    def __init__(self, keys: Sequence[int], T_wi: Optional[np.ndarray], sigmas: np.ndarray, loss: str,
                 k: float, compress: bool, weight: float, effective_matches: Optional[float], dtype, device,
                 backend: str):
        if dtype is not None and not (arrays.is_torch_dtype(dtype) and dtype.is_floating_point):
            raise TypeError(f"dtype must be None (float64) or a torch floating dtype, got {dtype!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.keys = [int(k_) for k_ in keys]
        self.T_wi = T_wi
        self.sigmas = sigmas
        self.loss, self.k = loss, float(k)
        self.compress = bool(compress)
        self.weight = float(weight)
        self.effective_matches = effective_matches
        self.dtype = dtype
        self.device = _device(device)
        if backend == "fast" and not fast.AVAILABLE:
            raise ValueError(f"backend='fast' needs numba, which is not installed: {FAST_EXTRA}")
        if backend == "torch":
            arrays.torch("backend='torch'")
        if backend == "numpy" and (self.device != "cpu" or (dtype is not None and str(dtype) != "torch.float64")):
            raise ValueError(f"backend='numpy' computes in float64 on the CPU; got dtype={dtype!r}, "
                             f"device={self.device!r} (use backend='torch')")
        self.backend = backend
        self.last_pose: Optional[np.ndarray] = None
        self._torch: Optional[dict] = None
        self._S_iw: Optional[gtsam.Similarity3] = None

    # ---- data ------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.sqrt_info)

    @property
    def dim(self) -> int:
        """Rows GTSAM sees: 8 compressed, ``rows * n`` dense."""
        return COMPRESSED_DIM if self.compress else self.rows * self.n

    @property
    def kernel(self) -> str:
        """The kernels this factor computes with: ``"fast"``, ``"numpy"`` or ``"torch"``."""
        cpu = self.device.split(":")[0] == "cpu"
        if self.backend in ("auto", "fast") and self.compress and cpu and fast.ready():
            return "fast"
        if self.backend == "numpy" or (self.backend in ("auto", "fast") and self.dtype is None and cpu):
            return "numpy"
        return "torch"

    @property
    def use_fast(self) -> bool:
        return self.kernel == "fast"

    def tensors(self) -> dict:
        """The data arrays as torch tensors of the factor's dtype (float64 if None) and device (cached)."""
        if self._torch is None:
            torch = arrays.torch()
            dtype = self.dtype or torch.float64
            self._torch = {name: torch.as_tensor(getattr(self, name), dtype=dtype, device=self.device)
                           for name in self.arrays}
        return self._torch

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_torch"] = None
        state["_S_iw"] = None
        return state

    def copy(self, keys: Optional[Sequence[int]] = None) -> "DenseResiduals":
        """A copy sharing the (never modified) data arrays, with its own parameters."""
        other = copy.copy(self)
        if keys is not None:
            other.keys = [int(k_) for k_ in keys]
        return other

    # ---- maths -----------------------------------------------------------------------------
    def kernel_residual(self, data: dict, T_ij: Any, jacobian: bool) -> tuple[Any, Optional[Any], Any]:
        """Residuals (N, C), Jacobians (N, C, 7) or None, and sqrt-information (N, C) (0 where a
        match is excluded) from ``data`` (the arrays, numpy or torch) at ``T_ij`` of the same type."""
        raise NotImplementedError

    def fast_system(self, M: np.ndarray, Ad: Optional[np.ndarray], jacobian: bool) -> "fast.System":
        """The compiled compressed system at ``T_ij`` given as ``Similarity3.matrix()`` M
        (see :mod:`factors.fast`), weighted by ``self.weight``."""
        raise NotImplementedError

    def evaluate(self, T_ij: Any, jacobian: bool, use_torch: bool) -> tuple[Any, Optional[Any], Any]:
        """:meth:`kernel_residual` at the (4, 4) ``T_ij``, on torch tensors or on numpy arrays."""
        data = self.tensors() if use_torch else {name: getattr(self, name) for name in self.arrays}
        return self.kernel_residual(data, arrays.as_like(T_ij, data["sqrt_info"]), jacobian)

    def relative(self, values: gtsam.Values) -> gtsam.Similarity3:
        """``T_ij = T_wi^-1 T_wj`` as a ``gtsam.Similarity3``, from the values (or the fixed anchor)."""
        if self.T_wi is None:
            return values.atSimilarity3(self.keys[0]).between(values.atSimilarity3(self.keys[1]))
        if self._S_iw is None:
            self._S_iw = to_gtsam(inverse(self.T_wi))
        return self._S_iw.compose(values.atSimilarity3(self.keys[0]))

    def relative_pose(self, values: gtsam.Values) -> np.ndarray:
        """``T_ij = T_wi^-1 T_wj`` (4, 4) in our convention."""
        M = self.relative(values).matrix()
        return M / M[3, 3]

    def whitened(self, values: gtsam.Values, use_torch: bool) -> Any:
        """Whitened residuals ``s e`` (N, C) at ``values`` (0 for excluded components)."""
        e, _, s = self.evaluate(self.relative_pose(values), False, use_torch)
        return s * e

    def active(self, T_ij: np.ndarray) -> int:
        """Matches with at least one weighted, valid component at ``T_ij`` (4, 4)."""
        if not self.masks_at_evaluation:
            return int((self.sqrt_info > 0).any(axis=1).sum())
        _, _, s = self.evaluate(T_ij, False, self.kernel == "torch")
        return int((arrays.to_numpy(s) > 0).any(axis=1).sum())

    def cost(self, values: gtsam.Values) -> float:
        """The robust cost ``weight * sum rho(s e)``."""
        if self.use_fast:
            return self.fast_system(self.relative(values).matrix(), None, False).cost
        b = arrays.to_numpy(self.whitened(values, self.kernel == "torch"))
        return float(self.weight * rho(b, self.k, self.loss).sum())

    def __call__(self, this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        """GTSAM's error function: residual rows, and Jacobians into ``H`` when it is a list."""
        if getattr(probe, "active", False):
            probe.found = self
            return np.zeros(self.dim)
        S_ij = self.relative(values)
        M = S_ij.matrix()
        self.last_pose = M / M[3, 3]
        two_keys = self.T_wi is None
        if self.use_fast:
            Ad = S_ij.inverse().AdjointMap() if H is not None and two_keys else None
            out = self.fast_system(M, Ad, H is not None)
            if H is None:
                err = np.zeros(COMPRESSED_DIM)
                err[-1] = np.sqrt(2.0 * out.cost)
                return err
            if out.ok:
                if two_keys:
                    H[0], H[1] = out.Hi, out.Hj
                else:
                    H[0] = out.Hj
                return out.err
            R = gram_sqrt(out.G)
            err, Hj = R[:, 7].copy(), R[:, :7]
        else:
            e, J, s = self.evaluate(self.last_pose, H is not None, self.kernel == "torch")
            b = s * e
            if H is None:
                r = self.weight * rho(arrays.float64(b), self.k, self.loss)
                if self.compress:
                    out = np.zeros(COMPRESSED_DIM)
                    out[-1] = np.sqrt(2.0 * float(r.sum()))
                    return out
                ns = arrays.namespace(b)
                return arrays.to_numpy(ns.sign(b) * ns.sqrt(2.0 * r)).reshape(-1)
            if self.compress:
                G, _ = normal_equations(e, J, s, self.k, self.loss)
                R = gram_sqrt(self.weight * arrays.to_numpy(G))
                err, Hj = R[:, 7].copy(), R[:, :7]
            else:
                sw = arrays.namespace(b).sqrt(self.weight * irls_weight(b, self.k, self.loss)) * s
                err = arrays.to_numpy(sw * e).reshape(-1)
                Hj = arrays.to_numpy(sw[..., None] * J).reshape(-1, 7)
        if two_keys:
            H[0] = -Hj @ S_ij.inverse().AdjointMap()
            H[1] = np.ascontiguousarray(Hj)
        else:
            H[0] = np.ascontiguousarray(Hj)
        return err

    @property
    def loss_code(self) -> int:
        return LOSS_CODES[self.loss]
