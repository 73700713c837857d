"""Sim(3) conventions against gtsam.Similarity3."""

import numpy as np
import pytest
import torch

from factors import sim3
from tests.factors.problems import random_pose


def test_round_trip_and_action_match_gtsam(rng):
    for _ in range(20):
        T = random_pose(rng)
        S = sim3.to_gtsam(T)
        np.testing.assert_allclose(sim3.from_gtsam(S), T, atol=1e-12)
        p = rng.normal(size=3)
        np.testing.assert_allclose(S.transformFrom(p), sim3.act(T, p), atol=1e-12)
        R, t, s = sim3.decompose(T)
        np.testing.assert_allclose(S.scale(), s, rtol=1e-12)
        np.testing.assert_allclose(S.rotation().matrix(), R, atol=1e-12)
        np.testing.assert_allclose(s * S.translation(), t, atol=1e-12)


def test_compose_inverse_relative_match_gtsam(rng):
    A, B = random_pose(rng), random_pose(rng)
    SA, SB = sim3.to_gtsam(A), sim3.to_gtsam(B)
    np.testing.assert_allclose(sim3.from_gtsam(SA.compose(SB)), A @ B, atol=1e-10)
    np.testing.assert_allclose(sim3.from_gtsam(SA.inverse()), sim3.inverse(A), atol=1e-10)
    np.testing.assert_allclose(sim3.from_gtsam(SA.between(SB)), sim3.relative(A, B), atol=1e-10)


def test_exp_log_retract_adjoint(rng):
    T = random_pose(rng)
    xi = rng.normal(size=7) * 0.3
    np.testing.assert_allclose(sim3.log(sim3.exp(xi)), xi, atol=1e-9)
    np.testing.assert_allclose(sim3.retract(T, xi), sim3.from_gtsam(sim3.to_gtsam(T).retract(xi)), atol=1e-10)
    lhs = T @ sim3.exp(xi) @ sim3.inverse(T)
    np.testing.assert_allclose(lhs, sim3.exp(sim3.adjoint(T) @ xi), atol=1e-9)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_batched_action_numpy_and_torch(rng, dtype):
    Ts = np.stack([random_pose(rng) for _ in range(4)])
    X = rng.normal(size=(4, 10, 3)).astype(dtype)
    ref = np.stack([sim3.act(Ts[b], X[b].astype(np.float64)) for b in range(4)])
    out_np = sim3.act(Ts, X)
    assert out_np.dtype == dtype
    np.testing.assert_allclose(out_np, ref, rtol=1e-5 if dtype == np.float32 else 1e-12, atol=1e-4)
    tdtype = torch.float32 if dtype == np.float32 else torch.float64
    out_t = sim3.act(torch.as_tensor(Ts), torch.as_tensor(X, dtype=tdtype))
    assert out_t.dtype == tdtype
    np.testing.assert_allclose(out_t.numpy(), ref, rtol=1e-5 if dtype == np.float32 else 1e-12, atol=1e-4)
    inv = sim3.inverse(torch.as_tensor(Ts))
    np.testing.assert_allclose((inv @ torch.as_tensor(Ts)).numpy(), np.broadcast_to(np.eye(4), (4, 4, 4)), atol=1e-10)


def test_rotation_angle_ignores_scale(rng):
    c, s_ = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])
    A = sim3.make(np.eye(3), rng.normal(size=3), 2.0)
    B = A @ sim3.make(R, rng.normal(size=3), 0.5)
    assert abs(sim3.rotation_angle(A, B) - 0.3) < 1e-9 and sim3.rotation_angle(B, B) < 1e-6


def test_psi_unit_rays():
    X = np.array([[3.0, 0.0, 4.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(sim3.psi(X), [[0.6, 0.0, 0.8], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(sim3.psi(torch.tensor(X)).numpy(), sim3.psi(X))


def test_tum_keeps_scale_in_translation(rng):
    T = random_pose(rng)
    t, q = sim3.to_tum(T)
    np.testing.assert_allclose(t, T[:3, 3])
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    R, _, _ = sim3.decompose(T)
    np.testing.assert_allclose(sim3.from_tum(t, q)[:3, :3], R, atol=1e-12)


def test_closed_form_adjoint_equals_gtsam(rng):
    for _ in range(5):
        T = random_pose(rng)
        np.testing.assert_allclose(sim3.adjoint(T), sim3.to_gtsam(T).AdjointMap(), atol=1e-12)
