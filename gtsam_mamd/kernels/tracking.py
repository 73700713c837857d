"""numba kernels of the tracker's IRLS step: residual, Jacobian and Gram matrix in one pass.

Each kernel computes, for N matches at the pose ``T`` (4, 4), what
:func:`factors.kernels.normal_equations` computes from :func:`factors.kernels.ray_dist_residual`
or :func:`factors.kernels.pixel_logdepth_residual`: the (8, 8) IRLS-weighted Gram matrix of
``[s J | s e]`` and the robust cost, without materialising e (N, C) or J (N, C, 7). Everything is
float64 whatever the inputs' dtype (float32 inputs are taken as they are and converted exactly).
Matches are summed in :data:`CHUNKS` fixed blocks (in parallel), each in a stack scratch array
(:func:`_scratch`) written out once, and the blocks in order, so the result does not depend on
the thread count.
Components with ``sqrt_info == 0`` (excluded matches) are skipped. A match's components are first
summed into 3x3 moments (:func:`_component`) whose ``N A N^T`` enters the Gram once
(:func:`_add_match`): a third of the multiply-adds of ``J^T J`` per component, in a different but
fixed order, so equal to the torch path to rounding (about 1e-15 relative), on every CPU alike.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import prange
from numba import types as nt
from numba.core import cgutils
from numba.extending import intrinsic

from factors.jit import njit

#: Fixed number of partial sums (independent of the thread count).
CHUNKS = 64


@intrinsic(prefer_literal=True)
def _scratch(typingctx, rows, cols):
    """A zeroed (rows, cols) float64 array on the stack (both literal ints). Stack memory aliases no
    input, so LLVM keeps its entries in registers (or spill slots) across the loop over matches,
    instead of storing and reloading them."""
    if not (isinstance(rows, nt.IntegerLiteral) and isinstance(cols, nt.IntegerLiteral)):
        return None
    R, C = rows.literal_value, cols.literal_value
    array_type = nt.float64[:, ::1]

    def codegen(context, builder, signature, args):
        array = context.make_array(array_type)(context, builder)
        data = cgutils.alloca_once(builder, ir.DoubleType(), size=R * C)
        cgutils.memset(builder, data, context.get_constant(nt.intp, R * C * 8), 0)
        intp = context.get_constant
        context.populate_array(array, data=data, shape=(intp(nt.intp, R), intp(nt.intp, C)),
                               strides=(intp(nt.intp, 8 * C), intp(nt.intp, 8)), itemsize=intp(nt.intp, 8),
                               meminfo=None)
        return array._getvalue()

    return array_type(rows, cols), codegen


@njit(inline="always")
def _component(m, D0, D1, D2, sR, s, e, k, loss):
    """Add one residual component (derivative ``de/dP = D``, whitening ``s``, residual ``e``) with its
    IRLS weight w to a match's moments ``m`` (1, 10); return its robust cost.

    With ``a = D sR`` (the component's Jacobian is ``N a``, ``N = [[X]x; I; X^T]``, see
    ``factors.kernels._chain``) and ``b = s e``: ``m[0, :6]`` += the upper triangle of
    ``w s^2 a a^T`` (A), ``m[0, 6:9]`` += ``w s b a`` (g), ``m[0, 9]`` += ``w b^2`` (h)."""
    b = s * e
    r = abs(b)
    if loss == 0:
        w = 1.0 if r <= k else k / max(r, 1e-30)
        cost = 0.5 * b * b if r <= k else k * r - 0.5 * k * k
    elif loss == 1:
        q = (b / k) ** 2
        w = 1.0 / (1.0 + q)
        cost = 0.5 * k * k * np.log1p(q)
    else:
        w = 1.0
        cost = 0.5 * b * b
    a0 = D0 * sR[0, 0] + D1 * sR[1, 0] + D2 * sR[2, 0]
    a1 = D0 * sR[0, 1] + D1 * sR[1, 1] + D2 * sR[2, 1]
    a2 = D0 * sR[0, 2] + D1 * sR[1, 2] + D2 * sR[2, 2]
    c = w * s * s
    m[0, 0] += c * a0 * a0
    m[0, 1] += c * a0 * a1
    m[0, 2] += c * a0 * a2
    m[0, 3] += c * a1 * a1
    m[0, 4] += c * a1 * a2
    m[0, 5] += c * a2 * a2
    f = w * s * b
    m[0, 6] += f * a0
    m[0, 7] += f * a1
    m[0, 8] += f * a2
    m[0, 9] += w * b * b
    return cost


@njit(inline="always")
def _add_match(G, m, X0, X1, X2):
    """Add one match's ``N A N^T``, ``N g`` and h (moments ``m`` of :func:`_component`, then zeroed)
    to the upper triangle of the Gram ``G`` (8, 8): rotation, translation, scale, right-hand side.

    The blocks are ``[X]x A [X]x^T``, ``[X]x A``, ``X x (A X)``, ``A``, ``A X``, ``X . A X`` and
    ``[X x g, g, X . g]``: a third of the multiply-adds of summing ``J^T J`` per component."""
    A00, A01, A02, A11, A12, A22 = m[0, 0], m[0, 1], m[0, 2], m[0, 3], m[0, 4], m[0, 5]
    g0, g1, g2 = m[0, 6], m[0, 7], m[0, 8]
    # C = [X]x A, rows of [X]x: (0, -X2, X1), (X2, 0, -X0), (-X1, X0, 0)
    C00, C01, C02 = X1 * A02 - X2 * A01, X1 * A12 - X2 * A11, X1 * A22 - X2 * A12
    C10, C11, C12 = X2 * A00 - X0 * A02, X2 * A01 - X0 * A12, X2 * A02 - X0 * A22
    C20, C21, C22 = X0 * A01 - X1 * A00, X0 * A11 - X1 * A01, X0 * A12 - X1 * A02
    y0 = A00 * X0 + A01 * X1 + A02 * X2
    y1 = A01 * X0 + A11 * X1 + A12 * X2
    y2 = A02 * X0 + A12 * X1 + A22 * X2
    G[0, 0] += X1 * C02 - X2 * C01
    G[0, 1] += X2 * C00 - X0 * C02
    G[0, 2] += X0 * C01 - X1 * C00
    G[1, 1] += X2 * C10 - X0 * C12
    G[1, 2] += X0 * C11 - X1 * C10
    G[2, 2] += X0 * C21 - X1 * C20
    G[0, 3] += C00
    G[0, 4] += C01
    G[0, 5] += C02
    G[1, 3] += C10
    G[1, 4] += C11
    G[1, 5] += C12
    G[2, 3] += C20
    G[2, 4] += C21
    G[2, 5] += C22
    G[0, 6] += X1 * y2 - X2 * y1
    G[1, 6] += X2 * y0 - X0 * y2
    G[2, 6] += X0 * y1 - X1 * y0
    G[0, 7] += X1 * g2 - X2 * g1
    G[1, 7] += X2 * g0 - X0 * g2
    G[2, 7] += X0 * g1 - X1 * g0
    G[3, 3] += A00
    G[3, 4] += A01
    G[3, 5] += A02
    G[4, 4] += A11
    G[4, 5] += A12
    G[5, 5] += A22
    G[3, 6] += y0
    G[4, 6] += y1
    G[5, 6] += y2
    G[3, 7] += g0
    G[4, 7] += g1
    G[5, 7] += g2
    G[6, 6] += X0 * y0 + X1 * y1 + X2 * y2
    G[6, 7] += X0 * g0 + X1 * g1 + X2 * g2
    G[7, 7] += m[0, 9]
    for i in range(10):
        m[0, i] = 0.0


@njit(inline="always")
def _store(G, part):
    """Write a chunk's Gram (the upper triangle of ``G``) to ``part`` (8, 8), once."""
    for i in range(8):
        for j in range(i, 8):
            part[i, j] = G[i, j]


@njit()
def _symmetrise_sum(parts, costs):
    G = np.zeros((8, 8))
    for c in range(parts.shape[0]):
        G += parts[c]
    for i in range(8):
        for j in range(i):
            G[i, j] = G[j, i]
    return G, costs.sum()


@njit([(dt[:, ::1], nt.float64[:, ::1], nt.float64[::1]) for dt in (nt.float32, nt.float64)], parallel=True)
def rays_and_distances(X, rays, dist):
    """``dist = max(|X|, 1e-12)`` and ``rays = X / dist`` (float64) of points X (N, 3): the target
    side of :func:`ray_dist_gram`, computed once per solve."""
    for n in prange(X.shape[0]):
        Y0, Y1, Y2 = np.float64(X[n, 0]), np.float64(X[n, 1]), np.float64(X[n, 2])
        d = max(np.sqrt(Y0 * Y0 + Y1 * Y1 + Y2 * Y2), 1e-12)
        dist[n] = d
        rays[n, 0] = Y0 / d
        rays[n, 1] = Y1 / d
        rays[n, 2] = Y2 / d


_C2 = nt.float64[:, ::1]


@njit([(nt.float64[:, ::1], nt.float64[::1], dt[:, ::1], dt[:, ::1], _C2, nt.float64, nt.int64)
       for dt in (nt.float32, nt.float64)], parallel=True)
def ray_dist_gram(rays_i, dist_i, X_j, sqrt_info, T, k, loss):
    """Gram of the ray + distance residual ``[psi(P) - psi(X_i), |P| - |X_i|]``, ``P = T X_j``.

    Args:
        rays_i, dist_i: (N, 3) rays and (N,) distances of X_i (:func:`rays_and_distances`);
            X_j: (N, 3) points and sqrt_info: (N, 4), both float32 or both float64 (converted
            exactly); T: (4, 4) float64; all C-contiguous; k: robust threshold; loss: a
            :data:`gtsam_mamd.kernels.LOSS_CODES` value.

    Returns:
        G (8, 8) float64 and the robust cost.
    """
    N = X_j.shape[0]
    sR = T[:3, :3]
    parts = np.zeros((CHUNKS, 8, 8))
    costs = np.zeros(CHUNKS)
    size = (N + CHUNKS - 1) // CHUNKS
    for c in prange(CHUNKS):
        G = _scratch(8, 8)
        m = _scratch(1, 10)
        cost = 0.0
        for n in range(c * size, min(N, (c + 1) * size)):
            if sqrt_info[n, 0] == 0 and sqrt_info[n, 1] == 0 and sqrt_info[n, 2] == 0 and sqrt_info[n, 3] == 0:
                continue
            X0, X1, X2 = np.float64(X_j[n, 0]), np.float64(X_j[n, 1]), np.float64(X_j[n, 2])
            P0 = sR[0, 0] * X0 + sR[0, 1] * X1 + sR[0, 2] * X2 + T[0, 3]
            P1 = sR[1, 0] * X0 + sR[1, 1] * X1 + sR[1, 2] * X2 + T[1, 3]
            P2 = sR[2, 0] * X0 + sR[2, 1] * X1 + sR[2, 2] * X2 + T[2, 3]
            d = max(np.sqrt(P0 * P0 + P1 * P1 + P2 * P2), 1e-12)
            r0, r1, r2 = P0 / d, P1 / d, P2 / d
            # rows of (I - r r^T) / d, the derivative of psi(P)
            s = np.float64(sqrt_info[n, 0])
            if s != 0:
                cost += _component(m, (1.0 - r0 * r0) / d, -r0 * r1 / d, -r0 * r2 / d, sR, s, r0 - rays_i[n, 0], k, loss)
            s = np.float64(sqrt_info[n, 1])
            if s != 0:
                cost += _component(m, -r1 * r0 / d, (1.0 - r1 * r1) / d, -r1 * r2 / d, sR, s, r1 - rays_i[n, 1], k, loss)
            s = np.float64(sqrt_info[n, 2])
            if s != 0:
                cost += _component(m, -r2 * r0 / d, -r2 * r1 / d, (1.0 - r2 * r2) / d, sR, s, r2 - rays_i[n, 2], k, loss)
            s = np.float64(sqrt_info[n, 3])
            if s != 0:
                cost += _component(m, r0, r1, r2, sR, s, d - dist_i[n], k, loss)
            _add_match(G, m, X0, X1, X2)
        _store(G, parts[c])
        costs[c] = cost
    return _symmetrise_sum(parts, costs)


@njit([(dt[:, ::1], dt[:, ::1], dt[::1], dt[:, ::1], _C2, nt.float64[:, :], nt.int64, nt.int64, nt.boolean, nt.float64,
        nt.float64, nt.float64, nt.int64) for dt in (nt.float32, nt.float64)], parallel=True)
def pixel_logdepth_gram(X_j, uv_i, logz_i, sqrt_info, T, K, W, H, check_size, border, depth_eps, k, loss):
    """Gram of the pixel + log-depth residual ``[fx Px/Pz + cx - u_i, fy Py/Pz + cy - v_i, log Pz - logz_i]``.

    Args:
        X_j: (N, 3) points; uv_i: (N, 2) pixels; logz_i: (N,) log depths; sqrt_info: (N, 3), all
            float32 or all float64 (converted exactly); T: (4, 4) float64; K: (3, 3) float64
            intrinsics; W, H, check_size, border: the border test (skipped unless ``check_size``);
            depth_eps: minimum predicted depth; k, loss: as :func:`ray_dist_gram`. A match whose
            prediction is invalid contributes nothing.

    Returns:
        G (8, 8) float64 and the robust cost.
    """
    N = X_j.shape[0]
    sR = T[:3, :3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    parts = np.zeros((CHUNKS, 8, 8))
    costs = np.zeros(CHUNKS)
    size = (N + CHUNKS - 1) // CHUNKS
    for c in prange(CHUNKS):
        G = _scratch(8, 8)
        m = _scratch(1, 10)
        cost = 0.0
        for n in range(c * size, min(N, (c + 1) * size)):
            X0, X1, X2 = np.float64(X_j[n, 0]), np.float64(X_j[n, 1]), np.float64(X_j[n, 2])
            x = sR[0, 0] * X0 + sR[0, 1] * X1 + sR[0, 2] * X2 + T[0, 3]
            y = sR[1, 0] * X0 + sR[1, 1] * X1 + sR[1, 2] * X2 + T[1, 3]
            z = sR[2, 0] * X0 + sR[2, 1] * X1 + sR[2, 2] * X2 + T[2, 3]
            if not z > depth_eps:
                continue
            iz = 1.0 / z
            u = fx * x * iz + cx
            v = fy * y * iz + cy
            if check_size and not (u > border and u < W - 1 - border and v > border and v < H - 1 - border):
                continue
            e0 = u - np.float64(uv_i[n, 0])
            e1 = v - np.float64(uv_i[n, 1])
            e2 = np.log(z) - np.float64(logz_i[n])
            if not (np.isfinite(e0) and np.isfinite(e1) and np.isfinite(e2)):
                continue
            s = np.float64(sqrt_info[n, 0])
            if s != 0:
                cost += _component(m, fx * iz, 0.0, -fx * x * iz * iz, sR, s, e0, k, loss)
            s = np.float64(sqrt_info[n, 1])
            if s != 0:
                cost += _component(m, 0.0, fy * iz, -fy * y * iz * iz, sR, s, e1, k, loss)
            s = np.float64(sqrt_info[n, 2])
            if s != 0:
                cost += _component(m, 0.0, 0.0, iz, sR, s, e2, k, loss)
            _add_match(G, m, X0, X1, X2)
        _store(G, parts[c])
        costs[c] = cost
    return _symmetrise_sum(parts, costs)
