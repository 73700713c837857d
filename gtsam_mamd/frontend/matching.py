"""Iterative projective matching (MASt3R-SLAM's ``matching.py`` and ``matching_kernels.cu``).

For every pixel n of image 2, whose point ``X_21[n]`` is expressed in camera 1, find the pixel p
of image 1 whose ray ``psi(X_11[p])`` equals the ray ``psi(X_21[n])``:

1. :func:`ray_image` normalises ``X_11`` and adds its Scharr/32 gradients (reflect padding).
2. :func:`project_rays` runs a per-pixel Levenberg-Marquardt search on that ray image, 10 fixed
   iterations, vectorised over all pixels of all pairs.
3. :func:`check_distance` marks a match valid when the LM converged and the two 3D points are
   closer than ``dist_thresh`` (occlusion / outlier test), *before* refinement.
4. :func:`refine_matches` moves each match to the best descriptor score in a coarse-to-fine
   window search (dilations ``dilation_max .. 1``); it changes the index, never the validity.

:func:`match` chains the four. Pixels are ``(u, v) = (column, row)`` with centres at integers
and linear index ``u + W v``. Every function takes a batch of B pairs of the same size and runs on
the tensors' device; float64 inputs are processed in float64, anything else in float32.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType
from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F

from factors.sim3 import psi
from gtsam_mamd import kernels
from gtsam_mamd.config import MatchingConfig

#: ``std::numeric_limits<half>::min()``, the smallest positive normal fp16 number: the running
#: maximum of the original refinement starts here, so a match moves only to a score above it.
SCORE_FLOOR = 2.0 ** -14

#: Scale of the integer descriptors of the refinement (:func:`quantise_descriptors`): a unit
#: descriptor's components become integers in [-DESC_SCALE, DESC_SCALE], and a score of 1 (equal
#: unit descriptors) becomes about DESC_SCALE ** 2 = 2 ** 22.
DESC_SCALE = 2048

#: Channels the compiled refinement takes: its int32 scores are exact while d DESC_SCALE ** 2 < 2 ** 31;
#: wider descriptors go through the torch path (exact in float64 to 2 ** 53).
MAX_COMPILED_CHANNELS = 511

#: Pixels per chunk in :func:`refine_matches`. On a CPU one chunk's gathered candidates
#: (chunk x 49 x d floats, ~5 MB for d = 24) should stay in cache (1024 measured fastest on a Xeon
#: with 2 MiB L2 per core); on a GPU larger chunks mean fewer kernel launches.
REFINE_CHUNK = {"cpu": 1024, "cuda": 32768}

#: Column strip of the compiled refinement: one strip's table rows within reach of the widest level
#: (2 radius dilation_max + 1 rows of strip + 2 radius dilation_max pixels, 64 bytes each) stay in L2.
REFINE_STRIP = 64


@dataclass
class MatchResult:
    """Matches of every pixel of image 2 into image 1, for B pairs.

    Attributes:
        idx: (B, H*W) int64; ``idx[b, n] = u + W v`` is the pixel of image 1 matched to pixel n
            of image 2 (after descriptor refinement, when descriptors were given).
        valid: (B, H*W) bool; the LM converged and ``|X_11[p] - X_21[n]| < dist_thresh`` at the
            LM's pixel p (computed before refinement).
    """

    idx: torch.Tensor
    valid: torch.Tensor


def _compute_dtype(*tensors: Optional[torch.Tensor]) -> torch.dtype:
    """float64 when any input is float64, else float32."""
    if any(t is not None and t.dtype == torch.float64 for t in tensors):
        return torch.float64
    return torch.float32


def index_to_pixel(idx: torch.Tensor, W: int) -> torch.Tensor:
    """(..., 2) int64 pixels (u, v) of linear indices ``u + W v``."""
    return torch.stack((idx % W, torch.div(idx, W, rounding_mode="floor")), dim=-1)


def pixel_to_index(p: torch.Tensor, W: int) -> torch.Tensor:
    """(...,) int64 linear indices ``u + W v`` of (..., 2) integer pixels (u, v)."""
    return p[..., 0] + W * p[..., 1]


def ray_image(X11: torch.Tensor) -> torch.Tensor:
    """Unit rays of image 1 and their image gradients.

    Args:
        X11: (B, H, W, 3) points of image 1 in camera 1, H, W >= 2.

    Returns:
        (B, H, W, 9) ``[r, gx, gy]``: ``r = psi(X11)`` and its per-channel derivatives along u
        (``gx``) and v (``gy``), from the 3x3 Scharr kernel ``[[-3, 0, 3], [-10, 0, 10],
        [-3, 0, 3]] / 32`` (and its transpose) over the reflect-padded ray image.
    """
    r = psi(X11.to(_compute_dtype(X11)))
    H, W = r.shape[1:3]

    def reflect(n: int) -> torch.Tensor:
        """Indices -1..n of a reflect-padded axis of length n: [1, 0, 1, ..., n-1, n-2]."""
        i = torch.arange(-1, n + 1, device=r.device).abs()
        return torch.where(i > n - 1, 2 * (n - 1) - i, i)

    P = r.index_select(1, reflect(H)).index_select(2, reflect(W))  # (B, H+2, W+2, 3)
    left, right = P[:, :, :W], P[:, :, 2:]
    top, bottom = P[:, :H], P[:, 2:]
    dx = right - left  # (B, H+2, W, 3): centred difference along u, per padded row
    dy = bottom - top  # (B, H, W+2, 3): centred difference along v, per padded column
    gx = (3.0 * (dx[:, :H] + dx[:, 2:]) + 10.0 * dx[:, 1:H + 1]) / 32.0
    gy = (3.0 * (dy[:, :, :W] + dy[:, :, 2:]) + 10.0 * dy[:, :, 1:W + 1]) / 32.0
    return torch.cat((r, gx, gy), dim=-1)


def _sample(img: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Bilinear interpolation of (B, C, H, W) ``img`` at real pixels ``u``, ``v`` (B, N): (B, C, N).

    Pixel centres are at integers (``align_corners=True``); the callers keep (u, v) inside
    [0, W-1] x [0, H-1], so all four neighbours exist.
    """
    H, W = img.shape[-2:]
    grid = torch.stack((u * (2.0 / (W - 1)) - 1.0, v * (2.0 / (H - 1)) - 1.0), dim=-1)[:, None]
    return F.grid_sample(img, grid, mode="bilinear", padding_mode="border", align_corners=True)[:, :, 0]


def _linearise(img: torch.Tensor, u: torch.Tensor, v: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The LM's state at real pixels (u, v) (B, N): (B, 6, N) ``[gx.gx, gx.gy, gy.gy, gx.e, gy.e, e.e]``.

    ``e = r / |r| - t`` is the residual of the renormalised interpolated ray against the target
    ``t`` (B, 3, N); ``gx``, ``gy`` are the interpolated gradients, not renormalised, so the first
    five terms are ``J^T J`` and ``J^T e`` and the last is the cost.
    """
    f = _sample(img, u, v)
    r, gx, gy = f[:, :3], f[:, 3:6], f[:, 6:9]
    e = r / torch.sqrt((r * r).sum(1, keepdim=True)) - target  # plain sums: fast over channel planes
    return torch.stack(((gx * gx).sum(1), (gx * gy).sum(1), (gy * gy).sum(1),
                        (gx * e).sum(1), (gy * e).sum(1), (e * e).sum(1)), dim=1)


def _clamp(x: torch.Tensor, hi: int) -> torch.Tensor:
    """Clamp to [1, hi] ignoring NaN like CUDA's ``fmin(fmax(x, 1), hi)``: NaN goes to 1."""
    return torch.nan_to_num(x, nan=1.0).clamp_(1.0, float(hi))


def project_rays(rays: torch.Tensor, targets: torch.Tensor, p_init: torch.Tensor,
                 max_iter: int = 10, lambda_init: float = 1e-8,
                 convergence_thresh: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel Levenberg-Marquardt: the pixel of image 1 whose ray equals each target ray.

    Minimises ``|r(u, v) / |r(u, v)| - t_n|^2`` over (u, v) for every target independently, with
    ``J = [gx, gy]`` interpolated from the ray image (not renormalised) and the 2x2 damped normal
    equations solved in closed form. All ``max_iter`` iterations run; a step is accepted when it
    lowers the cost (``lambda /= 10``), else rejected (``lambda *= 10``). Positions are clamped to
    u in [1, W-2], v in [1, H-2], NaN-ignoring like CUDA's ``fmin``/``fmax``, so a failed solve
    (e.g. a zero ray from missing depth) lands on the border and is then rejected.

    Args:
        rays: (B, H, W, 9) output of :func:`ray_image`, H, W >= 3.
        targets: (B, N, 3) unit target rays ``psi(X_21)``.
        p_init: (B, N, 2) start pixels (u, v), any real values (they are clamped first).
        max_iter, lambda_init, convergence_thresh: see :class:`MatchingConfig`.

    Returns:
        ``p`` (B, N, 2) final real pixels (u, v), in rays' dtype, and ``converged`` (B, N) bool:
        the cost after the last iteration is below ``convergence_thresh`` (False for
        ``max_iter = 0``).
    """
    B, H, W, _ = rays.shape
    compiled = kernels.compiled("matching", rays, targets, p_init)
    if compiled is not None:
        return _project_rays_compiled(compiled, rays, targets, p_init, max_iter, lambda_init, convergence_thresh)
    img = rays.permute(0, 3, 1, 2)  # (B, 9, H, W) in channels-last memory, grid_sample's fast layout
    t = targets.to(rays.dtype).transpose(1, 2)  # (B, 3, N)
    p = p_init.to(rays.dtype)
    u, v = _clamp(p[..., 0], W - 2), _clamp(p[..., 1], H - 2)
    s = _linearise(img, u, v, t)
    lam = torch.full_like(u, lambda_init)
    for _ in range(max_iter):
        a00, a01, a11 = s[:, 0] + lam, s[:, 1], s[:, 2] + lam
        det_inv = 1.0 / (a00 * a11 - a01 * a01)
        # The step solves (J^T J + lambda I) delta = -J^T e, with s[:, 3:5] = J^T e.
        u_new = _clamp(u + det_inv * (a01 * s[:, 4] - a11 * s[:, 3]), W - 2)
        v_new = _clamp(v + det_inv * (a01 * s[:, 3] - a00 * s[:, 4]), H - 2)
        s_new = _linearise(img, u_new, v_new, t)
        accept = s_new[:, 5] < s[:, 5]
        lam = torch.where(accept, lam * 0.1, lam * 10.0)
        u = torch.where(accept, u_new, u)
        v = torch.where(accept, v_new, v)
        s = torch.where(accept[:, None], s_new, s)
    # After the update s holds the accepted state, so this is the original's per-iteration flag.
    converged = s[:, 5] < convergence_thresh if max_iter > 0 else torch.zeros_like(u, dtype=torch.bool)
    return torch.stack((u, v), dim=-1), converged


def _project_rays_compiled(compiled: ModuleType, rays: torch.Tensor, targets: torch.Tensor, p_init: torch.Tensor,
                           max_iter: int, lambda_init: float, convergence_thresh: float
                           ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`project_rays` by :func:`gtsam_mamd.kernels.matching.project_rays_kernel` (CPU tensors)."""
    B, H, W, _ = rays.shape
    img = rays.contiguous().numpy()
    t = targets.to(rays.dtype).contiguous().numpy()
    p0 = p_init.to(rays.dtype).contiguous().numpy()
    p = torch.empty(p_init.shape, dtype=rays.dtype)
    converged = torch.empty(p_init.shape[:2], dtype=torch.bool)
    with kernels.launch():
        compiled.project_rays_kernel(img, t, p0, int(max_iter),
                                     compiled.lm_constants(H, W, lambda_init, convergence_thresh, img.dtype),
                                     p.numpy(), converged.numpy())
    return p, converged


def check_distance(X11: torch.Tensor, X21: torch.Tensor, p1: torch.Tensor,
                   dist_thresh: float) -> torch.Tensor:
    """(B, N) bool: ``|X_11[p1[n]] - X_21[n]| < dist_thresh`` (False where either is NaN).

    Args:
        X11: (B, H, W, 3) points of image 1 in camera 1.
        X21: (B, H, W, 3) points of image 2 in camera 1 (N = H*W).
        p1: (B, N, 2) int64 pixels (u, v) of image 1.
        dist_thresh: in the pointmaps' units (metres).
    """
    B, H, W, _ = X11.shape
    base = torch.arange(B, device=X11.device)[:, None] * (H * W)
    X1 = X11.reshape(B * H * W, 3).index_select(0, (base + pixel_to_index(p1, W)).reshape(-1))
    d = torch.linalg.vector_norm(X1 - X21.reshape(-1, 3).to(X1.dtype), dim=1)
    return (d < dist_thresh).reshape(B, -1)


def quantise_descriptors(D: torch.Tensor) -> torch.Tensor:
    """The refinement's integer descriptors: ``round(DESC_SCALE * clip(D, -1, 1))`` as int16, with
    NaN as 0 (so it never wins), rounding half to even; (..., d) -> (..., d).

    ``DESC_SCALE`` is a power of two, so the product is exact and the integers do not depend on the
    dtype (float32 or float64) nor on the device. Unit descriptors (every prior's) are never clipped.
    """
    return torch.round(torch.nan_to_num(D, nan=0.0).clamp(-1.0, 1.0) * DESC_SCALE).to(torch.int16)


def refine_matches(D11: torch.Tensor, D21: torch.Tensor, p1: torch.Tensor, radius: int = 3,
                   dilation_max: int = 5) -> torch.Tensor:
    """Coarse-to-fine descriptor search around each match.

    For ``d = dilation_max .. 1`` the candidates ``(u0 + a d, v0 + b d)``, ``a, b in
    [-radius, radius]``, inside image 1 are scored by ``q(D_21[n]) . q(D_11[v, u])``; the search
    moves to the first best candidate (u-major order, as the original scan) whose score beats the
    running maximum, which starts at :data:`SCORE_FLOOR` and carries over levels, and re-centres
    there for the next level. The search can drift ``radius * (dilation_max + ... + 1)`` pixels in all.

    Scores are exact integers: ``q`` is :func:`quantise_descriptors` (components in steps of
    ``1 / DESC_SCALE``), so a score is the dot product in units of ``DESC_SCALE ** -2`` and the
    floor is ``SCORE_FLOOR * DESC_SCALE ** 2 = 256``. Integer sums are exact in any order, so the
    compiled kernel (int32, vectorised) and the torch path (matrix products in float64, exact to
    2 ** 53, or float32 where every sum stays below 2 ** 24, as for unit descriptors) pick the
    same pixels on every CPU and GPU. The price is the resolution: rounding moves
    a unit descriptor's score by at most ``(|q|_1 + |r|_1) / (2 DESC_SCALE)``, about 2.4e-3 for
    d = 24 (typically 2e-4), so candidates whose float scores are nearer than that can swap ranks, and
    equal integers are ties, decided by scan order (the first wins). The original's fp16
    accumulation rounds each score to 11 bits (steps of 1e-3 near 1) and ties the same way. NaN
    descriptors score 0, so, as in the original, they never win.

    Args:
        D11: (B, H, W, d) descriptors of image 1 (unit vectors; components are clipped to [-1, 1]).
        D21: (B, H, W, d) descriptors of image 2 (N = H*W).
        p1: (B, N, 2) int64 start pixels (u, v) in image 1, inside it.
        radius: window half-width in steps; ``radius = 0`` returns ``p1`` unchanged.
        dilation_max: the first (coarsest) step in pixels.

    Returns:
        (B, N, 2) int64 refined pixels (u, v).
    """
    if radius <= 0 or dilation_max <= 0:
        return p1.clone()
    B, H, W, d = D11.shape
    N = H * W
    device = D11.device
    if p1.numel() and (int(p1[..., 0].min()) < 0 or int(p1[..., 0].max()) >= W or int(p1[..., 1].min()) < 0
                       or int(p1[..., 1].max()) >= H):
        raise ValueError(f"refine_matches: start pixels must lie inside the {W}x{H} image")
    compiled = kernels.compiled("matching", D11, D21, p1)
    if compiled is not None and d <= MAX_COMPILED_CHANNELS and radius <= compiled.MAX_RADIUS:
        return _refine_compiled(compiled, D11, D21, p1, radius, dilation_max)
    # Zero padding by the widest reach of one level: a padded candidate scores 0, below the floor,
    # which is the same as skipping candidates outside the image.
    R = radius * dilation_max
    Hp, Wp = H + 2 * R, W + 2 * R
    table = F.pad(quantise_descriptors(D11), (0, 0, R, R, R, R)).reshape(B * Hp * Wp, d)
    query = quantise_descriptors(D21).reshape(B * N, d, 1)
    dtype = _exact_score_dtype(table, query)
    table, query = table.to(dtype), query.to(dtype)
    base = (torch.arange(B, device=device) * (Hp * Wp)).repeat_interleave(N)
    centre = base + (p1[..., 1].reshape(-1) + R) * Wp + p1[..., 0].reshape(-1) + R  # padded linear index
    best = torch.full((B * N,), SCORE_FLOOR * DESC_SCALE ** 2, dtype=dtype, device=device)
    chunk = REFINE_CHUNK.get(device.type, REFINE_CHUNK["cuda"])
    steps = torch.arange(-radius, radius + 1, device=device)
    for dilation in range(dilation_max, 0, -1):
        du, dv = torch.meshgrid(steps * dilation, steps * dilation, indexing="ij")  # u-major scan
        offsets = (dv * Wp + du).reshape(-1)  # (K,)
        for s in range(0, B * N, chunk):
            sl = slice(s, s + chunk)
            cand = table.index_select(0, (centre[sl, None] + offsets).reshape(-1))
            score = torch.bmm(cand.reshape(-1, offsets.numel(), d), query[sl])[..., 0]
            top, k = score.max(dim=1)  # the first maximum
            better = top > best[sl]
            best[sl] = torch.where(better, top, best[sl])
            centre[sl] = torch.where(better, centre[sl] + offsets[k], centre[sl])
    lin = centre - base
    return torch.stack((lin % Wp - R, torch.div(lin, Wp, rounding_mode="floor") - R), dim=-1).reshape(B, N, 2)


def _exact_score_dtype(table: torch.Tensor, query: torch.Tensor) -> torch.dtype:
    """float32 when every integer score and partial sum of ``table`` (M, d) and ``query`` (N, d, 1)
    int16 rows is below 2 ** 24 in magnitude, so exact in float32 in any order (unit descriptors:
    below 2 ** 22.01), else float64 (exact to 2 ** 53)."""
    def max_norm2(x: torch.Tensor) -> float:
        return float(x.to(torch.float64).square().sum(1).max()) if x.numel() else 0.0

    # |partial sum| <= sum |q_i r_i| <= |q| |r| (Cauchy-Schwarz)
    return torch.float32 if max_norm2(table) * max_norm2(query) < 2.0 ** 48 else torch.float64


def _float_descriptors(D: torch.Tensor) -> np.ndarray:
    """``D`` as a C-contiguous float32 or float64 array (what :func:`quantise_kernel` takes)."""
    D = D.detach()
    return (D if D.dtype in (torch.float32, torch.float64) else D.float()).contiguous().numpy()


def _refine_compiled(compiled: ModuleType, D11: torch.Tensor, D21: torch.Tensor, p1: torch.Tensor, radius: int,
                     dilation_max: int) -> torch.Tensor:
    """:func:`refine_matches` by :func:`gtsam_mamd.kernels.matching.refine_kernel` (CPU tensors):
    descriptors quantised into int16 rows padded to a multiple of its ``BLOCK`` channels (64-byte rows)."""
    B, H, W, d = D11.shape
    R = radius * dilation_max
    P = compiled.BLOCK * -(-d // compiled.BLOCK)
    table = torch.empty((B, H + 2 * R + compiled.rows_below(radius, dilation_max), W + 2 * R, P), dtype=torch.int16)
    query = torch.empty((B, H, W, P), dtype=torch.int16)
    out = torch.empty(p1.shape, dtype=torch.int64)
    with kernels.launch():
        compiled.quantise_kernel(_float_descriptors(D11), R, float(DESC_SCALE), table.numpy())
        compiled.quantise_kernel(_float_descriptors(D21), 0, float(DESC_SCALE), query.numpy())
        compiled.refine_kernel(table.numpy(), query.numpy(), p1.to(torch.int64).contiguous().numpy(), int(radius),
                               int(dilation_max), np.int32(SCORE_FLOOR * DESC_SCALE ** 2), REFINE_STRIP, out.numpy())
    return out


def _check_inputs(X11: torch.Tensor, X21: torch.Tensor, D11: Optional[torch.Tensor],
                  D21: Optional[torch.Tensor], idx_init: Optional[torch.Tensor]) -> None:
    """Raise ValueError naming the argument whose shape, dtype or device does not fit."""
    if X11.ndim != 4 or X11.shape[-1] != 3:
        raise ValueError(f"match: X11 must be (B, H, W, 3), got {tuple(X11.shape)}")
    if X21.shape != X11.shape:
        raise ValueError(f"match: X21 {tuple(X21.shape)} must have X11's shape {tuple(X11.shape)}")
    B, H, W, _ = X11.shape
    if H < 3 or W < 3:
        raise ValueError(f"match: images must be at least 3x3 pixels, got H={H}, W={W}")
    if (D11 is None) != (D21 is None):
        raise ValueError("match: give both D11 and D21 or neither")
    if D11 is not None and D21 is not None:
        if D11.ndim != 4 or D11.shape[:3] != X11.shape[:3]:
            raise ValueError(f"match: D11 must be (B, H, W, d) = ({B}, {H}, {W}, d), "
                             f"got {tuple(D11.shape)}")
        if D21.shape != D11.shape:
            raise ValueError(f"match: D21 {tuple(D21.shape)} must have D11's shape {tuple(D11.shape)}")
    if idx_init is not None:
        if idx_init.shape != (B, H * W):
            raise ValueError(f"match: idx_init must be (B, H*W) = ({B}, {H * W}), "
                             f"got {tuple(idx_init.shape)}")
        if idx_init.dtype.is_floating_point or idx_init.dtype == torch.bool:
            raise ValueError(f"match: idx_init must be an integer tensor, got {idx_init.dtype}")
        if idx_init.numel() and (int(idx_init.min()) < 0 or int(idx_init.max()) >= H * W):
            raise ValueError(f"match: idx_init values must lie in [0, {H * W}), got "
                             f"[{int(idx_init.min())}, {int(idx_init.max())}]")
    for name, t in (("X21", X21), ("D11", D11), ("D21", D21), ("idx_init", idx_init)):
        if t is not None and t.device != X11.device:
            raise ValueError(f"match: {name} is on {t.device}, X11 on {X11.device}")


def match(X11: torch.Tensor, X21: torch.Tensor, D11: Optional[torch.Tensor] = None,
          D21: Optional[torch.Tensor] = None, idx_init: Optional[torch.Tensor] = None,
          cfg: Optional[MatchingConfig] = None) -> MatchResult:
    """Match every pixel of image 2 into image 1, for a batch of B pairs.

    Args:
        X11: (B, H, W, 3) image 1's points in camera 1.
        X21: (B, H, W, 3) image 2's points in camera 1.
        D11, D21: (B, H, W, d) descriptors of images 1 and 2, or None to skip the refinement
            (a prior without descriptors).
        idx_init: (B, H*W) integer start indices into image 1 (the previous refined matches when
            tracking against the same keyframe), or None for the identity map.
        cfg: the ``matching`` settings; defaults to :class:`MatchingConfig`'s.

    Returns:
        :class:`MatchResult` with ``idx`` (B, H*W) int64 and ``valid`` (B, H*W) bool.
    """
    cfg = MatchingConfig() if cfg is None else cfg
    _check_inputs(X11, X21, D11, D21, idx_init)
    B, H, W, _ = X11.shape
    if idx_init is None:
        idx_init = torch.arange(H * W, device=X11.device).expand(B, H * W)
    rays = ray_image(X11)
    targets = psi(X21.reshape(B, H * W, 3).to(rays.dtype))
    p, converged = project_rays(rays, targets, index_to_pixel(idx_init.long(), W),
                                cfg.max_iter, cfg.lambda_init, cfg.convergence_thresh)
    p1 = p.long()
    valid = converged & check_distance(X11, X21, p1, cfg.dist_thresh)
    if D11 is not None and D21 is not None and cfg.radius > 0:
        p1 = refine_matches(D11, D21, p1, cfg.radius, cfg.dilation_max)
    return MatchResult(idx=pixel_to_index(p1, W), valid=valid)
