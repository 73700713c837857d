"""Reconstruction metrics on hand-made clouds with known distances."""

import gtsam
import numpy as np
import pytest

from factors.sim3 import act, inverse, make
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.errors import DataError
from gtsam_mamd.eval.recon import (ReconProtocol, backproject_depths, evaluate_reconstruction, icp_refine,
                                   reconstruction_metrics)


def plane(n=60, spacing=0.01, z=0.0, offset=(0.0, 0.0)):
    """An n x n grid of points at ``spacing`` metres in the plane z."""
    u, v = np.meshgrid(np.arange(n) * spacing + offset[0], np.arange(n) * spacing + offset[1])
    return np.stack([u.ravel(), v.ravel(), np.full(u.size, z)], 1)


def corner(n=3000, seed=0):
    """Three bumpy orthogonal walls, randomly sampled: ICP can lock onto it in all 6 DoF."""
    rng = np.random.default_rng(seed)
    uv = rng.random((n, 2))
    a = np.stack([uv[:, 0], uv[:, 1], 0.05 * np.sin(9 * uv[:, 0]) * np.cos(7 * uv[:, 1])], 1)
    return np.concatenate([a, a[:, [2, 0, 1]], a[:, [1, 2, 0]]]) + [0.1, -0.2, 0.3]


def test_parallel_planes_two_centimetres_apart():
    gt = plane()
    m = reconstruction_metrics(plane(z=0.02), gt)
    assert m.accuracy == pytest.approx(0.02, abs=1e-12)
    assert m.completion == pytest.approx(0.02, abs=1e-12)
    assert m.chamfer == pytest.approx(0.02, abs=1e-12)
    assert m.precision == m.recall == m.fscore == 1.0
    assert m.completion_ratio == 100.0
    assert m.est_excluded == m.gt_excluded == 0.0


def test_planes_six_centimetres_apart_fail_the_five_centimetre_test():
    m = reconstruction_metrics(plane(z=0.06), plane())
    assert m.accuracy == pytest.approx(0.06, abs=1e-12)
    assert m.precision == m.recall == m.fscore == 0.0
    assert m.completion_ratio == 0.0


def test_known_fractions_beyond_five_centimetres_and_beyond_the_threshold():
    gt = plane()
    interior = plane(40, offset=(0.1, 0.1))  # away from the edges: nearest GT point is straight below
    near = interior[:500] + [0, 0, 0.10]      # 10 cm off: beyond 5 cm, within 0.5 m
    far = interior[500:800] + [0, 0, 1.00]    # 1 m off: beyond the 0.5 m threshold
    est = np.concatenate([gt, near, far])
    n, n1, n2 = len(gt), len(near), len(far)
    m = reconstruction_metrics(est, gt, beyond="exclude")  # left out of the accuracy
    assert m.precision == pytest.approx(n / (n + n1 + n2))
    assert m.est_excluded == pytest.approx(n2 / (n + n1 + n2))
    assert m.accuracy == pytest.approx(np.sqrt(n1 * 0.10 ** 2 / (n + n1)))
    assert m.accuracy_mean == pytest.approx(n1 * 0.10 / (n + n1))
    assert m.completion == 0.0 and m.recall == 1.0
    p = m.precision
    assert m.fscore == pytest.approx(2 * p / (p + 1))
    clipped = reconstruction_metrics(est, gt)  # the paper's default: clipped to 0.5 m
    assert clipped.accuracy == pytest.approx(np.sqrt((n1 * 0.10 ** 2 + n2 * 0.5 ** 2) / (n + n1 + n2)))
    assert clipped.accuracy_mean == pytest.approx((n1 * 0.10 + n2 * 0.5) / (n + n1 + n2))
    assert clipped.est_excluded == m.est_excluded and clipped.precision == m.precision


def test_clipped_distances_are_never_nan():
    m = reconstruction_metrics(plane(z=2.0), plane())
    assert m.accuracy == m.completion == pytest.approx(0.5) and m.est_excluded == 1.0


def test_nothing_within_the_threshold_gives_none_in_json():
    m = reconstruction_metrics(plane(z=2.0), plane(), beyond="exclude")
    assert np.isnan(m.accuracy)
    d = m.to_dict()
    assert d["accuracy"] is None and d["chamfer"] is None
    assert d["est_excluded"] == 1.0


def test_trajectory_sim3_brings_the_estimate_into_the_gt_frame():
    gt = corner()
    S = make(gtsam.Rot3.Expmap(np.array([0.4, -0.3, 0.9])).matrix(), [2.0, 1.0, -1.0], 0.3)
    est = act(inverse(S), gt)  # the estimate lives in a frame 1/0.3 times too large
    m = evaluate_reconstruction(est, gt, T_align=S, icp=False)
    assert m.accuracy < 1e-9 and m.completion < 1e-9
    unaligned = evaluate_reconstruction(est, gt, icp=False)
    assert unaligned.precision < 0.1


@pytest.mark.parametrize("direction", ["gt_to_est", "est_to_gt"])
def test_icp_removes_a_small_rigid_error(direction):
    gt = corner()
    dT = make(gtsam.Rot3.Expmap(np.array([0.02, -0.015, 0.01])).matrix(), [0.02, -0.015, 0.01])
    est = act(dT, gt)
    before = evaluate_reconstruction(est, gt, icp=False)
    after = evaluate_reconstruction(est, gt, icp=True, protocol=ReconProtocol(icp=direction))
    assert before.accuracy > 0.01
    assert after.accuracy < 1e-4
    assert after.icp_fitness == pytest.approx(1.0)
    assert np.allclose(after.T_est_to_gt @ dT, np.eye(4), atol=1e-4)
    res = icp_refine(est, gt)
    assert res.inlier_rmse < 1e-4


def test_backprojected_gt_of_a_wall_lies_on_the_wall():
    cam = Camera(64, 48, 50.0, 50.0, 31.5, 23.5)
    depth = np.full((48, 64), 2.0)
    depth[:4] = 0.0           # invalid rows are skipped
    depth[4:8] = np.nan
    T = make(gtsam.Rot3.Expmap(np.array([0.0, 0.3, 0.0])).matrix(), [1.0, 0.5, -0.2])
    pts = backproject_depths([depth], cam, [T])
    assert len(pts) == 40 * 64
    in_cam = act(inverse(T), pts)
    assert np.allclose(in_cam[:, 2], 2.0)
    down = backproject_depths([depth, depth], [cam, cam], [T, T], voxel=0.05)
    assert 0 < len(down) < len(pts)
    assert np.allclose(act(inverse(T), down)[:, 2], 2.0, atol=1e-9)


def test_voxelised_protocol_downsamples_the_estimate():
    gt = corner()
    full = evaluate_reconstruction(gt, gt, icp=False)
    ours = evaluate_reconstruction(gt, gt, icp=False, protocol=ReconProtocol.ours())
    assert ours.n_est < full.n_est == len(gt)
    assert ReconProtocol.ours() == ReconProtocol("exclude", "est_to_gt", 0.01)


def test_bad_protocols_are_named():
    with pytest.raises(DataError, match="beyond='drop'"):
        ReconProtocol(beyond="drop")
    with pytest.raises(DataError, match="icp='both'"):
        ReconProtocol(icp="both")
    with pytest.raises(DataError, match="voxel must be positive"):
        ReconProtocol(voxel=0.0)


def test_backprojection_rejects_bad_input():
    cam = Camera(8, 6, 5.0, 5.0, 3.5, 2.5)
    with pytest.raises(DataError, match=r"depth map 0: shape \(5, 8\) does not match"):
        backproject_depths([np.ones((5, 8))], cam, [np.eye(4)])
    with pytest.raises(DataError, match="distortion"):
        backproject_depths([np.ones((6, 8))], Camera(8, 6, 5.0, 5.0, 3.5, 2.5, (0.1, 0, 0, 0)), [np.eye(4)])
    with pytest.raises(DataError, match="no valid depth"):
        backproject_depths([np.zeros((6, 8))], cam, [np.eye(4)])
    with pytest.raises(DataError, match="estimated cloud: 1 of 2 points are not finite"):
        reconstruction_metrics(np.array([[0, 0, 0], [np.nan, 0, 0]]), plane())
