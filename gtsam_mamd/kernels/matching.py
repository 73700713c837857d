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
        out: (B, H + 2 pad + E, W + 2 pad, P) int16, P >= d, E >= 0 (:func:`rows_below` for the
            table); the border, the E rows below it and channels d.. are zeroed.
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


#: Candidates scored together, down one column of the window (the lanes of one int32 vector).
LANES = 8
#: The widest window :func:`refine_kernel` searches (a scan index packs the column in 8 bits).
MAX_RADIUS = 127


def rows_below(radius: int, dilation_max: int) -> int:
    """Zero table rows :func:`refine_kernel` needs below the image beyond ``radius * dilation_max``:
    the last group of :data:`LANES` candidates down a column reads past the window's last row."""
    side = 2 * radius + 1
    return (-side % LANES) * dilation_max


def _splat(builder, value, vector_type):
    """``value`` in every lane of ``vector_type``."""
    i32 = ir.IntType(32)
    one = builder.insert_element(ir.Constant(vector_type, ir.Undefined), value, i32(0))
    return builder.shuffle_vector(one, ir.Constant(vector_type, ir.Undefined),
                                  ir.Constant(vector_type, [i32(0)] * vector_type.count))


def _lanes(builder, a, start, count):
    """Lanes ``start .. start + count - 1`` of the vector ``a``."""
    i32 = ir.IntType(32)
    return builder.shuffle_vector(a, ir.Constant(a.type, ir.Undefined),
                                  ir.Constant(ir.VectorType(i32, count), [i32(start + i) for i in range(count)]))


def _pair_sums(builder, a, b):
    """``even(a ++ b) + odd(a ++ b)`` of two equal int32 vectors: the pairwise sums of ``a`` in the
    first half and those of ``b`` in the second (a horizontal add)."""
    i32 = ir.IntType(32)
    n = a.type.count
    even = ir.Constant(ir.VectorType(i32, n), [i32(2 * i) for i in range(n)])
    odd = ir.Constant(ir.VectorType(i32, n), [i32(2 * i + 1) for i in range(n)])
    return builder.add(builder.shuffle_vector(a, b, even), builder.shuffle_vector(a, b, odd))


def _quad_pair_sums(builder, a, b):
    """The pairwise sums of two int32 x 8 vectors within each half (x86's ``phaddd`` on 256 bits):
    ``[a0+a1, a2+a3, b0+b1, b2+b3, a4+a5, a6+a7, b4+b5, b6+b7]``."""
    i32 = ir.IntType(32)
    lanes = ir.VectorType(i32, 8)
    even = ir.Constant(lanes, [i32(i) for i in (0, 2, 8, 10, 4, 6, 12, 14)])
    odd = ir.Constant(lanes, [i32(i) for i in (1, 3, 9, 11, 5, 7, 13, 15)])
    return builder.add(builder.shuffle_vector(a, b, even), builder.shuffle_vector(a, b, odd))


def _transpose_sum(builder, sums):
    """Lane j: the sum of the 8 lanes of ``sums[j]``, for 8 int32 x 8 vectors."""
    i32 = ir.IntType(32)
    quads = [_quad_pair_sums(builder, sums[i], sums[i + 1]) for i in range(0, 8, 2)]
    # lanes of each: [c0 lo, c1 lo, c2 lo, c3 lo, c0 hi, c1 hi, c2 hi, c3 hi] (lo, hi: lanes 0-3, 4-7)
    halves = [_quad_pair_sums(builder, quads[i], quads[i + 1]) for i in (0, 2)]
    lo, hi = (builder.shuffle_vector(halves[0], halves[1], ir.Constant(ir.VectorType(i32, 8), [i32(i) for i in mask]))
              for mask in ((0, 1, 2, 3, 8, 9, 10, 11), (4, 5, 6, 7, 12, 13, 14, 15)))
    return builder.add(lo, hi)


def _reduce(builder, name, vector):
    """``llvm.vector.reduce.<name>`` of an int32 vector."""
    i32 = ir.IntType(32)
    fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i32, [vector.type]),
                                        f"llvm.vector.reduce.{name}.v{vector.type.count}i32")
    return builder.call(fn, [vector])


@intrinsic
def _level_best(typingctx, table, col0, col_step, step, side, query, q, blocks):
    """The first best candidate of one level's ``side`` x ``side`` window, in u-major scan order.

    Candidate (a, k) starts at ``table[col0 + a col_step + k step]`` and scores
    ``sum(table[...] * query[q ...])`` over ``blocks`` blocks of :data:`BLOCK` int16 channels, in
    int32 (exact in any order). :data:`LANES` candidates down a column are scored at once, their
    sums transposed into one vector, and each lane keeps its first strict maximum; lanes past the
    column's end read the zero rows of :func:`rows_below` and are dropped. Returns ``(score,
    256 a + k)`` of the maximum with the smallest scan index (``side`` at most 256). Offsets are
    unchecked; LLVM lowers the vector code for any vector width (one ``pmaddwd`` per 16 channels
    and six ``phaddd`` per 8 candidates on AVX2)."""
    def codegen(context, builder, signature, args):
        T, col0_, col_step_, step_, side_, Q, q_, blocks_ = args
        i16, i32, i64 = ir.IntType(16), ir.IntType(32), ir.IntType(64)
        wide = ir.VectorType(i32, BLOCK)
        lanes = ir.VectorType(i32, LANES)
        t_data = context.make_array(signature.args[0])(context, builder, T).data
        q_data = context.make_array(signature.args[5])(context, builder, Q).data

        def load(base, offset):
            ptr = builder.bitcast(builder.gep(base, [offset]), ir.VectorType(i16, BLOCK).as_pointer())
            return builder.sext(builder.load(ptr, align=2), wide)

        lane_ids = ir.Constant(lanes, [i32(j) for j in range(LANES)])
        side32 = builder.trunc(side_, i32)
        top = cgutils.alloca_once_value(builder, _splat(builder, i32(-2 ** 31), lanes))
        idx = cgutils.alloca_once_value(builder, ir.Constant(lanes, [i32(0)] * LANES))
        groups = builder.sdiv(builder.add(side_, i64(LANES - 1)), i64(LANES))
        zero = ir.Constant(lanes, [i32(0)] * LANES)
        with cgutils.for_range(builder, side_) as column:
            col = builder.add(col0_, builder.mul(column.index, col_step_))
            with cgutils.for_range(builder, groups) as group:
                g = builder.mul(group.index, i64(LANES))
                start = builder.add(col, builder.mul(g, step_))
                starts = [start]
                for _ in range(LANES - 1):
                    starts.append(builder.add(starts[-1], step_))
                acc = [cgutils.alloca_once_value(builder, zero) for _ in range(LANES)]
                with cgutils.for_range(builder, blocks_) as block:
                    offset = builder.mul(block.index, i64(BLOCK))
                    b = load(q_data, builder.add(q_, offset))
                    for j in range(LANES):
                        product = builder.mul(load(t_data, builder.add(starts[j], offset)), b)
                        pairs = _pair_sums(builder, _lanes(builder, product, 0, BLOCK // 2),
                                           _lanes(builder, product, BLOCK // 2, BLOCK // 2))
                        folded = builder.add(_lanes(builder, pairs, 0, LANES), _lanes(builder, pairs, LANES, LANES))
                        builder.store(builder.add(builder.load(acc[j]), folded), acc[j])
                score = _transpose_sum(builder, [builder.load(a) for a in acc])
                k = builder.add(_splat(builder, builder.trunc(g, i32), lanes), lane_ids)
                score = builder.select(builder.icmp_signed("<", k, _splat(builder, side32, lanes)), score,
                                       _splat(builder, i32(-2 ** 31), lanes))
                best = builder.load(top)
                better = builder.icmp_signed(">", score, best)
                builder.store(builder.select(better, score, best), top)
                scan = builder.add(_splat(builder, builder.trunc(builder.shl(column.index, i64(8)), i32), lanes), k)
                builder.store(builder.select(better, scan, builder.load(idx)), idx)
        best = builder.load(top)
        level_top = _reduce(builder, "smax", best)
        tied = builder.icmp_signed("==", best, _splat(builder, level_top, lanes))
        first = _reduce(builder, "smin",
                        builder.select(tied, builder.load(idx), _splat(builder, i32(2 ** 31 - 1), lanes)))
        return context.make_tuple(builder, signature.return_type, [level_top, first])

    return nt.UniTuple(nt.int32, 2)(table, col0, col_step, step, side, query, q, blocks), codegen


@njit([(nt.int16[:, :, :, ::1], nt.int16[:, :, :, ::1], nt.int64[:, :, ::1], nt.int64, nt.int64, nt.int32, nt.int64,
        nt.int64[:, :, ::1])], parallel=True)
def refine_kernel(table, query, p1, radius, dilation_max, floor, strip, out):
    """Coarse-to-fine descriptor search of ``refine_matches`` on integer descriptors.

    Each pixel runs all its levels in turn (:func:`_level_best`, the torch path's scan order and
    first maximum); pixels go in column strips of ``strip`` pixels, row after row, so that the table
    rows one strip's levels read stay in cache.

    Args:
        table: (B, H + 2R + E, W + 2R, P) int16 descriptors of image 1 (:func:`quantise_kernel`,
            R = radius * dilation_max, E = :func:`rows_below`, P a multiple of :data:`BLOCK`);
            query: (B, H, W, P) int16 descriptors of image 2.
        p1: (B, N, 2) int64 start pixels (u, v), inside the image; radius, dilation_max: the
            window; floor: the starting best score; strip: strip width in pixels.
        out: (B, N, 2) int64 refined pixels.
    """
    B, H, W, P = query.shape
    R = radius * dilation_max
    side = 2 * radius + 1
    blocks = P // BLOCK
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
                    col0 = ((b * Hp + v0 - radius * dilation + R) * Wp + u0 - radius * dilation + R) * P
                    top, first = _level_best(T, col0, dilation * P, dilation * Wp * P, side, Q, q, blocks)
                    if top > best:
                        best = top
                        u0 += ((first >> 8) - radius) * dilation
                        v0 += ((first & 255) - radius) * dilation
                out[b, n, 0] = u0
                out[b, n, 1] = v0
