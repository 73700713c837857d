"""The dense match factors' base class and its GTSAM idioms (equals, print, pickle, clone, rekey).

The maths, the compression and the backends are in :mod:`factors.residuals`: a factor's data and
callback live in a :class:`~factors.residuals.DenseResiduals` object that never refers back to
the factor, so a factor dropped with its graph is freed (a callback bound to the factor itself
would form a reference cycle through C++ that Python's collector cannot see). A graph entry whose
Python object is gone is a plain ``gtsam.CustomFactor``; :func:`dense_factor_of` finds its data
again by asking the callback, so nothing needs to be registered or kept.

``factor.error(values)`` is the true robust cost, so ``dim()`` is the number of rows GTSAM sees (8
compressed), not the number of residuals: use :meth:`DenseMatchFactor.residuals` and
:meth:`DenseMatchFactor.chi2` for per-ray residuals and chi-square tests.
"""

from __future__ import annotations

import copy
from typing import Optional

import gtsam
import numpy as np

from . import arrays
from .inputs import distinct_keys, number
from .residuals import DenseResiduals, probe


def dense_factor_of(f) -> Optional["DenseMatchFactor"]:
    """Our Python factor behind a graph entry, or None when ``f`` is not a dense factor.

    ``graph.at(i)`` returns the Python object of a dense factor while something references it,
    and a plain ``gtsam.CustomFactor`` once it is gone (``graph.add(RayFactor(...))``). For such
    an entry this evaluates its error once at identity poses of its keys, with the callback told
    to identify itself instead of computing; the result wraps the same data object (so changing
    its ``weight`` changes the graph's factor). A foreign ``CustomFactor`` gives None.
    """
    if isinstance(f, DenseMatchFactor):
        return f
    if type(f) is not gtsam.CustomFactor:
        return None
    values = gtsam.Values()
    for k in f.keys():
        values.insert(k, gtsam.Similarity3())
    probe.active, probe.found = True, None
    try:
        f.error(values)
    except Exception:  # a foreign callback, failing on Similarity3 values: not ours either way
        pass
    finally:
        probe.active = False
    model, probe.found = probe.found, None
    return None if model is None else model.factor_type._from_model(model)


class DenseMatchFactor(gtsam.CustomFactor):
    """Base class: a ``gtsam.CustomFactor`` on one or two ``gtsam.Similarity3`` keys.

    Everything about the matches lives in ``self.model`` (a :class:`DenseResiduals`); its
    attributes read through the factor (``f.sqrt_info``, ``f.k``, ``f.loss``, ...). ``weight`` may
    be changed between optimisations: it scales the whole factor's cost and information (e.g. for
    graduated non-convexity over loop edges; the robust threshold stays in sigmas of the unscaled
    residual).
    """

    def __init__(self, model: DenseResiduals):
        self.model = model
        model.factor_type = type(self)
        super().__init__(gtsam.noiseModel.Unit.Create(model.dim), list(model.keys), model)

    @classmethod
    def _from_model(cls, model: DenseResiduals) -> "DenseMatchFactor":
        obj = cls.__new__(cls)
        DenseMatchFactor.__init__(obj, model)
        return obj

    def __getattr__(self, name: str):
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    @property
    def weight(self) -> float:
        return self.model.weight

    @weight.setter
    def weight(self, w: float) -> None:
        self.model.weight = number("weight", w, nonnegative=True)
        self.model.effective_matches = None

    # ---- evaluation ------------------------------------------------------------------------
    def relative_pose(self, values: gtsam.Values) -> np.ndarray:
        """``T_ij = T_wi^-1 T_wj`` (4, 4) from the values (or the fixed anchor)."""
        return self.model.relative_pose(values)

    def residual(self, T_ij, jacobian: bool):
        """Residuals (N, C), Jacobians (N, C, 7) or None, and sqrt-information (N, C) at the (4, 4)
        ``T_ij``: torch tensors of the factor's dtype and device when ``T_ij`` is a tensor (or the
        factor computes with torch), numpy float64 arrays otherwise."""
        use_torch = arrays.is_tensor(T_ij) or self.model.kernel == "torch"
        return self.model.evaluate(T_ij, jacobian, use_torch)

    def whitened(self, values: gtsam.Values):
        """Whitened residuals ``s e`` (N, C) as a torch tensor (0 for excluded components); needs
        torch. :meth:`residuals` gives them as numpy."""
        torch = arrays.torch("whitened() returns a torch tensor and")
        w = self.model.whitened(values, self.model.kernel == "torch")
        return w if arrays.is_tensor(w) else torch.from_numpy(w)

    def residuals(self, values: gtsam.Values) -> np.ndarray:
        """Per-match whitened residuals ``sqrt(q) e / sigma`` (N, C) float64, before the robust loss
        and the factor weight; 0 for excluded components (q = 0, or invalid projections)."""
        return arrays.to_numpy(self.model.whitened(values, self.model.kernel == "torch"))

    def chi2(self, values: gtsam.Values) -> tuple[float, int]:
        """``(sum of squared whitened residuals, number of active components)`` at ``values``.

        The statistic of a chi-square test on this factor's residuals with that many degrees of
        freedom (before the robust loss). ``error()`` is the robust cost instead, and ``dim()`` the
        number of rows GTSAM sees (8 when compressed).
        """
        r = self.residuals(values)
        return float((r * r).sum()), int((r != 0).sum())

    def active(self, values: Optional[gtsam.Values] = None) -> int:
        """Matches that contribute at ``values`` (q > 0 and, for pixel factors, a projection in
        front of the camera and inside the image); without values, at the last evaluation (or the
        matches with q > 0 before any). A factor with none has error 0 and zero Jacobians."""
        m = self.model
        T = m.relative_pose(values) if values is not None else m.last_pose
        return m.active(T) if T is not None or not m.masks_at_evaluation else int((m.sqrt_info > 0).any(axis=1).sum())

    def cost(self, values: gtsam.Values) -> float:
        """The robust cost ``weight * sum rho(s e)``; equals ``self.error(values)``."""
        return self.model.cost(values)

    # ---- GTSAM idioms ----------------------------------------------------------------------
    def equals(self, other, tol: float = 1e-9) -> bool:
        """Same class, keys, parameters and data (arrays within ``tol``)."""
        if type(other) is not type(self):
            return False
        a, b = self.model, other.model
        if (a.keys != b.keys or a.loss != b.loss or a.compress != b.compress or a.backend != b.backend
                or a.dtype != b.dtype or a.device != b.device or a.n != b.n):
            return False
        for name in ("k", "weight"):
            if abs(getattr(a, name) - getattr(b, name)) > tol:
                return False
        for name in ("sigmas", "T_wi") + tuple(a.params) + tuple(a.arrays):
            x, y = getattr(a, name), getattr(b, name)
            if (x is None) != (y is None):
                return False
            if x is not None and not (np.shape(x) == np.shape(y) and np.allclose(x, y, rtol=0, atol=tol)):
                return False
        return True

    def __repr__(self) -> str:
        return self._describe(gtsam.DefaultKeyFormatter)

    __str__ = __repr__

    def _active_text(self) -> str:
        m = self.model
        if not m.masks_at_evaluation:
            return f"{self.active()} active"
        if m.last_pose is None:
            return f"{int((m.sqrt_info > 0).any(axis=1).sum())} with q > 0, not evaluated yet"
        n = self.active()
        if n == 0:
            return "0 active at the last evaluation: every match projects behind the camera or outside the image"
        return f"{n} active at the last evaluation"

    def _describe(self, key_formatter) -> str:
        m = self.model
        sig = ", ".join(f"{n}={s:g}" for n, s in zip(m.names, m.sigmas))
        loss = "l2" if m.loss == "l2" else f"{m.loss}(k={m.k:g})"
        keys = ", ".join(key_formatter(k) for k in m.keys)
        anchor = "" if m.T_wi is None else ", anchored"
        auto = "" if m.effective_matches is None else f" (auto: {m.effective_matches:g} effective matches)"
        return (f"{type(self).__name__}(keys=[{keys}]{anchor}, matches={m.n} ({self._active_text()}), "
                f"sigmas=[{sig}], loss={loss}, weight={m.weight:g}{auto}, rows={self.dim()} "
                f"{'compressed' if m.compress else 'dense'})")

    def print(self, s: str = "", keyFormatter=gtsam.DefaultKeyFormatter) -> None:
        """Print like GTSAM's factors: ``s`` then the class, keys, matches, sigmas and loss."""
        print(f"{s}{self._describe(keyFormatter)}")

    def clone(self) -> "DenseMatchFactor":
        """A new factor on the same data with its own parameters (``weight`` ...)."""
        return type(self)._from_model(self.model.copy())

    def rekey(self, new_keys) -> "DenseMatchFactor":
        """A clone on other keys: a dict ``{old: new}`` (keys not in it are kept) or a key list,
        validated as the constructor does (integer keys; key_i and key_j must differ)."""
        old = self.model.keys
        if isinstance(new_keys, dict):
            keys = [new_keys.get(k, k) for k in old]
        else:
            keys = list(new_keys)
            if len(keys) != len(old):
                raise ValueError(f"rekey: {len(keys)} keys given for a factor on {len(old)}")
        names = ("key_i", "key_j") if len(old) == 2 else ("key_j",)
        return type(self)._from_model(self.model.copy(distinct_keys(names, keys)))

    def __reduce__(self):
        return (type(self)._from_model, (self.model,))

    def __copy__(self) -> "DenseMatchFactor":
        return self.clone()

    def __deepcopy__(self, memo) -> "DenseMatchFactor":
        return type(self)._from_model(copy.deepcopy(self.model, memo))
