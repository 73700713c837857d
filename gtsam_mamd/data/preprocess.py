"""Frames to the network resolution, exactly as MASt3R / MASt3R-SLAM prepare them (``mast3r_slam/mast3r_utils.py``
``resize_img`` and ``dataloader.py``'s ``Intrinsics``; docs/fidelity.md).

1. Optionally undistort (calibrated mode, or EuRoC always): ``K_opt`` from
   ``cv2.getOptimalNewCameraMatrix(K, dist, (W, H), alpha=0, centerPrincipalPoint=...)`` and a
   bilinear ``cv2.remap`` of the uint8 image. This is done even for a camera without distortion,
   as MASt3R-SLAM does, so the principal point moves to the image centre when asked to.
2. ``uint8`` by truncation (``uint8(img * 255)`` for float input).
3. Resize so that the long side is ``img_size`` (PIL LANCZOS when shrinking, BICUBIC otherwise;
   the short side is ``round(short * img_size / long)``, Python rounding).
4. Centre-crop each side to a multiple of 16 around ``(W // 2, H // 2)``; a square image is
   cropped to 4:3 (512x512 gives 512x384), as MASt3R-SLAM's ``resize_img`` does, unless square
   input is allowed (``square_ok``: the network takes 512x512; the Aria default, as the paper runs it).
   ``dataset.resize: stretch`` replaces steps 3-4 by a resize straight to ``img_size`` x ``img_size``,
   the aspect ratio not kept (the paper's 1200x680 to 512x512 for ReplicaMultiagent).
5. Normalise to [-1, 1] (:func:`to_network_tensor`).

Intrinsics follow MASt3R-SLAM with no half-pixel correction: ``fx' = fx / scale_w`` and
``cx' = cx / scale_w - half_crop_w`` with ``scale_w = W_orig / W_resized`` and
``half_crop_w = (W_resized - W_net) / 2`` (likewise for y). :class:`PreprocessTransform` maps
pixels with the same rule, ``u_orig = (u_net + half_crop_w) * scale_w``, so that projecting a
point with ``K_frame`` and mapping it back equals projecting it with the original ``K``. This
rule is MASt3R's and is not the exact pixel-centre correspondence of the resampled image: it
differs from it by ``(scale - 1) / 2`` original pixels, plus half a network pixel where the crop
removes an odd number of rows or columns (EuRoC: 327 rows cropped to 320, the crop starts at row
3 while ``half_crop_h`` is 3.5).

Depth is resampled to the network grid with the transform's rule and nearest-neighbour lookup
(after a nearest-neighbour undistortion), so invalid (0) pixels are never blended with valid
ones and back-projecting the network depth with ``K_frame`` reproduces the original geometry.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Iterator, Optional, get_args

import cv2
import numpy as np
import torch
from PIL import Image

from gtsam_mamd.config import Config, DatasetConfig, Resize
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.data.sequence import FrameSequence
from gtsam_mamd.errors import ConfigError, DataError


@dataclass(frozen=True)
class PreprocessTransform:
    """The resize and crop from an original image to the network image.

    Attributes:
        original_size: (W, H) of the input (after undistortion, which keeps the size).
        resized_size: (W, H) after the resize.
        crop_box: (x0, y0, x1, y1) of the crop in resized pixels, x1 and y1 exclusive.
    """

    original_size: tuple[int, int]
    resized_size: tuple[int, int]
    crop_box: tuple[int, int, int, int]

    @property
    def network_size(self) -> tuple[int, int]:
        """(W, H) of the network image."""
        x0, y0, x1, y1 = self.crop_box
        return (x1 - x0, y1 - y0)

    @property
    def scale(self) -> tuple[float, float]:
        """MASt3R's ``(scale_w, scale_h) = original / resized``."""
        return (self.original_size[0] / self.resized_size[0], self.original_size[1] / self.resized_size[1])

    @property
    def half_crop(self) -> tuple[float, float]:
        """MASt3R's ``(half_crop_w, half_crop_h) = (resized - network) / 2``, possibly x.5."""
        return ((self.resized_size[0] - self.network_size[0]) / 2.0,
                (self.resized_size[1] - self.network_size[1]) / 2.0)

    def to_original(self, uv: np.ndarray) -> np.ndarray:
        """Network pixels (..., 2) as (u, v) to original pixels, by MASt3R's intrinsics rule."""
        uv = np.asarray(uv, dtype=np.float64)
        return (uv + np.array(self.half_crop)) * np.array(self.scale)

    def to_network(self, uv: np.ndarray) -> np.ndarray:
        """Original pixels (..., 2) as (u, v) to network pixels; the inverse of :meth:`to_original`."""
        uv = np.asarray(uv, dtype=np.float64)
        return uv / np.array(self.scale) - np.array(self.half_crop)

    def camera(self, camera: Camera) -> Camera:
        """``K_frame``: the camera at the network resolution (distortion coefficients are kept)."""
        (sw, sh), (hw, hh) = self.scale, self.half_crop
        w, h = self.network_size
        return camera.with_size(w, h, camera.fx / sw, camera.fy / sh, camera.cx / sw - hw, camera.cy / sh - hh)


def plan_transform(width: int, height: int, img_size: int = 512, square_ok: bool = False,
                   stretch: bool = False) -> PreprocessTransform:
    """The resize and crop MASt3R applies to a ``width`` x ``height`` image (no pixels needed).

    Examples (img_size 512): 640x480 -> 512x384; 752x480 -> 512x327 -> 512x320;
    1200x680 -> 512x290 -> 512x288; 512x512 -> 512x384, or 512x512 with ``square_ok``.
    With ``stretch`` (``dataset.resize: stretch``) every image is resized to ``img_size`` x ``img_size``
    whatever its aspect ratio (1200x680 -> 512x512), then cropped to multiples of 16.
    """
    if not isinstance(img_size, int) or img_size < 16:
        raise ConfigError(f"dataset.img_size must be an integer >= 16, got {img_size!r}")
    S = max(width, height)
    W, H = (img_size, img_size) if stretch else (int(round(x * img_size / S)) for x in (width, height))
    cx, cy = W // 2, H // 2
    halfw, halfh = ((2 * cx) // 16) * 8, ((2 * cy) // 16) * 8
    if W == H and not (square_ok or stretch):
        halfh = 3 * halfw // 4
    return PreprocessTransform((int(width), int(height)), (W, H), (cx - halfw, cy - halfh, cx + halfw, cy + halfh))


def to_uint8(img: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 as MASt3R makes it: uint8 passes through, floats in [0, 1] are ``uint8(img * 255)``
    (truncated, not rounded)."""
    if img.dtype == np.uint8:
        return img
    return np.clip(np.asarray(img, dtype=np.float32) * np.float32(255.0), 0.0, 255.0).astype(np.uint8)


def resize_image(rgb: np.ndarray, img_size: int = 512, square_ok: bool = False,
                 stretch: bool = False) -> tuple[np.ndarray, PreprocessTransform]:
    """MASt3R's resize and centre crop of an (H, W, 3) image (or the square resize with ``stretch``, see
    :func:`plan_transform`); returns the uint8 crop and the transform."""
    img = to_uint8(rgb)
    tf = plan_transform(img.shape[1], img.shape[0], img_size, square_ok, stretch)
    pil = Image.fromarray(img)
    resample = Image.Resampling.LANCZOS if max(pil.size) > img_size else Image.Resampling.BICUBIC
    pil = pil.resize(tf.resized_size, resample).crop(tf.crop_box)
    return np.array(pil), tf


def resample_depth(depth: np.ndarray, tf: PreprocessTransform) -> np.ndarray:
    """An original-resolution (H, W) depth map on the network grid, nearest neighbour by ``tf``'s rule."""
    w, h = tf.network_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = np.moveaxis(tf.to_original(np.stack([u, v], axis=-1)), -1, 0)
    H, W = depth.shape
    xi = np.clip(np.floor(x + 0.5).astype(np.int64), 0, W - 1)
    yi = np.clip(np.floor(y + 0.5).astype(np.int64), 0, H - 1)
    return np.ascontiguousarray(depth[yi, xi], dtype=np.float32)


@functools.lru_cache(maxsize=16)
def undistortion(camera: Camera, center_principle_point: bool = True) -> tuple[Camera, np.ndarray, np.ndarray]:
    """The undistorted camera ``K_opt`` (alpha = 0) and the (H, W) float32 remap tables (MASt3R-SLAM's
    ``Intrinsics.from_calib``)."""
    size = camera.size
    dist = np.array(camera.dist if camera.dist else (0.0, 0.0, 0.0, 0.0), dtype=np.float64)
    K_opt, _ = cv2.getOptimalNewCameraMatrix(camera.K, dist, size, 0, size,
                                             centerPrincipalPoint=bool(center_principle_point))
    mapx, mapy = cv2.initUndistortRectifyMap(camera.K, dist, None, K_opt, size, cv2.CV_32FC1)
    return camera.undistorted(K_opt), mapx, mapy


def preprocess(frame: Frame, cfg: Optional[DatasetConfig] = None, undistort: bool = False,
               square_ok: bool = False) -> tuple[Frame, PreprocessTransform]:
    """A frame at the network resolution.

    Args:
        frame: an original-resolution frame.
        cfg: ``img_size``, ``center_principle_point`` and ``resize`` (defaults: 512, True, ``crop``).
        undistort: undistort first; MASt3R-SLAM does so in calibrated mode (``use_calib``) and,
            always, for a sequence marked ``always_undistort`` (EuRoC).
        square_ok: keep a square image square instead of cropping it to 4:3.

    Returns:
        the network frame (``rgb`` the cropped uint8 image, ``depth`` resampled, ``camera`` =
        ``K_frame``, other fields unchanged) and the transform from the (undistorted) original
        pixels to the network pixels.
    """
    cfg = cfg or DatasetConfig()
    rgb, depth, camera = to_uint8(frame.rgb), frame.depth, frame.camera
    if undistort:
        camera, mapx, mapy = undistortion(frame.camera, cfg.center_principle_point)
        rgb = cv2.remap(rgb, mapx, mapy, cv2.INTER_LINEAR)
        if depth is not None:
            depth = cv2.remap(depth.astype(np.float32), mapx, mapy, cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    if cfg.resize not in get_args(Resize):
        raise ConfigError(f"dataset.resize must be one of {', '.join(get_args(Resize))}, got {cfg.resize!r}")
    out_rgb, tf = resize_image(rgb, cfg.img_size, square_ok, stretch=cfg.resize == "stretch")
    out_depth = None if depth is None else resample_depth(depth, tf)
    return replace(frame, rgb=out_rgb, depth=out_depth, camera=tf.camera(camera), encoding=None), tf


def network_frames(sequence: FrameSequence, cfg: Config) -> Iterator[tuple[Frame, PreprocessTransform]]:
    """A sequence's frames preprocessed as MASt3R-SLAM does under run configuration ``cfg``.

    Undistorts in calibrated mode (``cfg.use_calib``) and always for ``always_undistort``
    sequences (EuRoC). Square images stay square when ``cfg.dataset.square_ok`` says so, or, when
    that is None, for sequences whose loader marks them ``square`` (Aria).

    Raises:
        DataError: at once, in calibrated mode, for a sequence without a real calibration.
    """
    if cfg.use_calib and not sequence.calibrated:
        raise DataError(f"calibrated mode (use_calib) needs intrinsics, but sequence '{sequence.name}' "
                        f"({sequence.path}) has none; give options.camera or run uncalibrated")
    undistort = cfg.use_calib or sequence.always_undistort
    square_ok = sequence.square if cfg.dataset.square_ok is None else cfg.dataset.square_ok

    def frames() -> Iterator[tuple[Frame, PreprocessTransform]]:
        for frame in sequence:
            yield preprocess(frame, cfg.dataset, undistort, square_ok)

    return frames()


def to_network_tensor(frame: Frame, device: Optional[torch.device | str] = None) -> torch.Tensor:
    """The network input of a preprocessed frame: (3, H, W) float32 ``(rgb / 255 - 0.5) / 0.5`` in [-1, 1]."""
    x = torch.tensor(np.ascontiguousarray(frame.rgb), device=device).permute(2, 0, 1)
    return x.to(torch.float32).div(255.0).sub(0.5).div(0.5)
