"""The compiled CPU kernels (numba, :mod:`gtsam_mamd.kernels`) against the torch reference.

Matching and refinement must pick the same pixels (the refinement's scores are exact integers in
both, whatever the summation order), the tracker's Gram matrices must agree to 1e-9 relative in
float64. float32 LM positions are compared with a small allowance: torch's own
float32 result changes with its CPU kernels (AVX2 fused multiply-adds in ``grid_sample``), by the
same one or two pixels in 10^4, while the compiled kernel reproduces torch's scalar
(``ATEN_CPU_CAPABILITY=default``) arithmetic.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from factors import sim3
from gtsam_mamd import kernels
from gtsam_mamd.config import load_config
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.frontend.matching import (DESC_SCALE, SCORE_FLOOR, index_to_pixel, match, quantise_descriptors,
                                          refine_matches)
from gtsam_mamd.frontend.pose import PixelResidual, RayResidual, solve_pose
from tests.frontend.test_matching import render_pair, tiny_pair

pytest.importorskip("numba", reason="the compiled kernels need numba (pip install gtsam-mamd[fast])")


def both(fn):
    """``fn()`` under the torch backend and under the compiled one."""
    with kernels.backend("torch"):
        ref = fn()
    with kernels.backend("auto"):
        assert kernels.use_compiled(torch.zeros(1))
        out = fn()
    return ref, out


@pytest.fixture(scope="module")
def pair32():
    return render_pair(96, 72, f=60.0)


def test_match_float64_identical_to_torch():
    pair = render_pair(96, 72, f=60.0, dtype=torch.float64)
    ref, out = both(lambda: match(pair.X11, pair.X21, pair.D11, pair.D21))
    assert torch.equal(ref.idx, out.idx) and torch.equal(ref.valid, out.valid)


@pytest.mark.parametrize("seed", [1, 2])
def test_match_with_holes_float64_identical_to_torch_where_valid(seed):
    """Noisy points with holes: LM runs that do not converge wander, and where they end depends
    on rounding (torch's AVX2 and scalar kernels disagree there too); valid matches are identical."""
    X11, X21, D11, D21 = (torch.from_numpy(a)[None] for a in tiny_pair(seed, holes=True))
    ref, out = both(lambda: match(X11, X21, D11, D21))
    assert torch.equal(ref.valid, out.valid)
    assert torch.equal(ref.idx[ref.valid], out.idx[out.valid])
    differ = int((ref.idx != out.idx).sum())
    assert differ <= ref.idx.numel() // 50, f"{differ} of {ref.idx.numel()} unconverged indices differ"


def test_match_float32_agrees_with_torch(pair32):
    ref, out = both(lambda: match(pair32.X11, pair32.X21, pair32.D11, pair32.D21))
    differ = int((ref.idx != out.idx).sum())
    assert differ <= ref.idx.numel() // 2000, f"{differ} of {ref.idx.numel()} indices differ"
    assert int((ref.valid != out.valid).sum()) <= ref.idx.numel() // 2000


def test_refinement_float32_identical_to_torch(pair32):
    H, W = pair32.X11.shape[1:3]
    starts = index_to_pixel(match(pair32.X11, pair32.X21).idx, W)
    rng = torch.Generator().manual_seed(0)
    random = torch.stack((torch.randint(0, W, (1, H * W), generator=rng),
                          torch.randint(0, H, (1, H * W), generator=rng)), dim=-1)
    for p1 in (starts, random):
        for radius, dilation in ((3, 5), (1, 2)):
            ref, out = both(lambda: refine_matches(pair32.D11, pair32.D21, p1, radius, dilation))
            assert torch.equal(ref, out)


@pytest.mark.parametrize("d", [3, 40])
def test_refinement_ties_go_to_the_first_candidate_in_scan_order(d):
    """Blocky descriptors tie exactly over whole windows, across the kernel's lanes and columns;
    windows of one, two and three lane groups down a column, one and two channel blocks."""
    H, W = 40, 56
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    label = (u // 4 + 2 * (v // 3)) % 3
    D = torch.nn.functional.normalize(torch.nn.functional.one_hot(label, d).float() + 0.1, dim=-1)[None]
    rng = torch.Generator().manual_seed(1)
    p1 = torch.stack((torch.randint(0, W, (1, H * W), generator=rng),
                      torch.randint(0, H, (1, H * W), generator=rng)), dim=-1)
    for radius, dilation in ((1, 1), (3, 5), (4, 2), (8, 1), (11, 1)):
        ref, out = both(lambda: refine_matches(D, D.roll(1, 2), p1, radius, dilation))
        assert torch.equal(ref, out), (radius, dilation)


def test_refinement_treats_nan_descriptors_as_zero(pair32):
    D11 = pair32.D11.clone()
    D11[0, 10:20, 30:50] = float("nan")
    p1 = index_to_pixel(torch.arange(D11.shape[1] * D11.shape[2])[None], D11.shape[2])
    ref, out = both(lambda: refine_matches(D11, pair32.D21, p1))
    assert torch.equal(ref, out)


def test_quantised_descriptors_identical_in_kernel_and_torch():
    """The integers both paths score: clipping, NaN and infinities, exact halves (to even)."""
    half = 0.5 / DESC_SCALE
    special = [float("nan"), float("inf"), -float("inf"), 1.5, -1.0, 1.0, half, 3 * half, -half, 2 ** -30, 0.0]
    rng = np.random.default_rng(0)
    D = torch.from_numpy(np.concatenate((rng.normal(size=(1, 3, 5, 24)).ravel(), special)).reshape(1, 1, -1, 1))
    compiled = kernels.compiled("matching", D)
    for dtype in (torch.float32, torch.float64):
        x = D.to(dtype)
        out = np.empty((1, 3, x.shape[2] + 2, 32), np.int16)
        compiled.quantise_kernel(x.numpy(), 1, float(DESC_SCALE), out)
        assert np.array_equal(out[0, 1, 1:-1, 0], quantise_descriptors(x)[0, 0, :, 0].numpy())
        assert not out[0, 0].any() and not out[0, 2].any() and not out[0, :, [0, -1]].any() and not out[..., 1:].any()
    tail = quantise_descriptors(D)[0, 0, -len(special):, 0].tolist()
    assert tail == [0, DESC_SCALE, -DESC_SCALE, DESC_SCALE, -DESC_SCALE, DESC_SCALE, 0, 2, 0, 0, 0]


def test_refinement_does_not_depend_on_the_summation_order(pair32, monkeypatch):
    """The torch path's scores are exact integers, so a matrix product that sums the channels in
    reverse gives the same pixels as BLAS, and as the compiled kernel."""
    H, W = pair32.X11.shape[1:3]
    p1 = index_to_pixel(match(pair32.X11, pair32.X21).idx, W)
    ref, out = both(lambda: refine_matches(pair32.D11, pair32.D21, p1))
    bmm = torch.bmm

    def reversed_bmm(a, b):
        return (a.flip(-1)[..., None] * b.flip(-2)[:, None, :, 0, None]).sum(-2) if b.shape[-1] == 1 else bmm(a, b)

    monkeypatch.setattr(torch, "bmm", reversed_bmm)
    with kernels.backend("torch"):
        reversed_ = refine_matches(pair32.D11, pair32.D21, p1)
    assert torch.equal(ref, out) and torch.equal(ref, reversed_)


def test_integer_scores_keep_the_float_matches(pair32):
    """Quantised scores pick the float32 search's pixel for nearly every match."""
    H, W = pair32.X11.shape[1:3]
    p1 = index_to_pixel(match(pair32.X11, pair32.X21).idx, W)[0]
    D11, D21 = pair32.D11[0].double(), pair32.D21[0].reshape(H * W, -1).double()
    out = refine_matches(pair32.D11, pair32.D21, p1[None])[0]
    same = 0
    for n in range(0, H * W, 7):
        u0, v0 = (int(x) for x in p1[n])
        best = SCORE_FLOOR
        for dilation in range(5, 0, -1):
            top, cand = -np.inf, (u0, v0)
            for a in range(-3, 4):
                for b in range(-3, 4):
                    u, v = u0 + a * dilation, v0 + b * dilation
                    if 0 <= u < W and 0 <= v < H and float(D21[n] @ D11[v, u]) > top:
                        top, cand = float(D21[n] @ D11[v, u]), (u, v)
            if top > best:
                best, (u0, v0) = top, cand
        same += (u0, v0) == tuple(int(x) for x in out[n])
    assert same >= 0.98 * len(range(0, H * W, 7)), f"{same} of {len(range(0, H * W, 7))} matches kept"


def _problem(n: int = 3000, seed: int = 0):
    rng = np.random.default_rng(seed)
    X_f = torch.from_numpy(rng.normal(size=(n, 3)) * [1.0, 0.7, 0.5] + [0.0, 0.0, 3.0])
    T = sim3.make(sim3.retract(np.eye(4), np.r_[0.02, -0.01, 0.03, 0, 0, 0, 0])[:3, :3],
                  np.array([0.05, -0.02, 0.03]), 1.04)
    X_k = torch.from_numpy((X_f.numpy() @ T[:3, :3].T + T[:3, 3]) * (1 + 0.01 * rng.normal(size=(n, 1))))
    sqrt_q = torch.from_numpy(rng.uniform(0.0, 1.5, n))
    sqrt_q[::9] = 0.0
    K = torch.tensor([[60.0, 0.0, 47.5], [0.0, 60.0, 35.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    uv = torch.from_numpy(np.stack((rng.uniform(0, 95, n), rng.uniform(0, 71, n)), -1))
    return X_k, X_f, sqrt_q, K, uv, T


def _residuals():
    X_k, X_f, sqrt_q, K, uv, _ = _problem()
    return (RayResidual(X_k, X_f, sqrt_q, 0.003, 0.05),
            PixelResidual(X_f, uv, torch.log(X_k[:, 2]), sqrt_q, K, (96, 72), 1.0, 0.05, -10.0, 1e-6))


@pytest.mark.parametrize("loss", ["huber", "cauchy", "l2"])
def test_gram_matches_torch_to_1e9(loss):
    for residual in _residuals():
        for T in (np.eye(4), sim3.retract(np.eye(4), np.r_[0.01, 0.0, -0.02, 0.1, -0.05, 0.02, 0.03])):
            (G_ref, c_ref), (G, c) = both(lambda: residual.gram(T, 1.345, loss, torch.float64))
            rel = np.abs(G - G_ref).max() / np.abs(G_ref).max()
            assert G.dtype == np.float64 and rel < 1e-9, f"{type(residual).__name__}: relative difference {rel:.2e}"
            assert abs(c - c_ref) <= 1e-9 * abs(c_ref), f"cost {c} vs {c_ref}"


def test_gram_of_float32_inputs_equals_their_float64_copy():
    """float32 inputs go to the kernels as they are; widening them there is exact."""
    X_k, X_f, sqrt_q, K, uv, _ = _problem()
    T = sim3.retract(np.eye(4), np.r_[0.01, 0.0, -0.02, 0.1, -0.05, 0.02, 0.03])
    x_k, x_f, q, u = (t.float() for t in (X_k, X_f, sqrt_q, uv))
    ray32 = RayResidual(x_k, x_f, q, 0.003, 0.05)
    pix32 = PixelResidual(x_f, u, torch.log(x_k[:, 2]), q, K, (96, 72), 1.0, 0.05, -10.0, 1e-6)
    ray64 = RayResidual(x_k.double(), x_f.double(), q.double(), 0.003, 0.05)
    ray64.s = ray32.s.double()
    pix64 = PixelResidual(x_f.double(), u.double(), pix32.logz_k.double(), q.double(), K, (96, 72), 1.0, 0.05,
                          -10.0, 1e-6)
    pix64.s = pix32.s.double()
    for r32, r64 in ((ray32, ray64), (pix32, pix64)):
        (G32, c32), (G64, c64) = r32.gram(T, 1.345), r64.gram(T, 1.345)
        assert np.array_equal(G32, G64) and c32 == c64


def test_solve_pose_same_pose_with_both_backends():
    X_k, X_f, sqrt_q, *_ = _problem()
    residual = RayResidual(X_k, X_f, sqrt_q, 0.003, 0.05)
    ref, out = both(lambda: solve_pose(residual, np.eye(4), 1.345, dtype=torch.float64))
    assert ref.ok and out.ok and ref.iterations == out.iterations
    err = np.abs(ref.T - out.T).max()
    assert err < 1e-9, f"poses differ by {err:.2e}"


def test_backend_from_config_and_bad_names():
    previous = kernels.get_backend()
    try:
        load_config(overrides=("kernels.backend=torch",))
        assert kernels.get_backend() == "torch" and not kernels.use_compiled(torch.zeros(1))
        with pytest.raises(ConfigError, match="kernels.backend"):
            load_config(overrides=("kernels.backend=fortran",))
        load_config()
        assert kernels.get_backend() == "auto"
    finally:
        kernels.set_backend(previous)
