"""Compiled CPU kernels of the dense factors: residual, Jacobian and 8x8 Gram in one pass.

Optional: they need ``numba`` (``pip install 'gtsam-dense-factors[fast]'``). Without it
:data:`AVAILABLE` is False and the factors use the array kernels of :mod:`factors.kernels` (numpy,
or torch for tensors and the GPU), which stay the reference. They compile on first use (:func:`ready`), under the inter-process cache lock of
:mod:`factors.jit`, and load from that cache afterwards; a failure to compile or load them is
logged once and the factors use the array kernels. Both give the same Gram matrix (tested to 1e-9 relative); these kernels always
compute in float64 and sum the rays in a fixed number of chunks, so the result does not depend on
the thread count.

Each kernel computes ``G`` (8, 8), the IRLS-weighted Gram matrix ``[s J, s e]^T diag(w) [s J, s e]``
of :func:`factors.kernels.normal_equations`, and the robust cost ``sum rho(s e)``, then factors
G and writes the factor's 8 rows and Jacobians, in one compiled call (the fixed cost of a small
factor is then a few microseconds); with ``jacobian=False`` only the cost is computed.
"""

from __future__ import annotations

import types
from typing import Optional

import numpy as np

from . import jit

#: numba is installed, so the compiled kernels can be tried (:func:`ready` says whether they loaded).
AVAILABLE = jit.NUMBA_AVAILABLE
#: Rays are summed in this many fixed chunks (parallel over chunks, deterministic order).
CHUNKS = 16
#: Fewest matches for the multi-threaded kernel (when numba has more than one thread; set
#: ``NUMBA_NUM_THREADS=1`` on a shared machine). Results are the same either way.
MIN_PARALLEL = 20000


def _parallel(n: int) -> bool:
    import numba

    return n >= MIN_PARALLEL and numba.get_num_threads() > 1


def _rho_w(x, k, loss):
    """(rho(x), w(x)) of :mod:`factors.robust`; loss codes as ``robust.LOSS_CODES``."""
    a = abs(x)
    if loss == 0:  # huber
        if a <= k:
            return 0.5 * x * x, 1.0
        return k * a - 0.5 * k * k, k / a
    if loss == 1:  # cauchy
        r = x / k
        return 0.5 * k * k * np.log1p(r * r), 1.0 / (1.0 + r * r)
    if loss == 2:  # tukey
        u = 1.0 - (x / k) ** 2
        if u <= 0.0:
            return k * k / 6.0, 0.0
        return k * k / 6.0 * (1.0 - u * u * u), u * u
    if loss == 3:  # geman_mcclure
        d = k * k + x * x
        return 0.5 * k * k * x * x / d, k ** 4 / (d * d)
    return 0.5 * x * x, 1.0  # l2


def _act(T, x, y, z):
    """``P = s R X + t`` of one point."""
    return (T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3], T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3],
            T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3])


def _accumulate(G, row, a0, a1, a2, Xx, Xy, Xz, s, e, k, loss, jacobian):
    """Add one whitened residual row (derivative ``a = dE/dP s R``) to G; return its rho."""
    b = s * e
    r, w = _rho_w(b, k, loss)
    if jacobian and w != 0.0:
        row[0] = s * (Xy * a2 - Xz * a1)
        row[1] = s * (Xz * a0 - Xx * a2)
        row[2] = s * (Xx * a1 - Xy * a0)
        row[3] = s * a0
        row[4] = s * a1
        row[5] = s * a2
        row[6] = s * (Xx * a0 + Xy * a1 + Xz * a2)
        row[7] = b
        for p in range(8):
            wp = w * row[p]
            for q in range(p, 8):
                G[p, q] += wp * row[q]
    return r


def _ray_chunk(Xu_i, d_i, X_j, sq, T, k, loss, jacobian, lo, hi, G, row):
    cost = 0.0
    for n in range(lo, hi):
        if sq[n, 0] == 0.0 and sq[n, 3] == 0.0:
            continue
        Xx, Xy, Xz = X_j[n, 0], X_j[n, 1], X_j[n, 2]
        Px, Py, Pz = _act(T, Xx, Xy, Xz)
        d = max(np.sqrt(Px * Px + Py * Py + Pz * Pz), 1e-12)
        rx, ry, rz = Px / d, Py / d, Pz / d
        # g = (s R)^T ray: the distance row's derivative, and part of the ray rows'.
        g0 = T[0, 0] * rx + T[1, 0] * ry + T[2, 0] * rz
        g1 = T[0, 1] * rx + T[1, 1] * ry + T[2, 1] * rz
        g2 = T[0, 2] * rx + T[1, 2] * ry + T[2, 2] * rz
        ray = (rx, ry, rz)
        for m in range(3):
            rm = ray[m]
            cost += _accumulate(G, row, (T[m, 0] - rm * g0) / d, (T[m, 1] - rm * g1) / d,
                                (T[m, 2] - rm * g2) / d, Xx, Xy, Xz, sq[n, m], rm - Xu_i[n, m],
                                k, loss, jacobian)
        cost += _accumulate(G, row, g0, g1, g2, Xx, Xy, Xz, sq[n, 3], d - d_i[n], k, loss, jacobian)
    return cost


def _pixel_chunk(X_j, uv_i, logz_i, sq, T, cam, k, loss, jacobian, lo, hi, G, row):
    fx, fy, cx, cy, W, H, border, eps, use_size = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], \
        cam[6], cam[7], cam[8]
    cost = 0.0
    for n in range(lo, hi):
        if sq[n, 0] == 0.0 and sq[n, 2] == 0.0:
            continue
        Xx, Xy, Xz = X_j[n, 0], X_j[n, 1], X_j[n, 2]
        Px, Py, Pz = _act(T, Xx, Xy, Xz)
        if not Pz > eps:
            continue
        iz = 1.0 / Pz
        u = fx * Px * iz + cx
        v = fy * Py * iz + cy
        if use_size != 0.0 and not (border < u < W - 1 - border and border < v < H - 1 - border):
            continue
        e0, e1, e2 = u - uv_i[n, 0], v - uv_i[n, 1], np.log(Pz) - logz_i[n]
        if not (np.isfinite(e0) and np.isfinite(e1) and np.isfinite(e2)):
            continue
        # rows of dE/dP: [fx/z, 0, -fx x/z^2], [0, fy/z, -fy y/z^2], [0, 0, 1/z], times s R
        D0, D2 = fx * iz, -fx * Px * iz * iz
        cost += _accumulate(G, row, D0 * T[0, 0] + D2 * T[2, 0], D0 * T[0, 1] + D2 * T[2, 1],
                            D0 * T[0, 2] + D2 * T[2, 2], Xx, Xy, Xz, sq[n, 0], e0, k, loss, jacobian)
        D1, D2 = fy * iz, -fy * Py * iz * iz
        cost += _accumulate(G, row, D1 * T[1, 0] + D2 * T[2, 0], D1 * T[1, 1] + D2 * T[2, 1],
                            D1 * T[1, 2] + D2 * T[2, 2], Xx, Xy, Xz, sq[n, 1], e1, k, loss, jacobian)
        cost += _accumulate(G, row, iz * T[2, 0], iz * T[2, 1], iz * T[2, 2], Xx, Xy, Xz, sq[n, 2], e2,
                            k, loss, jacobian)
    return cost


def _ray_all(Xu_i, d_i, X_j, sq, T, k, loss, jacobian, Gs, costs):
    n = X_j.shape[0]
    step = (n + CHUNKS - 1) // CHUNKS
    for c in _prange(CHUNKS):
        row = np.empty(8)
        costs[c] = _ray_chunk(Xu_i, d_i, X_j, sq, T, k, loss, jacobian, c * step, min(n, (c + 1) * step),
                              Gs[c], row)


def _pixel_all(X_j, uv_i, logz_i, sq, T, cam, k, loss, jacobian, Gs, costs):
    n = X_j.shape[0]
    step = (n + CHUNKS - 1) // CHUNKS
    for c in _prange(CHUNKS):
        row = np.empty(8)
        costs[c] = _pixel_chunk(X_j, uv_i, logz_i, sq, T, cam, k, loss, jacobian, c * step,
                                min(n, (c + 1) * step), Gs[c], row)


def _reduce(Gs, costs, weight, G):
    """G = weight * (sum of the chunks' upper triangles, mirrored); return weight * summed cost."""
    for p in range(8):
        for q in range(p, 8):
            acc = 0.0
            for c in range(Gs.shape[0]):
                acc += Gs[c, p, q]
            G[p, q] = weight * acc
            G[q, p] = weight * acc
    cost = 0.0
    for c in range(costs.shape[0]):
        cost += costs[c]
    return weight * cost


def _cholesky_upper(G, R):
    """R upper triangular with R^T R = G; False (R undefined) when G is not positive definite."""
    n = G.shape[0]
    for i in range(n):
        for j in range(n):
            R[i, j] = 0.0
    for j in range(n):
        d = G[j, j]
        for k in range(j):
            d -= R[k, j] * R[k, j]
        if not d > 0.0:
            return False
        R[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            v = G[j, i]
            for k in range(j):
                v -= R[k, j] * R[k, i]
            R[j, i] = v / R[j, j]
    return True


def _rows(R, Ad, err, Hi, Hj):
    """err = R[:, 7], Hj = R[:, :7] and, for a two-key factor (Ad (7, 7)), Hi = -Hj Ad."""
    for p in range(8):
        err[p] = R[p, 7]
        for c in range(7):
            Hj[p, c] = R[p, c]
    if Ad.shape[0] == 7:
        for p in range(8):
            for c in range(7):
                acc = 0.0
                for k in range(7):
                    acc -= R[p, k] * Ad[k, c]
                Hi[p, c] = acc


def _finish(Gs, costs, weight, Ad, jacobian, G, R, err, Hi, Hj):
    """Reduce the chunks, factor G and fill the outputs; (positive definite, cost)."""
    cost = _reduce(Gs, costs, weight, G)
    if not jacobian:
        return True, cost
    ok = _cholesky_upper(G, R)
    if ok:
        _rows(R, Ad, err, Hi, Hj)
    return ok, cost


def _normalise(M):
    """Our (4, 4) pose from a gtsam.Similarity3 matrix ``[[R, t_g], [0, 1/s]]``."""
    T = np.empty((4, 4))
    for a in range(4):
        for b in range(4):
            T[a, b] = M[a, b] / M[3, 3]
    return T


def _ray_system(Xu_i, d_i, X_j, sq, M, Ad, k, loss, weight, jacobian, Gs, costs, G, R, err, Hi, Hj):
    _ray_all(Xu_i, d_i, X_j, sq, _normalise(M), k, loss, jacobian, Gs, costs)
    return _finish(Gs, costs, weight, Ad, jacobian, G, R, err, Hi, Hj)


def _pixel_system(X_j, uv_i, logz_i, sq, M, cam, Ad, k, loss, weight, jacobian, Gs, costs, G, R, err, Hi, Hj):
    _pixel_all(X_j, uv_i, logz_i, sq, _normalise(M), cam, k, loss, jacobian, Gs, costs)
    return _finish(Gs, costs, weight, Ad, jacobian, G, R, err, Hi, Hj)


_prange = range


def _renamed(f, name: str):
    """A copy of function ``f`` named ``name``: numba names its cache files by the function's name,
    so the serial and the parallel compilation of one function must not share it."""
    g = types.FunctionType(f.__code__, f.__globals__, name, f.__defaults__, f.__closure__)
    g.__qualname__ = name
    return g


def _compile() -> bool:
    """Replace the kernels of this module by their compiled versions (called by :func:`ready`,
    under :func:`factors.jit.load`'s lock). Entry points called from Python get explicit
    signatures, so nothing compiles after this."""
    global _prange, _rho_w, _act, _accumulate, _ray_chunk, _pixel_chunk, _ray_all, _pixel_all, _ray_parallel, \
        _pixel_parallel, _reduce, _cholesky_upper, _rows, _finish, _normalise, _ray_system, _pixel_system
    import numba
    from numba import types as nt

    f8, i8, b1 = nt.float64, nt.int64, nt.boolean
    v1, v2, v3 = f8[::1], f8[:, ::1], f8[:, :, ::1]  # C-contiguous data and outputs
    m2 = f8[:, :]  # matrices from GTSAM, in any layout
    inner = jit.njit(nogil=True)
    _prange = numba.prange
    _rho_w, _act, _accumulate, _ray_chunk, _pixel_chunk, _ray_all, _pixel_all, _reduce, _rows = (
        inner(f) for f in (_rho_w, _act, _accumulate, _ray_chunk, _pixel_chunk, _ray_all, _pixel_all, _reduce,
                           _rows))
    _normalise = jit.njit([(m2,)], nogil=True)(_normalise)
    _cholesky_upper = jit.njit([(v2, v2)], nogil=True)(_cholesky_upper)
    _finish = jit.njit([(v3, v1, f8, m2, b1, v2, v2, v1, v2, v2)], nogil=True)(_finish)
    parallel = jit.njit([(v2, v1, v2, v2, v2, f8, i8, b1, v3, v1)], nogil=True, parallel=True)
    _ray_parallel = parallel(_renamed(_ray_all.py_func, "_ray_parallel"))
    parallel = jit.njit([(v2, v2, v1, v2, v2, v1, f8, i8, b1, v3, v1)], nogil=True, parallel=True)
    _pixel_parallel = parallel(_renamed(_pixel_all.py_func, "_pixel_parallel"))
    _ray_system = jit.njit([(v2, v1, v2, v2, m2, m2, f8, i8, f8, b1, v3, v1, v2, v2, v1, v2, v2)],
                           nogil=True)(_ray_system)
    _pixel_system = jit.njit([(v2, v2, v1, v2, m2, v1, m2, f8, i8, f8, b1, v3, v1, v2, v2, v1, v2, v2)],
                             nogil=True)(_pixel_system)
    return True


def ready() -> bool:
    """Whether the compiled kernels are usable in this process: compiles them on the first call
    (or loads them from the cache, see :mod:`factors.jit`); False without numba, or after a failure
    to compile or load them (logged once)."""
    return bool(jit.load(__name__, _compile, [__file__]))


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _m(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


class System:
    """Outputs of one compiled evaluation: G (8, 8) weighted Gram, and when it is positive
    definite its factor's rows ``err`` (8,), ``Hi``, ``Hj`` (8, 7); ``cost`` is weight * sum rho."""

    __slots__ = ("G", "R", "err", "Hi", "Hj", "ok", "cost")

    def __init__(self):
        self.G, self.R = np.empty((8, 8)), np.empty((8, 8))
        self.err, self.Hi, self.Hj = np.empty(8), np.empty((8, 7)), np.empty((8, 7))


_NO_AD = np.zeros((0, 0))


def ray_system(Xu_i: np.ndarray, d_i: np.ndarray, X_j: np.ndarray, sqrt_info: np.ndarray, M: np.ndarray,
               Ad: Optional[np.ndarray], k: float, loss: int, weight: float = 1.0, jacobian: bool = True) -> System:
    """The ray + distance residual (:func:`kernels.ray_dist_residual`) as a compressed system.

    Args:
        Xu_i: (N, 3) unit rays ``X_i / |X_i|``; d_i: (N,) distances ``|X_i|``; X_j: (N, 3);
            sqrt_info: (N, 4); all float64 C-contiguous.
        M: (4, 4) ``gtsam.Similarity3.matrix()`` of ``T_ij``; Ad: (7, 7) ``Ad(T_ij^-1)`` for a
            two-key factor, or None (one key). loss: ``robust.LOSS_CODES``.
    """
    out, Gs, costs = System(), np.zeros((CHUNKS, 8, 8)), np.zeros(CHUNKS)
    Xu_i, d_i, X_j, sqrt_info, M = _c(Xu_i), _c(d_i), _c(X_j), _c(sqrt_info), _m(M)
    Ad = _NO_AD if Ad is None else _m(Ad)
    if _parallel(len(X_j)):
        _ray_parallel(Xu_i, d_i, X_j, sqrt_info, _normalise(M), float(k), int(loss), bool(jacobian), Gs, costs)
        out.ok, out.cost = _finish(Gs, costs, float(weight), Ad, bool(jacobian), out.G, out.R, out.err, out.Hi,
                                   out.Hj)
    else:
        out.ok, out.cost = _ray_system(Xu_i, d_i, X_j, sqrt_info, M, Ad, float(k), int(loss), float(weight),
                                       bool(jacobian), Gs, costs, out.G, out.R, out.err, out.Hi, out.Hj)
    return out


def pixel_system(X_j: np.ndarray, uv_i: np.ndarray, logz_i: np.ndarray, sqrt_info: np.ndarray, M: np.ndarray,
                 cam: np.ndarray, Ad: Optional[np.ndarray], k: float, loss: int, weight: float = 1.0,
                 jacobian: bool = True) -> System:
    """The pixel + log-depth residual (:func:`kernels.pixel_logdepth_residual`) as a compressed system.

    Args:
        cam: (9,) ``[fx, fy, cx, cy, W, H, border, depth_eps, use_size]``; uv_i (N, 2), logz_i (N,),
            sqrt_info (N, 3); the rest as :func:`ray_system`.
    """
    out, Gs, costs = System(), np.zeros((CHUNKS, 8, 8)), np.zeros(CHUNKS)
    X_j, uv_i, logz_i, sqrt_info, M, cam = _c(X_j), _c(uv_i), _c(logz_i), _c(sqrt_info), _m(M), _c(cam)
    Ad = _NO_AD if Ad is None else _m(Ad)
    if _parallel(len(X_j)):
        _pixel_parallel(X_j, uv_i, logz_i, sqrt_info, _normalise(M), cam, float(k), int(loss), bool(jacobian), Gs,
                        costs)
        out.ok, out.cost = _finish(Gs, costs, float(weight), Ad, bool(jacobian), out.G, out.R, out.err, out.Hi,
                                   out.Hj)
    else:
        out.ok, out.cost = _pixel_system(X_j, uv_i, logz_i, sqrt_info, M, cam, Ad, float(k), int(loss),
                                         float(weight), bool(jacobian), Gs, costs, out.G, out.R, out.err, out.Hi,
                                         out.Hj)
    return out


def cholesky_upper(G: np.ndarray) -> Optional[np.ndarray]:
    """Upper-triangular R (8, 8) with ``R^T R = G``, or None when G is not positive definite."""
    R = np.empty((8, 8))
    return R if _cholesky_upper(np.ascontiguousarray(G, dtype=np.float64), R) else None
