"""Iterative projective matching (MASt3R-SLAM's ``matching.py``) on analytically rendered pointmaps.

The scene is a box room with a floating panel, seen by two pinhole cameras with a known relative
pose; pointmaps come from ray casting, descriptors from a smooth random field on the surfaces. The
vectorised matcher is checked against the true reprojection and against a slow float64 per-pixel
reference written here from MASt3R-SLAM's ``matching_kernels.cu`` (docs/fidelity.md).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
import torch

from gtsam_mamd.config import MatchingConfig
from gtsam_mamd.frontend.matching import (DESC_SCALE, SCORE_FLOOR, check_distance, index_to_pixel, match,
                                          pixel_to_index, project_rays, ray_image, refine_matches)

ROOM_LO = np.array([-2.5, -1.5, -1.0])
ROOM_HI = np.array([2.5, 1.5, 5.0])
PANEL_Z, PANEL_HALF = 2.0, np.array([0.4, 0.3])


def rot(axis: int, deg: float) -> np.ndarray:
    """Rotation by ``deg`` degrees about coordinate axis 0, 1 or 2."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def intrinsics(W: int, H: int, f: float) -> np.ndarray:
    return np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])


def cast(K: np.ndarray, R: np.ndarray, t: np.ndarray, W: int, H: int, panel: bool = True) -> np.ndarray:
    """World points (H, W, 3) seen by the pinhole camera ``p_w = R p_c + t``: the room's walls or
    the panel, a rectangle in the plane z = PANEL_Z."""
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d = np.stack((u, v, np.ones_like(u)), -1) @ np.linalg.inv(K).T @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        exits = np.where(d > 0, (ROOM_HI - t) / d, (ROOM_LO - t) / d)
        s = np.min(np.where(np.isfinite(exits) & (exits > 0), exits, np.inf), axis=-1)
        sp = (PANEL_Z - t[2]) / d[..., 2]
    if panel:
        xy = t[:2] + sp[..., None] * d[..., :2]
        hit = (sp > 0) & (sp < s) & np.all(np.abs(xy) < PANEL_HALF, axis=-1)
        s = np.where(hit, sp, s)
    return t + s[..., None] * d


def descriptors(P: np.ndarray, dim: int = 24, seed: int = 3) -> np.ndarray:
    """Unit (..., dim) descriptors, a smooth random field of the world point (wavelength ~0.4 m)."""
    rng = np.random.default_rng(seed)
    omega = rng.normal(size=(3, dim)) * 10.0
    phase = rng.uniform(0, 2 * np.pi, size=dim)
    D = np.sin(P @ omega + phase)
    return D / np.linalg.norm(D, axis=-1, keepdims=True)


@dataclass
class Pair:
    X11: torch.Tensor      # (1, H, W, 3) image 1's points in camera 1
    X21: torch.Tensor      # (1, H, W, 3) image 2's points in camera 1
    D11: torch.Tensor      # (1, H, W, d)
    D21: torch.Tensor
    p_true: np.ndarray     # (N, 2) true reprojection (u, v) of image 2's pixels into image 1
    shown: np.ndarray      # (N,) clearly visible in image 1 and inside the LM's clamp band
    hidden: np.ndarray     # (N,) clearly occluded by the panel in image 1, or out of its view


def render_pair(W: int = 160, H: int = 120, f: float = 100.0, deg: float = 4.0,
                t2=(0.15, -0.05, 0.1), panel: bool = True, dtype=torch.float32) -> Pair:
    """Two views of the room: camera 1 at the origin (world frame), camera 2 moved and rotated."""
    K = intrinsics(W, H, f)
    X11 = cast(K, np.eye(3), np.zeros(3), W, H, panel)
    X21 = cast(K, rot(1, deg) @ rot(0, deg / 2), np.asarray(t2, dtype=float), W, H, panel)
    X = X21.reshape(-1, 3)
    x = X @ K.T
    p_true = x[:, :2] / x[:, 2:]

    def blocked(margin: float) -> np.ndarray:
        """Camera 1's segment to the point crosses the panel grown by ``margin`` metres."""
        s = PANEL_Z / X[:, 2]
        through = (s > 0) & (s < 1 - 1e-9)
        return panel & through & np.all(np.abs(s[:, None] * X[:, :2]) < PANEL_HALF + margin, axis=-1)

    def inside(margin: float) -> np.ndarray:
        u, v = p_true.T
        return (u > margin) & (u < W - 1 - margin) & (v > margin) & (v < H - 1 - margin)

    def tt(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=dtype)[None]

    return Pair(tt(X11), tt(X21), tt(descriptors(X11)), tt(descriptors(X21)), p_true,
                shown=inside(1.5) & ~blocked(0.05), hidden=~inside(-1.0) | blocked(-0.05))


def chebyshev(idx: torch.Tensor, p_true: np.ndarray, W: int) -> np.ndarray:
    p = index_to_pixel(idx, W).numpy()
    return np.max(np.abs(p - p_true), axis=-1)


# ---------------------------------------------------------------------------------------------
# A slow float64 reference, one pixel at a time, written from MASt3R-SLAM's matching kernels.

def ref_ray_image(X: np.ndarray) -> np.ndarray:
    H, W, _ = X.shape
    r = np.zeros((H, W, 3))
    for y in range(H):
        for x in range(W):
            n = np.sqrt(np.sum(X[y, x] ** 2))
            r[y, x] = X[y, x] / max(n, 1e-12)
    kx = np.array([[-3.0, 0.0, 3.0], [-10.0, 0.0, 10.0], [-3.0, 0.0, 3.0]]) / 32.0
    ky = kx.T

    def reflect(i: int, n: int) -> int:
        return -i if i < 0 else (2 * (n - 1) - i if i >= n else i)

    out = np.zeros((H, W, 9))
    for y in range(H):
        for x in range(W):
            gx, gy = np.zeros(3), np.zeros(3)
            for a in range(3):
                for b in range(3):
                    val = r[reflect(y + a - 1, H), reflect(x + b - 1, W)]
                    gx += kx[a, b] * val
                    gy += ky[a, b] * val
            out[y, x] = np.concatenate((r[y, x], gx, gy))
    return out


def ref_bilinear(img: np.ndarray, u: float, v: float) -> np.ndarray:
    x0, y0 = int(np.floor(u)), int(np.floor(v))
    a, b = u - x0, v - y0
    return ((1 - a) * (1 - b) * img[y0, x0] + a * (1 - b) * img[y0, x0 + 1]
            + (1 - a) * b * img[y0 + 1, x0] + a * b * img[y0 + 1, x0 + 1])


def ref_lm(img: np.ndarray, target: np.ndarray, u: float, v: float,
           cfg: MatchingConfig) -> tuple[float, float, bool]:
    H, W, _ = img.shape

    def clamp(x: float, hi: float) -> float:
        return float(np.fmin(np.fmax(x, 1.0), hi))

    def cost_at(uu: float, vv: float):
        f = ref_bilinear(img, uu, vv)
        r = f[:3] / np.sqrt(np.sum(f[:3] ** 2))
        return r - target, f[3:6], f[6:9]

    u, v = clamp(u, W - 2), clamp(v, H - 2)
    lam, converged = cfg.lambda_init, False
    for _ in range(cfg.max_iter):
        e, gx, gy = cost_at(u, v)
        cost = float(e @ e)
        A = np.array([[gx @ gx + lam, gx @ gy], [gx @ gy, gy @ gy + lam]])
        g = -np.array([gx @ e, gy @ e])
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        du = (A[1, 1] * g[0] - A[0, 1] * g[1]) / det
        dv = (A[0, 0] * g[1] - A[1, 0] * g[0]) / det
        un, vn = clamp(u + du, W - 2), clamp(v + dv, H - 2)
        en, _, _ = cost_at(un, vn)
        new_cost = float(en @ en)
        if new_cost < cost:
            u, v, lam = un, vn, lam * 0.1
            converged = new_cost < cfg.convergence_thresh
        else:
            lam = lam * 10.0
            converged = cost < cfg.convergence_thresh
    return u, v, converged


def ref_quantise(D: np.ndarray) -> np.ndarray:
    """The refinement's integer descriptors (int64): rint(2048 clip(D, -1, 1)), NaN as 0."""
    return np.rint(np.clip(np.nan_to_num(D, nan=0.0), -1.0, 1.0) * DESC_SCALE).astype(np.int64)


def ref_refine(D11: np.ndarray, d21: np.ndarray, u0: int, v0: int, cfg: MatchingConfig) -> tuple[int, int]:
    """The coarse-to-fine search on exact integer scores (Python ints)."""
    H, W, _ = D11.shape
    Q11, q21 = ref_quantise(D11), ref_quantise(d21)
    best, u_best, v_best = SCORE_FLOOR * DESC_SCALE ** 2, u0, v0
    for d in range(cfg.dilation_max, 0, -1):
        for a in range(-cfg.radius, cfg.radius + 1):
            for b in range(-cfg.radius, cfg.radius + 1):
                u, v = u0 + a * d, v0 + b * d
                if 0 <= u < W and 0 <= v < H:
                    score = int(q21 @ Q11[v, u])
                    if score > best:
                        best, u_best, v_best = score, u, v
        u0, v0 = u_best, v_best
    return u_best, v_best


def ref_match(X11: np.ndarray, X21: np.ndarray, cfg: MatchingConfig, D11=None, D21=None):
    """(N, 2) LM pixels, (N,) converged, (N,) valid and (N,) final linear indices."""
    H, W, _ = X11.shape
    img = ref_ray_image(X11)
    p = np.zeros((H * W, 2))
    conv = np.zeros(H * W, dtype=bool)
    valid = np.zeros(H * W, dtype=bool)
    idx = np.zeros(H * W, dtype=np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        for n in range(H * W):
            x = X21.reshape(-1, 3)[n]
            t = x / max(np.sqrt(np.sum(x ** 2)), 1e-12)
            u, v, conv[n] = ref_lm(img, t, float(n % W), float(n // W), cfg)
            p[n] = u, v
            ui, vi = int(u), int(v)
            valid[n] = conv[n] and np.sqrt(np.sum((X11[vi, ui] - x) ** 2)) < cfg.dist_thresh
            if D11 is not None:
                ui, vi = ref_refine(D11, D21.reshape(H * W, -1)[n], ui, vi, cfg)
            idx[n] = ui + W * vi
    return p, conv, valid, idx


def tiny_pair(seed: int, holes: bool = False, W: int = 24, H: int = 20) -> tuple[np.ndarray, ...]:
    """A small float64 pair (the room scaled by 1/4) with noisy points, optionally with holes."""
    rng = np.random.default_rng(seed)
    pair = render_pair(W, H, f=16.0, deg=6.0, t2=(0.2, 0.05, 0.1), dtype=torch.float64)
    X11 = 0.25 * pair.X11[0].numpy() * (1 + 0.01 * rng.normal(size=(H, W, 1)))
    X11 += 0.005 * rng.normal(size=(H, W, 3))
    X21 = 0.25 * pair.X21[0].numpy() * (1 + 0.005 * rng.normal(size=(H, W, 1)))
    if holes:  # missing depth
        X11[rng.integers(0, H, 6), rng.integers(0, W, 6)] = 0.0
        X21[rng.integers(0, H, 6), rng.integers(0, W, 6)] = 0.0
    D11 = rng.normal(size=(H, W, 24))
    D21 = D11[np.clip(np.arange(H)[:, None] + rng.integers(-2, 3, (H, W)), 0, H - 1),
              np.clip(np.arange(W)[None, :] + rng.integers(-2, 3, (H, W)), 0, W - 1)]
    D21 = D21 + 0.3 * rng.normal(size=D21.shape)
    D11 /= np.linalg.norm(D11, axis=-1, keepdims=True)
    D21 /= np.linalg.norm(D21, axis=-1, keepdims=True)
    return X11, X21, D11, D21


# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def room() -> Pair:
    return render_pair()


def test_matches_true_reprojection(room: Pair):
    res = match(room.X11, room.X21, cfg=MatchingConfig())
    valid = res.valid[0].numpy()
    err = chebyshev(res.idx[0], room.p_true, 160)
    assert valid.sum() > 0.8 * room.shown.sum()
    assert np.mean(err[valid] < 1.0) >= 0.95
    # Before flooring, the LM solution is sub-pixel accurate.
    rays = ray_image(room.X11)
    targets = torch.nn.functional.normalize(room.X21.reshape(1, -1, 3), dim=-1)
    p, conv = project_rays(rays, targets, index_to_pixel(torch.arange(160 * 120)[None], 160))
    p_err = np.linalg.norm(p[0].numpy() - room.p_true, axis=-1)
    assert np.median(p_err[valid]) < 0.01


def test_refined_matches_true_reprojection(room: Pair):
    res = match(room.X11, room.X21, room.D11, room.D21)
    valid = res.valid[0].numpy()
    err = chebyshev(res.idx[0], room.p_true, 160)
    assert np.mean(err[valid] < 1.0) >= 0.95
    # Refinement moves to the nearest pixel (round) where the LM alone floors.
    lm = match(room.X11, room.X21)
    assert np.mean(err[valid]) < np.mean(chebyshev(lm.idx[0], room.p_true, 160)[valid])
    assert torch.equal(res.valid, lm.valid)


def test_occluded_and_out_of_view_pixels_are_invalid(room: Pair):
    res = match(room.X11, room.X21, room.D11, room.D21)
    valid = res.valid[0].numpy()
    u = room.p_true[:, 0]
    assert (room.hidden & (u > 0) & (u < 159)).sum() > 100 and (room.hidden & (u < 0)).sum() > 100
    assert not valid[room.hidden].any()
    # The LM is clamped to [1, W-2] x [1, H-2], so pixels beyond that band cannot converge.
    assert valid[room.shown].mean() > 0.95


def _lm(X11: np.ndarray, X21: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vectorised LM from the identity map on one pair, as numpy arrays."""
    H, W, _ = X11.shape
    rays = ray_image(torch.from_numpy(X11)[None])
    targets = torch.nn.functional.normalize(torch.from_numpy(X21).reshape(1, -1, 3), dim=-1)
    p, conv = project_rays(rays, targets.to(rays.dtype), index_to_pixel(torch.arange(H * W)[None], W))
    return p[0].numpy(), conv[0].numpy()


def test_agrees_with_float64_reference():
    cfg = MatchingConfig()
    X11, X21, D11, D21 = tiny_pair(seed=0)
    p_ref, conv_ref, valid_ref, idx_ref = ref_match(X11, X21, cfg, D11, D21)
    assert 0.2 < conv_ref.mean() < 1.0 and 0.2 < valid_ref.mean() < 1.0  # a mixed case
    assert np.allclose(ray_image(torch.from_numpy(X11)[None])[0].numpy(), ref_ray_image(X11), atol=1e-12)
    p, conv = _lm(X11, X21)
    assert np.allclose(p, p_ref, atol=1e-9)
    assert np.array_equal(conv, conv_ref)
    res = match(*(torch.from_numpy(a)[None] for a in (X11, X21, D11, D21)), cfg=cfg)
    assert np.array_equal(res.valid[0].numpy(), valid_ref)
    assert np.array_equal(res.idx[0].numpy(), idx_ref)


def test_agrees_with_reference_around_holes():
    """Zero points (missing depth) give NaN rays; the LM rejects those steps like the reference.

    A zero target has cost 1 everywhere, so its accept/reject decisions are rounding noise: such
    pixels are only required to be invalid.
    """
    cfg = MatchingConfig()
    X11, X21, D11, D21 = tiny_pair(seed=2, holes=True)
    p_ref, conv_ref, valid_ref, _ = ref_match(X11, X21, cfg)
    p, conv = _lm(X11, X21)
    real = np.linalg.norm(X21.reshape(-1, 3), axis=-1) > 0
    assert (~real).sum() >= 5
    close = np.max(np.abs(p - p_ref), axis=-1) < 1e-6
    assert close[real].mean() >= 0.98
    res = match(torch.from_numpy(X11)[None], torch.from_numpy(X21)[None], cfg=cfg)
    valid = res.valid[0].numpy()
    assert not valid[~real].any() and not valid_ref[~real].any()
    assert (valid == valid_ref).mean() >= 0.99


def test_float32_agrees_with_float64_reference():
    cfg = MatchingConfig()
    X11, X21, D11, D21 = tiny_pair(seed=1)
    H, W, _ = X11.shape
    p_ref, conv_ref, valid_ref, idx_ref = ref_match(X11, X21, cfg, D11, D21)
    p, conv = _lm(X11.astype(np.float32), X21.astype(np.float32))
    close = np.max(np.abs(p - p_ref), axis=-1) < 1e-3
    assert close[conv_ref].mean() >= 0.99
    assert (conv == conv_ref).mean() >= 0.98
    # Refinement from the reference's LM pixels: float32 scores pick the same candidates.
    p1 = torch.from_numpy(p_ref).long()[None]
    D11_32, D21_32 = (torch.from_numpy(a).float()[None] for a in (D11, D21))
    refined = pixel_to_index(refine_matches(D11_32, D21_32, p1), W)[0].numpy()
    assert (refined == idx_ref).mean() >= 0.99


def test_refinement_matches_reference_on_random_starts():
    rng = np.random.default_rng(5)
    H, W = 18, 22
    D11 = rng.normal(size=(H, W, 8))
    D21 = rng.normal(size=(H, W, 8))
    p1 = np.stack((rng.integers(0, W, H * W), rng.integers(0, H, H * W)), -1)
    for cfg in (MatchingConfig(), MatchingConfig(radius=1, dilation_max=2)):
        out = refine_matches(torch.from_numpy(D11)[None], torch.from_numpy(D21)[None],
                             torch.from_numpy(p1)[None], cfg.radius, cfg.dilation_max)[0].numpy()
        ref = np.array([ref_refine(D11, D21.reshape(H * W, -1)[n], *p1[n], cfg) for n in range(H * W)])
        assert np.array_equal(out, ref)
        assert (out != p1).any(axis=-1).mean() > 0.5


def test_refinement_keeps_position_when_no_score_is_positive():
    D11 = torch.zeros(1, 10, 12, 4)
    D11[..., 0] = 1.0
    D21 = torch.zeros(1, 10, 12, 4)
    D21[..., 0] = -1.0
    D21[0, 0, 0, 0] = SCORE_FLOOR / 2  # positive but below the floor
    p1 = index_to_pixel(torch.randint(0, 120, (1, 120)), 12)
    assert torch.equal(refine_matches(D11, D21, p1), p1)


def test_ray_image_gradients():
    H, W = 7, 9
    u, v = torch.meshgrid(torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64),
                          indexing="xy")
    X = torch.stack((u, v, torch.full_like(u, 50.0)), -1)[None] * 3.0
    img = ray_image(X)[0]
    r = img[..., :3]
    assert torch.allclose(torch.linalg.norm(r, dim=-1), torch.ones(H, W, dtype=torch.float64))
    # Scharr/32 of a smooth field is its central difference; reflect padding zeroes the border.
    cx = (r[:, 2:] - r[:, :-2]) / 2
    cy = (r[2:] - r[:-2]) / 2
    assert torch.allclose(img[1:-1, 1:-1, 3:6], cx[1:-1], atol=1e-4)
    assert torch.allclose(img[1:-1, 1:-1, 6:9], cy[:, 1:-1], atol=1e-4)
    assert torch.all(img[:, 0, 3:6] == 0) and torch.all(img[0, :, 6:9] == 0)
    assert torch.all(img[:, 1:-1, 3] > 0) and torch.all(img[1:-1, :, 7] > 0)


def test_warm_start_is_used_and_helps():
    pair = render_pair(deg=20.0, t2=(0.4, 0.0, 0.0))
    W = 160
    quick = MatchingConfig(max_iter=1)
    cold = match(pair.X11, pair.X21, cfg=quick)
    warm = match(pair.X11, pair.X21, idx_init=cold.idx, cfg=quick)
    assert warm.valid.sum() > cold.valid.sum()
    err_cold = chebyshev(cold.idx[0], pair.p_true, W)[pair.shown]
    err_warm = chebyshev(warm.idx[0], pair.p_true, W)[pair.shown]
    assert np.median(err_warm) <= np.median(err_cold)
    # Zero iterations return the (clamped) start unchanged.
    none = match(pair.X11, pair.X21, idx_init=cold.idx, cfg=MatchingConfig(max_iter=0))
    p = index_to_pixel(cold.idx, W)
    p[..., 0].clamp_(1, W - 2)
    p[..., 1].clamp_(1, 120 - 2)
    assert torch.equal(none.idx, pixel_to_index(p, W))
    assert not none.valid.any()


def test_without_descriptors_equals_floored_lm(room: Pair):
    res = match(room.X11, room.X21)
    no_radius = match(room.X11, room.X21, room.D11, room.D21, cfg=MatchingConfig(radius=0))
    assert torch.equal(res.idx, no_radius.idx) and torch.equal(res.valid, no_radius.valid)
    rays = ray_image(room.X11)
    targets = torch.nn.functional.normalize(room.X21.reshape(1, -1, 3), dim=-1)
    p, conv = project_rays(rays, targets, index_to_pixel(torch.arange(160 * 120)[None], 160))
    assert torch.equal(res.idx, pixel_to_index(p.long(), 160))
    assert torch.equal(res.valid, conv & check_distance(room.X11, room.X21, p.long(), 0.1))


def test_batch_equals_separate_calls(room: Pair):
    other = render_pair(deg=-3.0, t2=(-0.1, 0.05, -0.2), panel=False)
    idx_init = torch.randint(0, 160 * 120, (1, 160 * 120))
    X11 = torch.cat((room.X11, other.X11))
    X21 = torch.cat((room.X21, other.X21))
    D11 = torch.cat((room.D11, other.D11))
    D21 = torch.cat((room.D21, other.D21))
    init = torch.cat((torch.arange(160 * 120)[None], idx_init))
    both = match(X11, X21, D11, D21, init)
    first = match(room.X11, room.X21, room.D11, room.D21)
    second = match(other.X11, other.X21, other.D11, other.D21, idx_init)
    assert torch.equal(both.idx, torch.cat((first.idx, second.idx)))
    assert torch.equal(both.valid, torch.cat((first.valid, second.valid)))
    assert not torch.equal(first.idx, second.idx)


def test_missing_points_are_invalid(room: Pair):
    X11, X21 = room.X11.clone(), room.X21.clone()
    X11[:, 40:60, 60:100] = 0.0
    X21[:, :10] = 0.0
    X21[:, 20, 30] = float("nan")
    X11[:, 100, 10] = float("nan")
    res = match(X11, X21, room.D11, room.D21)
    valid = res.valid[0].reshape(120, 160)
    assert not valid[:10].any() and not valid[20, 30]
    assert (res.idx >= 0).all() and (res.idx < 160 * 120).all()
    u, v = room.p_true.T.reshape(2, 120, 160)
    into_hole = (u >= 61) & (u < 98) & (v >= 41) & (v < 58)
    assert not valid[torch.from_numpy(into_hole)].any()
    assert valid.float().mean() > 0.5


def test_bad_inputs_are_reported():
    X = torch.ones(1, 8, 9, 3)
    with pytest.raises(ValueError, match="X21"):
        match(X, torch.ones(1, 8, 10, 3))
    with pytest.raises(ValueError, match="D11 and D21"):
        match(X, X, D11=torch.ones(1, 8, 9, 4))
    with pytest.raises(ValueError, match="idx_init values"):
        match(X, X, idx_init=torch.full((1, 72), 72))
    with pytest.raises(ValueError, match="idx_init must be"):
        match(X, X, idx_init=torch.zeros(1, 71, dtype=torch.long))
    with pytest.raises(ValueError, match="3x3"):
        match(torch.ones(1, 2, 9, 3), torch.ones(1, 2, 9, 3))


def test_config_override_changes_validity(room: Pair):
    strict = match(room.X11, room.X21, cfg=replace(MatchingConfig(), dist_thresh=1e-4))
    loose = match(room.X11, room.X21)
    assert strict.valid.sum() < loose.valid.sum()
    assert not (strict.valid & ~loose.valid).any()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_agrees_with_cpu(room: Pair):
    cpu = match(room.X11, room.X21, room.D11, room.D21)
    gpu = match(*(t.cuda() for t in (room.X11, room.X21, room.D11, room.D21)))
    assert (gpu.idx.cpu() == cpu.idx).float().mean() > 0.999
    assert (gpu.valid.cpu() == cpu.valid).float().mean() > 0.999
