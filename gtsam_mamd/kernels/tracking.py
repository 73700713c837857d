"""numba kernels of the tracker's IRLS step: residual, Jacobian and Gram matrix in one pass.

Each kernel computes, for N matches at the pose ``T`` (4, 4), what
:func:`factors.kernels.normal_equations` computes from :func:`factors.kernels.ray_dist_residual`
or :func:`factors.kernels.pixel_logdepth_residual`: the (8, 8) IRLS-weighted Gram matrix of
``[s J | s e]`` and the robust cost, without materialising e (N, C) or J (N, C, 7). Everything is
float64 whatever the inputs' dtype (float32 inputs are taken as they are and converted exactly).
Matches are summed in :data:`CHUNKS` fixed blocks (in parallel), each in a stack scratch array
(:func:`_local_gram`) written out once, and the blocks in order, so the result does not depend on
the thread count.
Components with ``sqrt_info == 0`` (excluded matches) are skipped.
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


@intrinsic
def _local_gram(typingctx):
    """A zeroed (9, 8) float64 scratch array on the stack: rows 0-7 a chunk's Gram, row 8 one
    component's row. Stack memory aliases no input, so LLVM keeps the entries in registers (or
    spill slots) across the loop over matches, instead of storing and reloading them."""
    array_type = nt.float64[:, ::1]

    def codegen(context, builder, signature, args):
        array = context.make_array(array_type)(context, builder)
        data = cgutils.alloca_once(builder, ir.DoubleType(), size=72)
        cgutils.memset(builder, data, context.get_constant(nt.intp, 72 * 8), 0)
        context.populate_array(array, data=data, shape=(context.get_constant(nt.intp, 9), context.get_constant(nt.intp, 8)),
                               strides=(context.get_constant(nt.intp, 64), context.get_constant(nt.intp, 8)),
                               itemsize=context.get_constant(nt.intp, 8), meminfo=None)
        return array._getvalue()

    return array_type(), codegen


@njit(inline="always")
def _accumulate(G, s, e, k, loss):
    """Add component ``s * [J | e]`` (``G[8, :7] = J``) with its IRLS weight to ``G[:8]``; return its cost."""
    b = s * e
    a = abs(b)
    if loss == 0:
        w = 1.0 if a <= k else k / max(a, 1e-30)
        cost = 0.5 * b * b if a <= k else k * a - 0.5 * k * k
    elif loss == 1:
        r = (b / k) ** 2
        w = 1.0 / (1.0 + r)
        cost = 0.5 * k * k * np.log1p(r)
    else:
        w = 1.0
        cost = 0.5 * b * b
    for i in range(7):
        G[8, i] *= s
    G[8, 7] = b
    for i in range(8):
        wi = w * G[8, i]
        for j in range(i, 8):
            G[i, j] += wi * G[8, j]
    return cost


@njit(inline="always")
def _chain_row(D0, D1, D2, sR, X0, X1, X2, G):
    """``G[8, :7]`` = Jacobian of a residual component with ``de/dP = D`` (see ``factors.kernels._chain``)."""
    a0 = D0 * sR[0, 0] + D1 * sR[1, 0] + D2 * sR[2, 0]
    a1 = D0 * sR[0, 1] + D1 * sR[1, 1] + D2 * sR[2, 1]
    a2 = D0 * sR[0, 2] + D1 * sR[1, 2] + D2 * sR[2, 2]
    G[8, 0] = X1 * a2 - X2 * a1
    G[8, 1] = X2 * a0 - X0 * a2
    G[8, 2] = X0 * a1 - X1 * a0
    G[8, 3] = a0
    G[8, 4] = a1
    G[8, 5] = a2
    G[8, 6] = a0 * X0 + a1 * X1 + a2 * X2


@njit(inline="always")
def _store(G, part):
    """Write a chunk's Gram (the upper triangle of ``G[:8]``) to ``part`` (8, 8), once."""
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
        G = _local_gram()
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
                _chain_row((1.0 - r0 * r0) / d, -r0 * r1 / d, -r0 * r2 / d, sR, X0, X1, X2, G)
                cost += _accumulate(G, s, r0 - rays_i[n, 0], k, loss)
            s = np.float64(sqrt_info[n, 1])
            if s != 0:
                _chain_row(-r1 * r0 / d, (1.0 - r1 * r1) / d, -r1 * r2 / d, sR, X0, X1, X2, G)
                cost += _accumulate(G, s, r1 - rays_i[n, 1], k, loss)
            s = np.float64(sqrt_info[n, 2])
            if s != 0:
                _chain_row(-r2 * r0 / d, -r2 * r1 / d, (1.0 - r2 * r2) / d, sR, X0, X1, X2, G)
                cost += _accumulate(G, s, r2 - rays_i[n, 2], k, loss)
            s = np.float64(sqrt_info[n, 3])
            if s != 0:
                _chain_row(r0, r1, r2, sR, X0, X1, X2, G)
                cost += _accumulate(G, s, d - dist_i[n], k, loss)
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
        G = _local_gram()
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
                _chain_row(fx * iz, 0.0, -fx * x * iz * iz, sR, X0, X1, X2, G)
                cost += _accumulate(G, s, e0, k, loss)
            s = np.float64(sqrt_info[n, 1])
            if s != 0:
                _chain_row(0.0, fy * iz, -fy * y * iz * iz, sR, X0, X1, X2, G)
                cost += _accumulate(G, s, e1, k, loss)
            s = np.float64(sqrt_info[n, 2])
            if s != 0:
                _chain_row(0.0, 0.0, iz, sR, X0, X1, X2, G)
                cost += _accumulate(G, s, e2, k, loss)
        _store(G, parts[c])
        costs[c] = cost
    return _symmetrise_sum(parts, costs)
