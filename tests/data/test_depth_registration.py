"""Depth-to-colour registration (issue 28): depth from its own camera, reprojected into the colour camera.

The scene is two planes, a slanted wall and a nearer board in front of part of it, ray-cast
exactly from each camera, so the true registered depth of every colour pixel is known.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gtsam_mamd.data.depth_registration import DepthToColour, register_depth
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.errors import DataError

K_C = np.array([[80.0, 0.0, 39.5], [0.0, 80.0, 29.5], [0.0, 0.0, 1.0]])
SHAPE_C = (60, 80)
K_D = np.array([[100.0, 0.0, 59.5], [0.0, 100.0, 44.5], [0.0, 0.0, 1.0]])
SHAPE_D = (90, 120)


def _extrinsic() -> np.ndarray:
    """The depth camera 5 cm to the side of the colour camera and turned 2 degrees about y."""
    a = np.radians(2.0)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]]
    T[:3, 3] = [0.05, 0.0, 0.0]
    return T


def _ray_cast(K: np.ndarray, shape: tuple[int, int], T_wc: np.ndarray) -> np.ndarray:
    """Depth (H, W) of the two-plane scene (world = colour camera) seen by a camera at ``T_wc``."""
    H, W = shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    R, c = T_wc[:3, :3], T_wc[:3, 3]
    d_w = rays @ R.T
    best = np.full(shape, np.inf)
    # wall: z = 2 + 0.3 x; board: z = 1.2 for x < 0 (metres, colour camera coordinates)
    for n, off, keep in ((np.array([-0.3, 0.0, 1.0]), 2.0, lambda p: np.ones(p.shape[:2], bool)),
                         (np.array([0.0, 0.0, 1.0]), 1.2, lambda p: p[..., 0] < 0.0)):
        t = (off - c @ n) / (d_w @ n)
        p = c + t[..., None] * d_w
        ok = (t > 0) & keep(p)
        best = np.where(ok & (t < best), t, best)
    return best.astype(np.float32)  # rays have unit z, so t is the depth


def test_registered_depth_matches_the_colour_cameras_true_depth():
    T_cd = _extrinsic()
    depth_d = _ray_cast(K_D, SHAPE_D, T_cd)
    truth = _ray_cast(K_C, SHAPE_C, np.eye(4))
    reg = register_depth(depth_d, DepthToColour(K_D, T_cd), K_C, SHAPE_C)
    assert reg.shape == SHAPE_C and reg.dtype == np.float32
    valid = reg > 0
    assert valid.mean() > 0.85  # a wider, finer depth camera: all but the board's shadow
    rel = np.abs(reg[valid] - truth[valid]) / truth[valid]
    # nearest-pixel reprojection: within a pixel's footprint of the slanted wall; the z-buffer keeps
    # the board in front of the wall (a wall point written over the board would be 40 % off)
    assert np.quantile(rel, 0.98) < 0.01
    board = valid & (truth < 1.3)
    assert board.sum() > 100 and np.mean(np.abs(reg[board] - truth[board]) < 0.01 * truth[board]) > 0.95
    # an identity extrinsic and equal cameras change nothing
    np.testing.assert_array_equal(register_depth(truth, DepthToColour(K_C, np.eye(4)), K_C, SHAPE_C), truth)


def _write_folder(root, T_cd, with_K_depth=True):
    (root / "images").mkdir(parents=True)
    (root / "depth").mkdir()
    cv2.imwrite(str(root / "images" / "00000.png"), np.full(SHAPE_C + (3,), 128, np.uint8))
    depth_d = _ray_cast(K_D, SHAPE_D, T_cd)
    cv2.imwrite(str(root / "depth" / "00000.png"), np.rint(depth_d * 1000).astype(np.uint16))
    np.savetxt(root / "K.txt", K_C)
    if with_K_depth:
        np.savetxt(root / "K_depth.txt", K_D)
    (root / "T_colour_depth.txt").write_text(" ".join(f"{x:.12g}" for x in T_cd.reshape(-1)) + "\n")
    return root


def test_rgbd_folder_reads_unregistered_depth_into_the_colour_camera(tmp_path):
    T_cd = _extrinsic()
    seq = open_sequence(resolve_sequence(_write_folder(tmp_path / "seq", T_cd), fmt="rgbd_folder"))
    frame = seq[0]
    truth = _ray_cast(K_C, SHAPE_C, np.eye(4))
    valid = frame.depth > 0
    assert frame.depth.shape == SHAPE_C and valid.mean() > 0.85
    assert np.quantile(np.abs(frame.depth[valid] - truth[valid]) / truth[valid], 0.98) < 0.01


def test_bad_depth_camera_files_are_named(tmp_path):
    with pytest.raises(DataError, match="needs the depth intrinsics"):
        open_sequence(resolve_sequence(_write_folder(tmp_path / "a", _extrinsic(), with_K_depth=False),
                                       fmt="rgbd_folder"))
    T = _extrinsic()
    T[:3, :3] *= 1.1
    with pytest.raises(DataError, match="must be rigid"):
        open_sequence(resolve_sequence(_write_folder(tmp_path / "b", T), fmt="rgbd_folder"))
