"""Preprocessing to the network resolution against MASt3R's rules (MASt3R-SLAM's ``resize_img`` and
``Intrinsics``)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from tests.data.data_layouts import write_euroc

from gtsam_mamd.config import Config, DatasetConfig, load_config
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.data.loaders.tum_rgbd import FREIBURG_CAMERAS
from gtsam_mamd.data.preprocess import (network_frames, plan_transform, preprocess, resize_image,
                                        to_network_tensor, to_uint8, undistortion)
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.errors import ConfigError, DataError

# (input W, H) -> (resized W, H), (network W, H) at 512, from the specs' worked sizes.
WORKED = {
    (640, 480): ((512, 384), (512, 384)),
    (752, 480): ((512, 327), (512, 320)),
    (1200, 680): ((512, 290), (512, 288)),
    (512, 512): ((512, 512), (512, 384)),
    (1920, 1080): ((512, 288), (512, 288)),
    (300, 200): ((512, 341), (512, 336)),
    (480, 640): ((384, 512), (384, 512)),
}


def textured(w, h, seed=0):
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, size=(h // 8 + 1, w // 8 + 1, 3), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def frame_of(w, h, camera=None, depth=None):
    camera = camera or Camera(w, h, 0.9 * w, 0.9 * w, w / 2 - 0.3, h / 2 + 0.7)
    return Frame(index=0, timestamp=1.5, rgb=textured(w, h), camera=camera, depth=depth,
                 T_wc_gt=np.eye(4), source="x.png")


@pytest.mark.parametrize("size", sorted(WORKED))
def test_worked_sizes(size):
    tf = plan_transform(*size, img_size=512)
    assert (tf.resized_size, tf.network_size) == WORKED[size]
    w, h = tf.network_size
    assert w % 16 == 0 and h % 16 == 0


@pytest.mark.parametrize("img_size", [512, 160])
def test_square_ok_keeps_square_images_square(img_size):
    tf = plan_transform(512, 512, img_size=img_size, square_ok=True)
    assert tf.network_size == (img_size, img_size) and tf.half_crop == (0.0, 0.0)
    assert plan_transform(640, 480, square_ok=True).network_size == (512, 384)  # only square images change
    out, _ = preprocess(frame_of(512, 512), DatasetConfig(img_size=img_size), square_ok=True)
    assert out.rgb.shape == (img_size, img_size, 3)


def test_stretch_resizes_replica_to_the_papers_square():
    """``dataset.resize: stretch``: 1200x680 to 512x512 as the paper, projections kept; ``crop`` stays the default."""
    f = frame_of(1200, 680, depth=np.full((680, 1200), 2.0, np.float32))
    out, tf = preprocess(f, load_config(overrides=["dataset.resize=stretch"]).dataset)
    assert tf.resized_size == tf.network_size == (512, 512) and out.rgb.shape == (512, 512, 3)
    assert out.depth.shape == (512, 512)
    X = np.array([[0.3, -0.2, 2.0], [-0.5, 0.4, 3.0]])
    project = lambda K, P: (P @ K.T)[:, :2] / P[:, 2:]  # noqa: E731
    np.testing.assert_allclose(tf.to_original(project(out.camera.K, X)), project(f.camera.K, X), atol=1e-9)
    np.testing.assert_allclose([out.camera.fx / f.camera.fx, out.camera.fy / f.camera.fy], [512 / 1200, 512 / 680])
    assert preprocess(f)[1].network_size == (512, 288) and DatasetConfig().resize == "crop"
    assert plan_transform(512, 512, stretch=True).network_size == (512, 512)
    with pytest.raises(ConfigError, match="dataset.resize"):
        load_config(overrides=["dataset.resize=squash"])
    with pytest.raises(ConfigError, match="dataset.resize"):
        preprocess(f, DatasetConfig(resize="squash"))


@pytest.mark.parametrize("size,expected", [((640, 480), (160, 112)), ((752, 480), (160, 96)),
                                           ((1200, 680), (160, 80)), ((512, 512), (160, 120))])
def test_small_image_size(size, expected):
    out, tf = preprocess(frame_of(*size), DatasetConfig(img_size=160))
    assert tf.network_size == expected and out.rgb.shape == (expected[1], expected[0], 3)
    assert out.camera.size == expected


@pytest.mark.parametrize("size", [(640, 480), (752, 480), (1200, 680), (512, 512)])
def test_intrinsics_rule_and_pixel_mapping(size):
    f = frame_of(*size)
    out, tf = preprocess(f)
    (W1, H1), (W, H), (Wn, Hn) = size, tf.resized_size, tf.network_size
    sw, sh, hw, hh = W1 / W, H1 / H, (W - Wn) / 2, (H - Hn) / 2
    c = f.camera
    np.testing.assert_allclose([out.camera.fx, out.camera.fy, out.camera.cx, out.camera.cy],
                               [c.fx / sw, c.fy / sh, c.cx / sw - hw, c.cy / sh - hh], rtol=1e-12)
    # Projecting with K_frame then mapping back equals projecting with the original K.
    X = np.array([[0.3, -0.2, 2.0], [-1.0, 0.5, 3.0], [0.0, 0.0, 1.0]])
    uv_orig = (X @ c.K.T)[:, :2] / X[:, 2:]
    uv_net = (X @ out.camera.K.T)[:, :2] / X[:, 2:]
    np.testing.assert_allclose(tf.to_original(uv_net), uv_orig, atol=1e-9)
    np.testing.assert_allclose(tf.to_network(uv_orig), uv_net, atol=1e-9)
    assert out.timestamp == 1.5 and out.source == "x.png" and np.array_equal(out.T_wc_gt, np.eye(4))


def test_euroc_crop_uses_half_pixel_offset_of_mast3r():
    tf = plan_transform(752, 480)
    assert tf.crop_box[1] == 3 and tf.half_crop == (0.0, 3.5)


def test_filter_lanczos_when_shrinking_bicubic_when_enlarging():
    for (w, h), expect, other in [((640, 480), Image.Resampling.LANCZOS, Image.Resampling.BICUBIC),
                                  ((300, 200), Image.Resampling.BICUBIC, Image.Resampling.LANCZOS)]:
        img = textured(w, h, seed=1)
        out, tf = resize_image(img)
        ref = np.asarray(Image.fromarray(img).resize(tf.resized_size, expect).crop(tf.crop_box))
        alt = np.asarray(Image.fromarray(img).resize(tf.resized_size, other).crop(tf.crop_box))
        assert np.array_equal(out, ref) and not np.array_equal(out, alt)


def test_uint8_truncation_and_normalisation():
    img = np.array([[[0.0, 0.5, 0.999], [1.0, 0.2, 0.004]]], dtype=np.float32)
    assert to_uint8(img).tolist() == [[[0, 127, 254], [255, 51, 1]]]
    out, _ = preprocess(frame_of(640, 480), DatasetConfig(img_size=160))
    x = to_network_tensor(out)
    assert x.shape == (3, 112, 160) and x.dtype == torch.float32
    assert x.min() >= -1 and x.max() <= 1
    np.testing.assert_allclose(x.permute(1, 2, 0).numpy(), out.rgb / 127.5 - 1.0, atol=1e-6)


def test_depth_is_nearest_and_geometrically_consistent():
    w, h = 640, 480
    cam = Camera(w, h, 500.0, 510.0, 319.0, 241.0)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    depth = (1.0 + 0.002 * u + 0.001 * v).astype(np.float32)
    depth[(u // 7 + v // 5) % 3 == 0] = 0.0  # invalid stripes
    out, tf = preprocess(frame_of(w, h, cam, depth), DatasetConfig(img_size=160))
    # 640x480 -> 160x112: scale 4, half crop 4 rows; network pixels land on original pixels.
    assert tf.scale == (4.0, 4.0) and tf.half_crop == (0.0, 4.0)
    assert np.isin(out.depth, depth).all()
    X_net = out.camera.backproject(out.depth)
    X_orig = cam.backproject(depth)[4 * (np.arange(112) + 4)][:, 4 * np.arange(160)]
    np.testing.assert_allclose(X_net, X_orig, rtol=1e-5, atol=1e-6)


def test_calibrated_mode_undistorts_with_optimal_matrix():
    cam = FREIBURG_CAMERAS[1]
    f = frame_of(640, 480, cam, depth=np.full((480, 640), 2.0, np.float32))
    out, tf = preprocess(f, undistort=True)
    K_opt, _ = cv2.getOptimalNewCameraMatrix(cam.K, np.array(cam.dist), (640, 480), 0, (640, 480),
                                             centerPrincipalPoint=True)
    und, mapx, mapy = undistortion(cam, True)
    np.testing.assert_allclose(und.K, K_opt)
    assert und.dist == () and out.camera.dist == ()
    np.testing.assert_allclose(out.camera.fx, K_opt[0, 0] / 1.25)
    np.testing.assert_allclose(out.camera.cx, K_opt[0, 2] / 1.25)
    ref, _ = resize_image(cv2.remap(f.rgb, mapx, mapy, cv2.INTER_LINEAR))
    assert np.array_equal(out.rgb, ref)
    assert set(np.unique(out.depth)) <= {0.0, 2.0}
    # Uncalibrated mode leaves the image alone and keeps the distortion model.
    raw, _ = preprocess(f)
    assert raw.camera.dist == cam.dist and np.array_equal(raw.rgb, resize_image(f.rgb)[0])
    # Even without distortion, calibrated mode recentres the principal point (as MASt3R-SLAM).
    fr3, _ = preprocess(frame_of(640, 480, FREIBURG_CAMERAS[3]), undistort=True)
    np.testing.assert_allclose(fr3.camera.cx, 319.5 / 1.25)
    keep, _ = preprocess(frame_of(640, 480, FREIBURG_CAMERAS[3]),
                         DatasetConfig(center_principle_point=False), undistort=True)
    assert abs(keep.camera.cx - 319.5 / 1.25) > 0.1


def test_bad_image_size_is_a_config_error():
    with pytest.raises(ConfigError, match="img_size"):
        plan_transform(640, 480, img_size=8)


def test_network_frames_undistort_euroc_always_and_need_calibration(tmp_path):
    seq = open_sequence(resolve_sequence(write_euroc(tmp_path / "MH_01_easy", n=2, gt=False)))
    cfg = Config(dataset=DatasetConfig(img_size=160))
    frames = list(network_frames(seq, cfg))
    und, _, _ = undistortion(seq.camera, True)
    for out, tf in frames:
        assert tf.network_size == (160, 96) and out.camera.dist == ()
        np.testing.assert_allclose(out.camera.fx, und.fx / tf.scale[0])
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), textured(64, 48))
    plain = open_sequence(resolve_sequence(folder))
    out, tf = next(network_frames(plain, cfg))  # uncalibrated: the nominal camera, rescaled
    assert tf.network_size == (160, 112) and out.camera.fx == pytest.approx(64 / tf.scale[0])
    with pytest.raises(DataError, match="calibrated mode .* needs intrinsics"):
        network_frames(plain, Config(use_calib=True))
