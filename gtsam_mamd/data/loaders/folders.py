"""Plain inputs: a folder of images, a video file, and an RGB-D folder.

- ``image_folder``: the images of a folder in natural order of their names; ``t = index / rate``
  (30 Hz unless a rate is given). Uncalibrated unless ``options.camera`` is given.
- ``video``: decoded with OpenCV; ``t = index / fps`` (or the given rate). Uncalibrated unless
  ``options.camera`` is given.
- ``rgbd_folder``: ``images/`` (colour), optional ``depth/`` (16-bit, metres = value /
  depth_scale, default 1000, i.e. millimetres), optional ``poses.txt`` (one row-major 4x4
  camera-to-world pose per line, 16 floats), ``K.txt`` (3x3). Images, depth files and pose lines
  are paired by the sorted order of the file names (the names need not start at 0); their counts
  must agree. ``t = index / rate`` (30 Hz unless given; the registry sets 10 Hz for the HoloLens
  clip). Depth not registered to colour: ``K_depth.txt`` (3x3, the depth camera's intrinsics at the
  depth images' size) and optionally ``T_colour_depth.txt`` (one row-major 4x4 rigid pose of the
  depth camera in the colour camera, 16 floats; identity when absent); each depth image is then
  reprojected into the colour camera (:mod:`gtsam_mamd.data.depth_registration`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.depth_registration import DepthToColour
from gtsam_mamd.data.io import IMAGE_SUFFIXES, list_images, read_K, read_pose_matrices, read_rgb, require_dir
from gtsam_mamd.data.loaders.options import DEFAULT_RATE, LoaderOptions
from gtsam_mamd.data.sequence import FileSource, FrameFiles, VideoSource, nominal_camera
from gtsam_mamd.errors import DataError

#: File suffixes (lower case) read as videos.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
RGBD_DEPTH_SCALE = 1000.0


def open_image_folder(root: Path, options: LoaderOptions) -> FileSource:
    """All images of ``root``, naturally sorted."""
    require_dir(root, "image folder")
    images = list_images(root)
    if not images:
        raise DataError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {root}")
    camera = options.camera
    if camera is None:
        h, w = read_rgb(images[0]).shape[:2]
        camera = nominal_camera(w, h)
    rate = options.rate or DEFAULT_RATE
    records = [FrameFiles(k / rate, img) for k, img in enumerate(images)]
    return FileSource("image_folder", root, camera, records, calibrated=options.camera is not None)


def open_video(path: Path, options: LoaderOptions) -> VideoSource:
    """A video file, decoded lazily."""
    if not path.is_file():
        raise DataError(f"video file not found: {path}")
    return VideoSource(path, camera=options.camera, rate=options.rate)


def open_rgbd_folder(root: Path, options: LoaderOptions) -> FileSource:
    """An ``images/`` + ``depth/`` + ``poses.txt`` + ``K.txt`` folder."""
    require_dir(root, "sequence folder")
    images = list_images(require_dir(root / "images", "'images' folder"))
    if not images:
        raise DataError(f"no images in {root / 'images'}")
    depths: list = [None] * len(images)
    if (root / "depth").is_dir():
        depths = list_images(root / "depth")
        if len(depths) != len(images):
            raise DataError(f"{root}: {len(images)} images in images/ but {len(depths)} in depth/")
    poses: list = [None] * len(images)
    if (root / "poses.txt").exists():
        poses = list(read_pose_matrices(root / "poses.txt"))
        if len(poses) != len(images):
            raise DataError(f"{root / 'poses.txt'}: {len(poses)} poses for {len(images)} images in "
                            f"{root / 'images'}; they must correspond one to one in sorted order")
    camera = options.camera
    if camera is None:
        if not (root / "K.txt").is_file():
            raise DataError(f"intrinsics not found: {root / 'K.txt'} (or give options.camera)")
        h, w = read_rgb(images[0]).shape[:2]
        camera = Camera.from_K(read_K(root / "K.txt"), w, h)
    rate = options.rate or DEFAULT_RATE
    records = [FrameFiles(k / rate, img, d, T) for k, (img, d, T) in enumerate(zip(images, depths, poses))]
    return FileSource("rgbd_folder", root, camera, records,
                      depth_scale=options.depth_scale or RGBD_DEPTH_SCALE, registration=depth_camera(root))


def depth_camera(root: Path) -> Optional[DepthToColour]:
    """The depth camera of ``root`` from ``K_depth.txt`` and ``T_colour_depth.txt``, or None when the
    depth is registered (no ``K_depth.txt``).

    Raises:
        DataError: naming the file, for an extrinsic without ``K_depth.txt``, more than one pose, or a
            pose that is not rigid.
    """
    K_path, T_path = root / "K_depth.txt", root / "T_colour_depth.txt"
    if not K_path.is_file():
        if T_path.exists():
            raise DataError(f"{T_path}: a depth-to-colour extrinsic needs the depth intrinsics {K_path}")
        return None
    T = np.eye(4)
    if T_path.exists():
        poses = read_pose_matrices(T_path)
        if len(poses) != 1:
            raise DataError(f"{T_path}: expected one pose (16 numbers), got {len(poses)}")
        T = poses[0]
        R = T[:3, :3]
        if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0):
            raise DataError(f"{T_path}: the depth-to-colour pose must be rigid (a rotation, no scale)")
    return DepthToColour(read_K(K_path), T)
