"""The ``simulated`` prior's noise model: seeded, per-pair scale, outlier fraction, descriptors.

Everything is measured against the synthetic renderer's ground truth (depth and poses).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from factors import sim3
from gtsam_mamd.errors import DataError
from gtsam_mamd.prior import make_prior, simulated
from gtsam_mamd.prior.simulated import SimulatedNoise, SimulatedPrior
from tests.frontend.synth_frames import frame


def ratio_to_truth(X: torch.Tensor, f) -> np.ndarray:
    """Per-pixel z of a pointmap in f's own camera over f's true depth, at pixels with depth."""
    ok = f.depth > 0
    return X[..., 2].numpy()[ok] / f.depth[ok]


def test_outputs_are_flagged_simulated():
    prior = make_prior("simulated", device="cpu")
    assert prior.capabilities.simulated and not prior.capabilities.metric and prior.capabilities.descriptors
    assert prior.pair(frame(0), frame(1)).simulated


def test_needs_ground_truth():
    f = frame(0)
    f.depth = None
    with pytest.raises(DataError, match="ground-truth depth"):
        SimulatedPrior("cpu").mono(f)


def test_noise_is_seeded_and_deterministic():
    a = SimulatedPrior("cpu", seed=3).pair(frame(0), frame(2))
    b = SimulatedPrior("cpu", seed=3).pair(frame(0), frame(2))  # new prior, new frames: nothing cached
    c = SimulatedPrior("cpu", seed=4).pair(frame(0), frame(2))
    for field in dataclasses.fields(a):
        va, vb, vc = getattr(a, field.name), getattr(b, field.name), getattr(c, field.name)
        if isinstance(va, torch.Tensor):
            assert torch.equal(va, vb), field.name
            assert not torch.equal(va, vc), field.name
    tokens = [SimulatedPrior("cpu", seed=s).encode(frame(0)).retrieval for s in (3, 3, 4)]
    assert np.array_equal(tokens[0], tokens[1]) and not np.array_equal(tokens[0], tokens[2])


def test_noise_does_not_depend_on_where_the_data_lies():
    """The same frames read from two folders get the same noise; another frame gets its own."""
    here, there = frame(0), frame(0)
    here.source, there.source = "/data/a/frame000000.jpg", "/elsewhere/b/frame000000.jpg"
    a = SimulatedPrior("cpu", seed=3).pair(here, frame(2))
    b = SimulatedPrior("cpu", seed=3).pair(there, frame(2))
    assert all(torch.equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
               if isinstance(getattr(a, f.name), torch.Tensor))
    assert not np.array_equal(SimulatedPrior("cpu").encode(frame(0)).retrieval,
                              SimulatedPrior("cpu").encode(frame(1)).retrieval)


def test_descriptor_cache_is_bounded_and_changes_nothing(monkeypatch):
    """The per-frame noise-free descriptors are kept within their byte budget (here three frames'),
    the most recently used first, and a pair decoded with them cached equals one decoded by a fresh prior."""
    one = SimulatedPrior("cpu")._descriptors(frame(0)).nbytes
    monkeypatch.setattr(simulated, "SURFACE_CACHE_BYTES", 3 * one)
    prior = SimulatedPrior("cpu", seed=1)
    for j in range(8):
        prior.pair(frame(0), frame(j))
    assert len(prior._surface) == 3 and sum(a.nbytes for a in prior._surface.values()) <= 3 * one
    again, fresh = prior.pair(frame(3), frame(5)), SimulatedPrior("cpu", seed=1).pair(frame(3), frame(5))
    assert torch.equal(again.D_ji, fresh.D_ji) and torch.equal(again.D_ii, fresh.D_ii)


def test_per_pair_scale_error():
    """Both pointmaps of a pair share one scale; different pairs have different scales, with the
    configured spread of the log scale."""
    sigma = 0.05
    prior = SimulatedPrior("cpu", seed=0, noise=SimulatedNoise(scale_sigma=sigma))
    f0 = frame(0)
    log_scales = []
    for j in range(1, 41):
        fj = frame(j)
        pred = prior.pair(f0, fj)
        s_i = np.median(ratio_to_truth(pred.X_ii, f0))
        # frame j's points in camera 0 against the true ones
        ok = fj.depth > 0
        X_true = sim3.act(sim3.relative(f0.T_wc_gt, fj.T_wc_gt), fj.camera.backproject(fj.depth)[ok].astype(np.float64))
        s_j = np.median(np.linalg.norm(pred.X_ji.numpy()[ok], axis=-1) / np.linalg.norm(X_true, axis=-1))
        assert abs(s_i / s_j - 1.0) < 1e-3, f"pair (0, {j}): its two pointmaps disagree in scale"
        log_scales.append(np.log(s_i))
    spread = np.std(log_scales)
    assert 0.6 * sigma < spread < 1.5 * sigma, spread
    assert abs(np.mean(log_scales)) < 3 * sigma / np.sqrt(len(log_scales))
    unscaled = SimulatedPrior("cpu", noise=SimulatedNoise(scale_sigma=0.0)).pair(f0, frame(1)).X_ii
    assert np.median(ratio_to_truth(unscaled, f0)) == pytest.approx(1.0, abs=1e-3)  # 50x below sigma


@pytest.mark.parametrize("outlier_frac", [0.02, 0.1])
def test_outlier_fraction_as_configured(outlier_frac):
    """Outliers are the pixels whose depth is off by more than 5 sigma of the depth noise; a draw of
    exp(U(-0.7, 0.7)) lands inside that band with probability 0.015 / 0.7, so the measured fraction
    is ``outlier_frac (1 - 0.021)``, within binomial noise."""
    noise = SimulatedNoise(outlier_frac=outlier_frac, scale_sigma=0.0)
    prior = SimulatedPrior("cpu", seed=1, noise=noise)
    ratios = np.concatenate([ratio_to_truth(prior.pair(frame(i), frame(i + 1)).X_ii, frame(i))
                             for i in range(0, 20, 4)])
    measured = np.mean(np.abs(np.log(ratios)) > 5 * noise.depth_noise)
    expected = outlier_frac * (1 - 5 * noise.depth_noise / 0.7)
    assert abs(measured - expected) < 4 * np.sqrt(expected / len(ratios)), (measured, expected)
    inliers = np.log(ratios)[np.abs(np.log(ratios)) < 5 * noise.depth_noise]
    assert np.std(inliers) == pytest.approx(noise.depth_noise, rel=0.1)


def _correspondences(f_i, f_j):
    """Pixels (linear index) n of f_j and p of f_i seeing the same surface point (ground truth)."""
    cam = f_j.camera
    X = cam.backproject(f_j.depth).reshape(-1, 3).astype(np.float64)
    P = sim3.act(sim3.relative(f_i.T_wc_gt, f_j.T_wc_gt), X)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(P[:, 0] / P[:, 2] * cam.fx + cam.cx)
        v = np.round(P[:, 1] / P[:, 2] * cam.fy + cam.cy)
    ok = (f_j.depth.reshape(-1) > 0) & (P[:, 2] > 0.1) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    n = np.flatnonzero(ok)
    p = (v[ok] * cam.width + u[ok]).astype(int)
    seen = np.abs(f_i.depth.reshape(-1)[p] - P[ok, 2]) < 0.01 * P[ok, 2]
    return n[seen], p[seen]


def test_descriptors_identify_surface_points():
    """A surface point's descriptor is the same in both views (up to noise and the sub-pixel
    offset), unrelated points' descriptors are uncorrelated, and within the refinement's 7x7
    window the true pixel wins most often."""
    f_i, f_j = frame(0), frame(4)
    pred = SimulatedPrior("cpu", seed=0).pair(f_i, f_j)
    D_i = pred.D_ii.reshape(-1, pred.D_ii.shape[-1]).numpy()
    D_j = pred.D_ji.reshape(-1, pred.D_ji.shape[-1]).numpy()
    assert np.allclose(np.linalg.norm(D_i, axis=1), 1.0, atol=1e-5)
    n, p = _correspondences(f_i, f_j)
    assert len(n) > 5000
    same = np.einsum("kd,kd->k", D_j[n], D_i[p])
    rng = np.random.default_rng(0)
    other = np.einsum("kd,kd->k", D_j[n], D_i[rng.permutation(p)])
    assert np.median(same) > 0.85 and abs(np.mean(other)) < 0.05, (np.median(same), np.mean(other))
    # the best of the 49 candidates around the true pixel is the true pixel or a neighbour
    W, H = f_i.camera.width, f_i.camera.height
    pu, pv = p % W, p // W
    inner = (pu >= 3) & (pu < W - 3) & (pv >= 3) & (pv < H - 3)
    du, dv = np.meshgrid(np.arange(-3, 4), np.arange(-3, 4))
    cand = (pv[inner, None] + dv.reshape(1, -1)) * W + pu[inner, None] + du.reshape(1, -1)
    scores = np.einsum("kd,kcd->kc", D_j[n[inner]], D_i[cand])
    best = scores.argmax(axis=1)
    off = np.maximum(np.abs(du.reshape(-1)[best]), np.abs(dv.reshape(-1)[best]))
    assert np.mean(off <= 1) > 0.9, np.mean(off <= 1)
