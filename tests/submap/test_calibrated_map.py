"""Calibrated runs export the points the keyframe graph optimised: on the keyframes' rays, as MASt3R-SLAM's
``save_reconstruction`` writes them (docs/fidelity.md, item "calibrated map export")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.ply import read_ply
from gtsam_mamd.submap.format import Manifest, SubmapData
from gtsam_mamd.submap.writer import write_submap

H, W = 6, 8
CAMERA = Camera(W, H, 7.0, 6.5, 3.6, 2.4)


def _submap(use_calib: bool) -> SubmapData:
    """One keyframe whose pointmap is off its rays (x, y noisy), at a Sim(3) pose with scale 1.3."""
    rng = np.random.default_rng(0)
    z = rng.uniform(1.0, 3.0, (H, W))
    X = CAMERA.backproject(z).astype(np.float64) + np.stack([rng.normal(0, 0.05, (H, W))] * 2 + [np.zeros((H, W))], -1)
    T = sim3.make(sim3.exp(np.array([0.1, -0.2, 0.05, 0, 0, 0, 0]))[:3, :3], [0.5, 0.1, -0.3], 1.3)
    frames = {"frame_index": np.array([0]), "timestamp": np.array([0.0]), "kf": np.array([0]),
              "T_kf": np.eye(4)[None], "status": np.array([0], np.int8)}
    return SubmapData(manifest=Manifest(use_calib=use_calib, camera=CAMERA), kf_id=np.array([0]),
                      frame_index=np.array([0]), timestamp=np.array([0.0]), T_wc=T[None], X=X[None].astype(np.float16),
                      C=np.full((1, H, W), 5.0, np.float16), N=np.array([1], np.int32),
                      rgb=np.zeros((1, H, W, 3), np.uint8), encodings={}, retrieval=[np.zeros((1, 4), np.float32)],
                      frames=frames)


def _ray_error(points_c: np.ndarray) -> float:
    """Largest distance (m) of camera points (H*W, 3), in pixel order, from their pixels' rays."""
    on_ray = CAMERA.backproject(points_c[:, 2].reshape(H, W)).reshape(-1, 3)
    return float(np.abs(points_c - on_ray).max())


@pytest.mark.parametrize("use_calib", [True, False])
def test_exported_map_lies_on_the_keyframe_rays_in_calibrated_mode(use_calib, tmp_path):
    data = _submap(use_calib)
    write_submap(tmp_path / "sub", data)
    ply = read_ply(tmp_path / "sub" / "map.ply")
    xyz = ply["xyz"]
    assert len(xyz) == H * W
    err = _ray_error(sim3.act(sim3.inverse(data.T_wc[0]), xyz))
    if use_calib:
        assert err < 1e-5, f"calibrated map is {err:.2e} m off the rays"
        np.testing.assert_allclose(data.points(0)[..., 2], data.X[0, ..., 2].astype(np.float64))  # z kept
    else:
        assert err > 1e-2, f"the uncalibrated map keeps the predicted x, y ({err:.2e} m off the rays)"
        np.testing.assert_array_equal(data.points(0), data.X[0].astype(np.float64))


def test_a_default_manifest_is_uncalibrated():
    data = dataclasses.replace(_submap(True), manifest=Manifest(camera=CAMERA))
    assert not data.calibrated
