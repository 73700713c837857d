"""Each loader on a small fixture in its real on-disk layout."""

from __future__ import annotations

import dataclasses
import pickle
import tracemalloc

import cv2
import numpy as np
import pytest
from tests.data.data_layouts import (EUROC_T_BS, HOLO_K, depth_raw, image, pose, write_euroc, write_replica,
                          write_rgbd_folder, write_tum)

from gtsam_mamd.config import DatasetConfig, load_config
from gtsam_mamd.data.loaders.options import parse_options
from gtsam_mamd.data.preprocess import network_frames
from gtsam_mamd.data.loaders.tum_rgbd import FREIBURG_CAMERAS
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.data.sequence import DataWarning
from gtsam_mamd.errors import ConfigError, DataError


def rgb_of(k, w, h):
    return cv2.cvtColor(image(k, w, h), cv2.COLOR_BGR2RGB)


def test_replica_frames_poses_depth_and_default_camera(tmp_path):
    root = write_replica(tmp_path / "apart_0_part1", n=4)
    seq = open_sequence(resolve_sequence(root))
    assert seq.format == "replica_multiagent" and len(seq) == 4 and seq.has_depth and seq.has_gt
    assert seq.camera.K.tolist() == [[600, 0, 599.5], [0, 600, 339.5], [0, 0, 1]]
    np.testing.assert_allclose(seq.timestamps, np.arange(4) / 30.0)
    f = seq[3]
    assert f.index == 3 and f.rgb.dtype == np.uint8 and f.rgb.shape == (680, 1200, 3)
    assert np.abs(f.rgb.astype(int) - rgb_of(3, 1200, 680)).mean() < 8  # JPEG; a channel swap gives ~60
    np.testing.assert_allclose(f.depth, depth_raw(3, 1200, 680) / 6553.5, rtol=1e-6)
    assert f.depth.dtype == np.float32 and f.depth[0, 0] == 0
    np.testing.assert_allclose(f.T_wc_gt, pose(3), atol=1e-9)
    t, T = seq.gt_trajectory()
    np.testing.assert_allclose(t, np.arange(4) / 30.0)
    np.testing.assert_allclose(T[2], pose(2), atol=1e-9)


def test_replica_aria_size_camera_json_and_truncation(tmp_path):
    aria = write_replica(tmp_path / "agent_0", n=3, size=(512, 512))
    assert open_sequence(resolve_sequence(aria)).camera.fx == 280.0
    cam = {"width": 64, "height": 48, "fx": 50.0, "fy": 51.0, "cx": 31.5, "cy": 23.5, "dist": [],
           "depth_scale": 1000.0, "rate": 10.0}
    synth = write_replica(tmp_path / "synth_part1", n=4, size=(64, 48), camera_json=cam, extra_poses=3)
    with pytest.warns(DataWarning, match="7 poses for 4 images"):
        seq = open_sequence(resolve_sequence(synth))
    assert len(seq) == 4 and (seq.camera.fy, seq.camera.cx) == (51.0, 31.5)
    np.testing.assert_allclose(seq.timestamps, np.arange(4) / 10.0)
    np.testing.assert_allclose(seq[1].depth[5, 5], (1000 + 10 + 5) / 1000.0, rtol=1e-6)


def test_aria_frames_go_to_the_network_square(tmp_path):
    """The paper runs Aria at 512x512; MASt3R-SLAM's code crops square frames to 4:3 (dataset.square_ok=false)."""
    aria = open_sequence(resolve_sequence(write_replica(tmp_path / "agent_0", n=1, size=(512, 512))))
    assert aria.square
    frame, _ = next(iter(network_frames(aria, load_config())))
    assert frame.rgb.shape[:2] == (512, 512) and frame.camera.cy == 255.5
    cropped, _ = next(iter(network_frames(aria, load_config(overrides=["dataset.square_ok=false"]))))
    assert cropped.rgb.shape[:2] == (384, 512) and cropped.camera.cy == 255.5 - 64
    other = open_sequence(resolve_sequence(write_replica(tmp_path / "part1", n=1, size=(64, 48),
                                                         camera_json={"width": 64, "height": 48, "fx": 50.0,
                                                                      "fy": 50.0, "cx": 31.5, "cy": 23.5})))
    assert not other.square
    with pytest.raises(ConfigError, match="'square' must be true or false"):
        parse_options({"square": "yes"}, "sequences.yaml: x")


def test_tum_association_intrinsics_and_depth_scale(tmp_path):
    root = write_tum(tmp_path / "rgbd_dataset_freiburg1_desk", n=4)
    seq = open_sequence(resolve_sequence(root))
    assert seq.format == "tum" and len(seq) == 4
    assert seq.camera == FREIBURG_CAMERAS[1] and seq.camera.distorted
    t_rgb = 1305031102.0 + np.arange(4) / 30.0
    np.testing.assert_allclose(seq.timestamps, t_rgb, atol=1e-6)
    f = seq[2]
    assert "depth" not in f.source
    np.testing.assert_allclose(f.depth, depth_raw(2, 640, 480) / 5000.0, rtol=1e-6)
    t_gt = 1305031102.0 + np.arange(30) / 100.0 - 0.002
    j = int(np.argmin(np.abs(t_gt - t_rgb[2])))
    np.testing.assert_allclose(f.T_wc_gt, pose(j), atol=1e-6)
    fr3 = write_tum(tmp_path / "rgbd_dataset_freiburg3_long_office_household", n=2)
    assert open_sequence(resolve_sequence(fr3)).camera == FREIBURG_CAMERAS[3]


def test_euroc_grey_seconds_calibration_and_cam0_ground_truth(tmp_path):
    root = write_euroc(tmp_path / "MH_01_easy", n=3)
    seq = open_sequence(resolve_sequence(root))
    assert seq.format == "euroc" and seq.always_undistort and not seq.has_depth
    assert (seq.camera.width, seq.camera.height, seq.camera.fx) == (752, 480, 458.654)
    assert len(seq.camera.dist) == 4
    np.testing.assert_allclose(seq.timestamps, 1403636579.763555584 + np.arange(3) * 0.05, atol=1e-6)
    f = seq[1]
    assert f.rgb.shape == (480, 752, 3)
    assert np.array_equal(f.rgb[..., 0], f.rgb[..., 2])
    assert np.array_equal(f.rgb[..., 0], image(1, 752, 480)[:, :, 0])
    T_BS = np.array(EUROC_T_BS).reshape(4, 4)
    np.testing.assert_allclose(f.T_wc_gt, pose(10) @ T_BS, atol=1e-6)  # 50 ms = 10 GT samples
    assert not open_sequence(resolve_sequence(write_euroc(tmp_path / "V1_01", gt=False))).has_gt


def test_rgbd_folder_sorted_pairing_scale_and_intrinsics(tmp_path):
    root = write_rgbd_folder(tmp_path / "clip", n=6, first=3)
    seq = open_sequence(resolve_sequence(root, options={"rate": 10.0}))
    assert seq.format == "rgbd_folder" and len(seq) == 6
    np.testing.assert_allclose(seq.camera.K, HOLO_K)
    np.testing.assert_allclose(seq.timestamps, np.arange(6) / 10.0)
    f = seq[0]
    assert f.source.endswith("00003.jpg")
    np.testing.assert_allclose(f.depth, depth_raw(0, 540, 360) / 1000.0, rtol=1e-6)
    np.testing.assert_allclose(seq[5].T_wc_gt, pose(5), atol=1e-9)


def test_image_folder_natural_order_and_rate(tmp_path):
    root = tmp_path / "imgs"
    root.mkdir()
    for k in (0, 1, 2, 10):
        cv2.imwrite(str(root / f"img{k}.png"), image(k, 32, 24))
    seq = open_sequence(resolve_sequence(root))
    assert seq.format == "image_folder" and not seq.calibrated and not seq.has_gt
    assert [f.source.rsplit("/", 1)[1] for f in seq] == ["img0.png", "img1.png", "img2.png", "img10.png"]
    np.testing.assert_allclose(seq.timestamps, np.arange(4) / 30.0)
    assert np.array_equal(seq[3].rgb, rgb_of(10, 32, 24))
    seq = open_sequence(resolve_sequence(root, options={"rate": 5.0}))
    np.testing.assert_allclose(seq.timestamps, np.arange(4) / 5.0)
    with pytest.raises(DataError, match="has no ground-truth poses"):
        seq.gt_trajectory()


def test_video_timestamps_and_random_access(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (64, 48))
    for k in range(12):
        writer.write(np.full((48, 64, 3), 20 * k, np.uint8))
    writer.release()
    seq = open_sequence(resolve_sequence(path), DatasetConfig(subsample=2))
    assert seq.format == "video" and len(seq) == 6
    np.testing.assert_allclose(seq.timestamps, np.arange(0, 12, 2) / 15.0)
    levels = [float(f.rgb.mean()) for f in seq]
    np.testing.assert_allclose(levels, 20 * np.arange(0, 12, 2), atol=3)
    assert abs(seq[1].rgb.mean() - 40) < 3 and abs(seq[4].rgb.mean() - 160) < 3
    copy = pickle.loads(pickle.dumps(seq))  # e.g. to an agent process: the decoder reopens
    assert abs(copy[5].rgb.mean() - 200) < 3 and abs(copy[2].rgb.mean() - 80) < 3


def test_selection_range_limit_stride_and_max_frames(tmp_path):
    root = write_rgbd_folder(tmp_path / "clip", n=12, size=(40, 30))
    spec = resolve_sequence(root)
    spec = dataclasses.replace(spec, start=2, stop=11, max_frames=8)
    seq = open_sequence(spec, DatasetConfig(subsample=3, max_frames=2))
    # range 2..10, limit 8 -> 2..9, stride 3 -> 2, 5, 8, max_frames 2 -> 2, 5
    np.testing.assert_allclose(seq.timestamps, np.array([2, 5]) / 30.0)
    assert [f.index for f in seq] == [0, 1]
    np.testing.assert_allclose(seq[1].T_wc_gt, pose(5), atol=1e-9)
    assert seq[-1].source == seq[1].source


def test_loading_is_lazy(tmp_path):
    root = write_rgbd_folder(tmp_path / "clip", n=30, size=(320, 240))
    seq = open_sequence(resolve_sequence(root))
    frame_bytes = 320 * 240 * (3 + 4)
    tracemalloc.start()
    for f in seq:
        assert f.depth.shape == (240, 320)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 8 * frame_bytes, f"iterating 30 frames peaked at {peak} bytes"
