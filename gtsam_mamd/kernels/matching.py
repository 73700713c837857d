"""numba kernels of projective matching: the per-pixel LM and the descriptor window search.

They compute what :func:`gtsam_mamd.frontend.matching.project_rays` and
:func:`~gtsam_mamd.frontend.matching.refine_matches` compute, pixel by pixel, in the inputs'
dtype (float32 or float64) and with the torch path's order of operations (the bilinear sample
repeats ``grid_sample``'s normalise / unnormalise round trip), so that both give the same
pixels. Loops run in parallel over pixels; each pixel's result depends on nothing else, so the
output does not depend on the thread count. No fast-math: sums run in source order without fused
multiply-adds, so the output does not depend on the CPU's vector width either.
"""

from __future__ import annotations

import numpy as np
from numba import prange
from numba import types as nt

from factors.jit import njit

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
def _state(img, b, u, v, t0, t1, t2, c, out):
    """The LM state at real pixel (u, v) into ``out[:6]`` (see the torch path's ``_linearise``)."""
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
    f = np.empty(9, dtype=img.dtype)
    for ch in range(9):
        f[ch] = (img[b, y0, x0, ch] * nw + img[b, y0, x1, ch] * ne) + img[b, y1, x0, ch] * sw \
            + img[b, y1, x1, ch] * se
    norm = np.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    e0 = f[0] / norm - t0
    e1 = f[1] / norm - t1
    e2 = f[2] / norm - t2
    out[0] = f[3] * f[3] + f[4] * f[4] + f[5] * f[5]
    out[1] = f[3] * f[6] + f[4] * f[7] + f[5] * f[8]
    out[2] = f[6] * f[6] + f[7] * f[7] + f[8] * f[8]
    out[3] = f[3] * e0 + f[4] * e1 + f[5] * e2
    out[4] = f[6] * e0 + f[7] * e1 + f[8] * e2
    out[5] = e0 * e0 + e1 * e1 + e2 * e2


@njit([(dt[:, :, :, ::1], dt[:, :, ::1], dt[:, :, ::1], nt.int64, dt[::1], dt[:, :, ::1], nt.boolean[:, ::1])
       for dt in (nt.float32, nt.float64)], parallel=True)
def project_rays_kernel(img, targets, p_init, max_iter, c, p_out, converged):
    """Per-pixel Levenberg-Marquardt of ``project_rays``.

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
        s = np.empty(6, dtype=img.dtype)
        s_new = np.empty(6, dtype=img.dtype)
        _state(img, b, u, v, t0, t1, t2, c, s)
        lam = c[_LAM0]
        for _ in range(max_iter):
            a00 = s[0] + lam
            a01 = s[1]
            a11 = s[2] + lam
            det_inv = one / (a00 * a11 - a01 * a01)
            u_new = _clamp(u + det_inv * (a01 * s[4] - a11 * s[3]), one, c[_HI_U])
            v_new = _clamp(v + det_inv * (a01 * s[3] - a00 * s[4]), one, c[_HI_V])
            _state(img, b, u_new, v_new, t0, t1, t2, c, s_new)
            if s_new[5] < s[5]:
                lam = lam * c[_DOWN]
                u, v = u_new, v_new
                s[:] = s_new
            else:
                lam = lam * c[_UP]
        p_out[b, n, 0] = u
        p_out[b, n, 1] = v
        converged[b, n] = max_iter > 0 and s[5] < c[_THRESH]


@njit([(dt[:, :, :, ::1], dt[:, :, :, ::1], nt.int64[:, :, ::1], nt.int64, nt.int64, dt, nt.int64[:, :, ::1])
       for dt in (nt.float32, nt.float64)], parallel=True)
def refine_kernel(D11, D21, p1, radius, dilation_max, floor, out):
    """Coarse-to-fine descriptor search of ``refine_matches``, candidates read in place.

    Levels run one after the other over all pixels (as the torch path), so one level's candidate
    rows (``2 radius + 1`` image rows around each pixel's row) stay in cache.

    Args:
        D11, D21: (B, H, W, d) finite descriptors of one float dtype; p1: (B, N, 2) int64 start
            pixels (u, v); radius, dilation_max: the window; floor: the starting best score.
        out: (B, N, 2) int64 refined pixels.
    """
    B, H, W, d = D11.shape
    N = H * W
    best = np.full(B * N, floor)
    out[:] = p1
    for dilation in range(dilation_max, 0, -1):
        for bn in prange(B * N):
            b, n = bn // N, bn % N
            q = D21[b, n // W, n % W]
            u0, v0 = out[b, n, 0], out[b, n, 1]
            top = -np.inf
            bu, bv = u0, v0
            for a in range(-radius, radius + 1):  # u-major scan, as the torch path's offsets
                u = u0 + a * dilation
                if u < 0 or u >= W:
                    continue
                for k in range(-radius, radius + 1):
                    v = v0 + k * dilation
                    if v < 0 or v >= H:
                        continue
                    row = D11[b, v, u]
                    score = q[0] * row[0]
                    for i in range(1, d):
                        score += q[i] * row[i]
                    if score > top:
                        top, bu, bv = score, u, v
            if top > best[bn]:
                best[bn] = top
                out[b, n, 0] = bu
                out[b, n, 1] = bv
