"""Strict conversion of the dense factors' arguments, with errors that name the argument.

Accepted forms follow GTSAM: keys are integers (``gtsam.symbol`` gives them), noise is a number
or a ``gtsam.noiseModel`` (Diagonal, Isotropic, Unit, or Robust around one of them), robust losses
are names or ``gtsam.noiseModel.mEstimator`` objects, poses are (4, 4) camera-to-world Sim(3)
arrays, ``gtsam.Similarity3`` or ``gtsam.Pose3``, and intrinsics are (3, 3) arrays or
``gtsam.Cal3_S2``. Array data may be numpy arrays, torch tensors (any device) or nested lists.
Other GTSAM objects (``Rot3``, ``Cal3DS2``, ...) are refused by name.
"""

from __future__ import annotations

from numbers import Integral, Real
from typing import Optional, Sequence, Union

import gtsam
import numpy as np

from . import arrays
from .robust import check_loss, from_mestimator
from .sim3 import from_gtsam

_MEstimatorBase = gtsam.noiseModel.mEstimator.Base
#: ``weight="auto"`` gives a dense factor the information of this many independent matches.
DEFAULT_EFFECTIVE_MATCHES = 5.0
#: Largest relative deviation of ``(s R)^T (s R)`` from ``s^2 I`` in an accepted Sim(3) matrix.
SIMILARITY_TOL = 1e-6
#: Hints for GTSAM objects passed where a pose or intrinsics are expected.
_POSE_HINTS = {
    gtsam.Rot3: "a rotation alone has no position: pass gtsam.Pose3(rot, gtsam.Point3(x, y, z))",
    gtsam.Pose2: "a planar pose: pass the gtsam.Pose3 (or Similarity3) of the camera",
    gtsam.Rot2: "a planar rotation: pass the gtsam.Pose3 (or Similarity3) of the camera",
}
_CALIBRATIONS = tuple(getattr(gtsam, n) for n in ("Cal3DS2", "Cal3Unified", "Cal3Fisheye", "Cal3Bundler",
                                                    "Cal3f", "Cal3_S2Stereo") if hasattr(gtsam, n))


def _gtsam_name(x) -> str:
    return f"{type(x).__module__.split('.')[0]}.{type(x).__name__}"


def key(name: str, k) -> int:
    """A GTSAM key: a non-negative integer below 2^64 (not a bool)."""
    if isinstance(k, bool) or not isinstance(k, Integral) or not 0 <= int(k) < 2 ** 64:
        raise TypeError(f"{name} must be an integer GTSAM key (e.g. gtsam.symbol('x', 1)), got {k!r}")
    return int(k)


def number(name: str, x, positive: bool = False, nonnegative: bool = False) -> float:
    """A finite real scalar."""
    if isinstance(x, bool) or not isinstance(x, (Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a number, got {type(x).__name__}")
    x = float(x)
    if not np.isfinite(x) or (positive and not x > 0) or (nonnegative and not x >= 0):
        need = "positive" if positive else "non-negative" if nonnegative else "finite"
        raise ValueError(f"{name} must be {need} and finite, got {x}")
    return x


def array(name: str, x, shape: tuple) -> np.ndarray:
    """A float64 copy of real array data of ``shape`` (``-1`` matches any length)."""
    if arrays.is_tensor(x):
        if x.is_complex() or x.dtype == arrays.torch().bool:
            raise TypeError(f"{name} must be a real float tensor, got dtype {x.dtype}")
        x = x.detach().cpu().numpy()
    if type(x).__module__.startswith("gtsam"):
        raise TypeError(f"{name} must be an array of shape {_shape_text(shape)}, got a {_gtsam_name(x)}")
    a = np.asarray(x)
    if a.dtype == object or a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must hold real numbers, got dtype {a.dtype}")
    want = _shape_text(shape)
    if a.ndim != len(shape) or any(s != -1 and a.shape[d] != s for d, s in enumerate(shape)):
        hint = ""
        if a.ndim == 2 and len(shape) == 2 and a.shape[0] == shape[1] and a.shape[1] != shape[1]:
            hint = f" (it looks transposed: pass {name}.T)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(a.shape)}{hint}")
    return np.array(a, dtype=np.float64, order="C")


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ")"


def finite_rows(name: str, a: np.ndarray, used: np.ndarray) -> None:
    """Raise if a row that is used (``q > 0``) holds a non-finite value."""
    bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1) & used
    if bad.any():
        idx = np.flatnonzero(bad)
        raise ValueError(f"{name} has {len(idx)} non-finite rows (first: row {idx[0]}); give those matches "
                         f"q = 0 to exclude them, or drop them")


def confidences(q, n: int) -> np.ndarray:
    """Per-match confidences (N,): None gives 1, a scalar is broadcast; finite and >= 0."""
    if q is None:
        return np.ones(n)
    if isinstance(q, (Real, np.floating, np.integer)) and not isinstance(q, bool):
        q = np.full(n, number("q", q, nonnegative=True))
    q = array("q", q, (-1,))
    if len(q) != n:
        raise ValueError(f"q has {len(q)} values for {n} matches")
    if not np.isfinite(q).all():
        raise ValueError(f"q has {int((~np.isfinite(q)).sum())} non-finite values")
    if (q < 0).any():
        raise ValueError(f"q must be >= 0 (0 excludes a match), got a minimum of {q.min()}")
    return q


def per_match_sigma(name: str, value, n: int) -> tuple[object, Optional[np.ndarray]]:
    """A last-row sigma given per match: ``(value, None)`` for a number or a noise model, else
    ``(median, sigmas (N,))`` for N positive, finite sigmas (arrays, tensors or lists)."""
    if value is None or isinstance(value, (Real, np.floating, np.integer, gtsam.noiseModel.Base)):
        return value, None
    sig = array(name, value, (-1,))
    if len(sig) != n:
        raise ValueError(f"{name} has {len(sig)} per-match values for {n} matches")
    if not (np.isfinite(sig).all() and (sig > 0).all()):
        raise ValueError(f"{name} must be positive and finite per match, got a minimum of {sig.min()}")
    return float(np.median(sig)), sig


def sqrt_information(q: np.ndarray, sigmas: np.ndarray, last: Optional[np.ndarray]) -> np.ndarray:
    """(N, rows) ``sqrt(q) / sigma`` of N matches: per-row sigmas (rows,), the last row's per match
    (``last`` (N,)) when given."""
    s = np.sqrt(q)[:, None] / sigmas
    if last is not None:
        s[:, -1] = np.sqrt(q) / last
    return s


def noise_and_loss(first, second, numeric: tuple[str, str], noise, loss, huber, rows: int,
                   names: tuple[str, ...]) -> tuple[np.ndarray, str, float]:
    """Per-row sigmas (rows,), loss name and threshold from numbers or a ``gtsam.noiseModel``.

    ``first``/``second`` are the numeric sigmas named ``numeric`` (first for all rows but the last,
    second for the last), or ``first`` is a GTSAM noise model; ``noise`` a GTSAM noise model of
    dimension ``rows`` given by keyword instead. Either may be Robust (its mEstimator then gives
    the loss). ``loss`` is a name, an mEstimator or None (Huber with threshold ``huber``).
    """
    if noise is None and isinstance(first, gtsam.noiseModel.Base):
        noise = first
    sigmas = None if noise is not None else [number(numeric[0], first, positive=True)] * (rows - 1) + [
        number(numeric[1], second, positive=True)]
    if isinstance(noise, gtsam.noiseModel.Robust):
        if loss is not None:
            raise ValueError("give the robust loss once: either a Robust noise model or loss=")
        loss, noise = noise.robust(), noise.noise()
    if noise is not None:
        if not isinstance(noise, gtsam.noiseModel.Diagonal) or isinstance(noise, gtsam.noiseModel.Constrained):
            raise TypeError(f"noise must be a gtsam.noiseModel Diagonal, Isotropic or Unit (optionally "
                            f"Robust) of dimension {rows}, got {type(noise).__name__}")
        if noise.dim() != rows:
            raise ValueError(f"noise has dimension {noise.dim()}; this factor has {rows} rows per match "
                             f"({', '.join(names)})")
        sig = np.asarray(noise.sigmas(), dtype=np.float64)
    else:
        sig = np.asarray(sigmas, dtype=np.float64)
    if not (np.isfinite(sig).all() and (sig > 0).all()):
        raise ValueError(f"sigmas ({', '.join(names)}) must be positive and finite, got {sig}")
    if isinstance(loss, _MEstimatorBase):
        name, k = from_mestimator(loss)
    elif loss is None:
        name, k = "huber", number("huber", huber, positive=True)
    elif isinstance(loss, str):
        name, k = loss, float(huber) if isinstance(huber, (Real, np.floating)) else huber
        check_loss(name, k)
    else:
        raise TypeError(f"loss must be a name or a gtsam.noiseModel.mEstimator, got {type(loss).__name__}")
    return sig, name, float(k)


def pose(name: str, T) -> np.ndarray:
    """A (4, 4) camera-to-world Sim(3) from an array, ``gtsam.Similarity3`` or ``gtsam.Pose3``.

    An array must be ``[[s R, t], [0, 0, 0, 1]]`` with R a rotation and s > 0, to a relative
    :data:`SIMILARITY_TOL`: a shear, a non-uniform scale or a reflection is refused, not projected.
    """
    if isinstance(T, gtsam.Similarity3):
        return from_gtsam(T)
    if isinstance(T, gtsam.Pose3):
        return np.asarray(T.matrix(), dtype=np.float64)
    hint = next((h for cls, h in _POSE_HINTS.items() if isinstance(T, cls)), None)
    if hint is not None:
        raise TypeError(f"{name} must be a camera-to-world pose (a (4, 4) Sim(3), gtsam.Similarity3 or "
                        f"gtsam.Pose3), got a {_gtsam_name(T)}: {hint}")
    if isinstance(T, np.ndarray) and T.shape == (3,):
        raise ValueError(f"{name} must be a (4, 4) pose, got a position of shape (3,) (a gtsam.Point3?): pass "
                         f"gtsam.Pose3(gtsam.Rot3(), point) for a camera at that position")
    T = array(name, T, (4, 4))
    if not np.isfinite(T).all() or not np.allclose(T[3], [0, 0, 0, 1], rtol=0, atol=1e-12):
        raise ValueError(f"{name} must be a finite Sim(3) [[s R, t], [0, 0, 0, 1]], got last row {T[3]}")
    sR = T[:3, :3]
    det = np.linalg.det(sR)
    if not det > 0:
        raise ValueError(f"{name} must be a Sim(3) [[s R, t], [0, 1]] with s > 0 and R a rotation; its 3x3 "
                         f"block has determinant {det:.3g} (a reflection or a singular matrix)")
    s2 = np.cbrt(det) ** 2
    dev = float(np.abs(sR.T @ sR / s2 - np.eye(3)).max())
    if dev > SIMILARITY_TOL:
        raise ValueError(f"{name} is not a similarity: (sR)^T (sR) differs from s^2 I by {dev:.2g} relative (a "
                         f"shear or a non-uniform scale); pass [[s R, t], [0, 1]] with R a rotation")
    return T


def intrinsics(K) -> np.ndarray:
    """(3, 3) pinhole intrinsics from an array or ``gtsam.Cal3_S2`` (zero skew).

    Calibrations with lens distortion (``Cal3DS2``, ``Cal3Fisheye``, ...) are refused by name: the
    factors project with a pinhole, so undistort the pixels first.
    """
    if isinstance(K, _CALIBRATIONS):
        raise TypeError(f"K must be pinhole intrinsics (a (3, 3) array or gtsam.Cal3_S2), got a {_gtsam_name(K)}: "
                        f"the factors project without distortion; undistort the pixels (e.g. with "
                        f"{type(K).__name__}.calibrate) and pass the pinhole K")
    if isinstance(K, gtsam.Cal3_S2):
        K = K.K()
    K = array("K", K, (3, 3))
    if not np.isfinite(K).all() or not (K[0, 0] > 0 and K[1, 1] > 0) or not np.allclose(K[2], [0, 0, 1]):
        raise ValueError(f"K must be finite pinhole intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K}")
    if K[0, 1] != 0 or K[1, 0] != 0:
        raise ValueError(f"K must have zero skew, got K[0, 1] = {K[0, 1]}")
    return K


def weight(w: Union[float, str], effective_matches: Optional[float], used: np.ndarray
           ) -> tuple[float, Optional[float]]:
    """The factor weight and, for ``"auto"``, the number of independent matches it stands for.

    A number (>= 0) is used as given. ``"auto"`` scales the information to that of
    ``effective_matches`` (default :data:`DEFAULT_EFFECTIVE_MATCHES`) independent matches:
    ``min(1, effective_matches / n)`` over the ``n`` matches in use (``used``, (N,) bool).
    """
    if isinstance(w, str):
        if w != "auto":
            raise ValueError(f"weight must be a number >= 0 or 'auto', got {w!r}")
        m = DEFAULT_EFFECTIVE_MATCHES if effective_matches is None else \
            number("effective_matches", effective_matches, positive=True)
        return min(1.0, m / max(int(used.sum()), 1)), m
    if effective_matches is not None:
        raise ValueError(f"effective_matches applies to weight='auto' only, got weight={w!r}")
    return number("weight", w, nonnegative=True), None


def distinct_keys(names: Sequence[str], keys: Sequence) -> list[int]:
    """Validated integer keys, all different (a factor between a pose and itself is refused)."""
    out = [key(n, k) for n, k in zip(names, keys)]
    if len(set(out)) != len(out):
        raise ValueError(f"{' and '.join(names)} must differ, got {gtsam.DefaultKeyFormatter(out[0])} twice")
    return out


def image_size(size) -> Optional[tuple[int, int]]:
    """(W, H) positive integers, or None."""
    if size is None:
        return None
    try:
        W, H = (int(v) for v in size)
    except (TypeError, ValueError):
        raise TypeError(f"size must be (W, H), got {size!r}") from None
    if W < 1 or H < 1:
        raise ValueError(f"size must be positive, got {(W, H)}")
    return W, H
