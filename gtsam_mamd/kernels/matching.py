"""numba kernels of projective matching: the per-pixel LM and the descriptor window search.

They compute what :func:`gtsam_mamd.frontend.matching.project_rays` and
:func:`~gtsam_mamd.frontend.matching.refine_matches` compute, pixel by pixel, so that both give
the same pixels. The LM runs in the inputs' dtype (float32 or float64) with the torch path's order
of operations (the bilinear sample repeats ``grid_sample``'s normalise / unnormalise round trip),
without fast-math: sums run in source order without fused multiply-adds, so its output does not
depend on the CPU's vector width. The refinement scores quantised int16 descriptors in int32,
exact in any order, so it is vectorised freely. Loops run in parallel over pixels; each pixel's
result depends on nothing else, so the output does not depend on the thread count."""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import prange
from numba import types as nt
from numba.core import cgutils
from numba.extending import intrinsic

from factors.jit import njit

#: int16 channels per multiply-add block of the refinement (64 bytes: one cache line).
BLOCK = 32

# Slots of the per-dtype constant vector ``c`` (float32 literals would otherwise promote to float64).
_SX, _SY, _HALF_W, _HALF_H, _MAX_U, _MAX_V, _HI_U, _HI_V, _ONE, _LAM0, _THRESH, _UP, _DOWN = range(13)


def lm_constants(H: int, W: int, lambda_init: float, convergence_thresh: float, dtype) -> np.ndarray:
    """The constants of :func:`project_rays_kernel` for an H x W image, rounded to ``dtype`` as
    torch rounds Python scalars in tensor arithmetic."""
    return np.array([2.0 / (W - 1), 2.0 / (H - 1), (W - 1) / 2, (H - 1) / 2, W - 1, H - 1, W - 2, H - 2, 1.0,
                     lambda_init, convergence_thresh, 10.0, 0.1], dtype=dtype)


@njit(inline="always")
def _clamp(x, lo, hi):
    """``fmin(fmax(x, lo), hi)`` with NaN going to ``lo`` (as the torch path's ``_clamp``)."""
    if x != x:
        return lo
    return min(max(x, lo), hi)


@njit(inline="always")
def _lerp(img, b, ch, x0, y0, x1, y1, nw, ne, sw, se):
    """Channel ``ch`` of the bilinear sample with corner weights nw, ne, sw, se (torch's order)."""
    return (img[b, y0, x0, ch] * nw + img[b, y0, x1, ch] * ne) + img[b, y1, x0, ch] * sw + img[b, y1, x1, ch] * se


@njit(inline="always")
def _state(img, b, u, v, t0, t1, t2, c):
    """The LM state at real pixel (u, v) (see the torch path's ``_linearise``): the 6-tuple
    ``(gx.gx, gx.gy, gy.gy, gx.e, gy.e, e.e)``, in registers."""
    H, W = img.shape[1], img.shape[2]
    one = c[_ONE]
    # grid_sample(align_corners=True, padding_mode="border"): normalise, unnormalise, clip
    ix = ((u * c[_SX] - one) + one) * c[_HALF_W]
    iy = ((v * c[_SY] - one) + one) * c[_HALF_H]
    ix = min(max(ix, one - one), c[_MAX_U])
    iy = min(max(iy, one - one), c[_MAX_V])
    x0f = np.floor(ix)
    y0f = np.floor(iy)
    x0, y0 = int(x0f), int(y0f)
    w_ = ix - x0f
    e_ = one - w_
    n_ = iy - y0f
    s_ = one - n_
    nw, ne, sw, se = s_ * e_, s_ * w_, n_ * e_, n_ * w_
    x1 = min(x0 + 1, W - 1)
    y1 = min(y0 + 1, H - 1)
    if x0 + 1 > W - 1:
        ne = se = one - one
    if y0 + 1 > H - 1:
        sw = se = one - one
    r0 = _lerp(img, b, 0, x0, y0, x1, y1, nw, ne, sw, se)
    r1 = _lerp(img, b, 1, x0, y0, x1, y1, nw, ne, sw, se)
    r2 = _lerp(img, b, 2, x0, y0, x1, y1, nw, ne, sw, se)
    gx0 = _lerp(img, b, 3, x0, y0, x1, y1, nw, ne, sw, se)
    gx1 = _lerp(img, b, 4, x0, y0, x1, y1, nw, ne, sw, se)
    gx2 = _lerp(img, b, 5, x0, y0, x1, y1, nw, ne, sw, se)
    gy0 = _lerp(img, b, 6, x0, y0, x1, y1, nw, ne, sw, se)
    gy1 = _lerp(img, b, 7, x0, y0, x1, y1, nw, ne, sw, se)
    gy2 = _lerp(img, b, 8, x0, y0, x1, y1, nw, ne, sw, se)
    norm = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    e0 = r0 / norm - t0
    e1 = r1 / norm - t1
    e2 = r2 / norm - t2
    return (gx0 * gx0 + gx1 * gx1 + gx2 * gx2, gx0 * gy0 + gx1 * gy1 + gx2 * gy2, gy0 * gy0 + gy1 * gy1 + gy2 * gy2,
            gx0 * e0 + gx1 * e1 + gx2 * e2, gy0 * e0 + gy1 * e1 + gy2 * e2, e0 * e0 + e1 * e1 + e2 * e2)


@njit([(dt[:, :, :, ::1], dt[:, :, ::1], dt[:, :, ::1], nt.int64, dt[::1], dt[:, :, ::1], nt.boolean[:, ::1])
       for dt in (nt.float32, nt.float64)], parallel=True)
def project_rays_kernel(img, targets, p_init, max_iter, c, p_out, converged):
    """Per-pixel Levenberg-Marquardt of ``project_rays``, its state in registers (nothing is
    allocated per pixel).

    Args:
        img: (B, H, W, 9) ray image; targets: (B, N, 3) unit rays; p_init: (B, N, 2) start pixels,
            all of one float dtype; max_iter: LM iterations; c: :func:`lm_constants`.
        p_out: (B, N, 2) output pixels (u, v); converged: (B, N) output flags.
    """
    B, N = targets.shape[0], targets.shape[1]
    one = c[_ONE]
    for bn in prange(B * N):
        b, n = bn // N, bn % N
        t0, t1, t2 = targets[b, n, 0], targets[b, n, 1], targets[b, n, 2]
        u = _clamp(p_init[b, n, 0], one, c[_HI_U])
        v = _clamp(p_init[b, n, 1], one, c[_HI_V])
        s0, s1, s2, s3, s4, s5 = _state(img, b, u, v, t0, t1, t2, c)
        lam = c[_LAM0]
        for _ in range(max_iter):
            a00 = s0 + lam
            a11 = s2 + lam
            det_inv = one / (a00 * a11 - s1 * s1)
            u_new = _clamp(u + det_inv * (s1 * s4 - a11 * s3), one, c[_HI_U])
            v_new = _clamp(v + det_inv * (s1 * s3 - a00 * s4), one, c[_HI_V])
            n0, n1, n2, n3, n4, n5 = _state(img, b, u_new, v_new, t0, t1, t2, c)
            if n5 < s5:
                lam = lam * c[_DOWN]
                u, v = u_new, v_new
                s0, s1, s2, s3, s4, s5 = n0, n1, n2, n3, n4, n5
            else:
                lam = lam * c[_UP]
        p_out[b, n, 0] = u
        p_out[b, n, 1] = v
        converged[b, n] = max_iter > 0 and s5 < c[_THRESH]


@njit([(dt[:, :, :, ::1], nt.int64, nt.float64, nt.int16[:, :, :, ::1]) for dt in (nt.float32, nt.float64)],
      parallel=True)
def quantise_kernel(D, pad, scale, out):
    """Integer descriptors of the refinement: ``rint(scale * clip(D, -1, 1))``, NaN as 0.

    Args:
        D: (B, H, W, d) descriptors, float32 or float64.
        pad: zero pixels around the image (``radius * dilation_max`` for the table, 0 for queries).
        scale: a power of two (so the product is exact), at most 2 ** 15 - 1.
        out: (B, H + 2 pad, W + 2 pad, P) int16, P >= d; the border and channels d.. are zeroed.
    """
    B, H, W, d = D.shape
    Hp = out.shape[1]
    for bv in prange(B * Hp):
        b, v = bv // Hp, bv % Hp - pad
        row = out[b, bv % Hp]
        row[:] = 0
        if v < 0 or v >= H:
            continue
        for u in range(W):
            for ch in range(d):
                x = D[b, v, u, ch]
                q = np.int16(np.rint(min(max(x, -1.0), 1.0) * scale))
                row[u + pad, ch] = q if x == x else 0


@intrinsic
def _dot_block(typingctx, table, a, query, b):
    """``sum_i table[a + i] * query[b + i]`` over :data:`BLOCK` int16 elements of two 1-D arrays
    (unchecked offsets), in int32: one vector multiply and an add reduction, which LLVM lowers for
    any vector width. Integer sums are exact in any order, so the result is too."""
    def codegen(context, builder, signature, args):
        wide = ir.VectorType(ir.IntType(32), BLOCK)

        def load(array_type, array, offset):
            data = context.make_array(array_type)(context, builder, array).data
            ptr = builder.bitcast(builder.gep(data, [offset]), ir.VectorType(ir.IntType(16), BLOCK).as_pointer())
            return builder.sext(builder.load(ptr, align=2), wide)

        products = builder.mul(load(signature.args[0], args[0], args[1]), load(signature.args[2], args[2], args[3]))
        reduce = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(32), [wide]),
                                                f"llvm.vector.reduce.add.v{BLOCK}i32")
        return builder.call(reduce, [products])

    return nt.int32(table, a, query, b), codegen


@njit([(nt.int16[:, :, :, ::1], nt.int16[:, :, :, ::1], nt.int64[:, :, ::1], nt.int64, nt.int64, nt.int32, nt.int64,
        nt.int64[:, :, ::1])], parallel=True)
def refine_kernel(table, query, p1, radius, dilation_max, floor, strip, out):
    """Coarse-to-fine descriptor search of ``refine_matches`` on integer descriptors.

    Each pixel runs all its levels in turn; pixels go in column strips of ``strip`` pixels, row
    after row, so that the table rows one strip's levels read stay in cache.

    Args:
        table: (B, H + 2R, W + 2R, P) int16 descriptors of image 1 (:func:`quantise_kernel`,
            R = radius * dilation_max, P a multiple of :data:`BLOCK`); query: (B, H, W, P) int16
            descriptors of image 2.
        p1: (B, N, 2) int64 start pixels (u, v), inside the image; radius, dilation_max: the
            window; floor: the starting best score; strip: strip width in pixels.
        out: (B, N, 2) int64 refined pixels.
    """
    B, H, W, P = query.shape
    R = radius * dilation_max
    Hp, Wp = table.shape[1], table.shape[2]
    T = table.reshape(table.size)
    Q = query.reshape(query.size)
    strips = (W + strip - 1) // strip
    for bs in prange(B * strips):
        b, s = bs // strips, bs % strips
        for v in range(H):
            for u in range(s * strip, min(W, (s + 1) * strip)):
                n = v * W + u
                q = (b * H * W + n) * P
                u0, v0 = p1[b, n, 0], p1[b, n, 1]
                best = floor
                for dilation in range(dilation_max, 0, -1):
                    top = np.int32(-2147483648)
                    bu, bv = u0, v0
                    step = dilation * Wp * P  # one candidate down
                    for a in range(-radius, radius + 1):  # u-major scan, as the torch path's offsets
                        uu = u0 + a * dilation
                        row = ((b * Hp + v0 - radius * dilation + R) * Wp + uu + R) * P
                        for k in range(-radius, radius + 1):
                            score = _dot_block(T, row, Q, q)
                            for i in range(BLOCK, P, BLOCK):
                                score = np.int32(score + _dot_block(T, row + i, Q, q + i))
                            if score > top:
                                top, bu, bv = score, uu, v0 + k * dilation
                            row += step
                    if top > best:
                        best, u0, v0 = top, bu, bv
                out[b, n, 0] = u0
                out[b, n, 1] = v0
