"""ReplicaMultiagent layout (also AriaMultiagent and our synthetic scenes).

One agent's folder (``Apart-0/apart_0_part1``, ``room0/agent_0``...) holds::

    results/frame000000.jpg ...   RGB
    results/depth000000.png ...   uint16 depth, metres = value / 6553.5
    traj.txt                      one row-major 4x4 camera-to-world pose (16 floats) per frame
    camera.json                   optional: {"width", "height", "fx", "fy", "cx", "cy", "dist",
                                             "depth_scale", "rate"}

Colour and depth files are paired by sorted order. A ``traj.txt`` with more poses than images
is truncated with a warning (the CP-SLAM data has extra poses); fewer poses is an error.
Timestamps are ``index / rate`` with rate from ``camera.json``, the options or 30 Hz.
Without ``camera.json`` the camera is the options' preset, else the Replica (1200x680) or Aria
(512x512) camera chosen by the image size.
"""

from __future__ import annotations

import json
from pathlib import Path

from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.io import camera_from_mapping, list_images, read_pose_matrices, read_rgb, require_dir
from gtsam_mamd.data.loaders.options import CAMERA_PRESETS, DEFAULT_RATE, LoaderOptions
from gtsam_mamd.data.sequence import FileSource, FrameFiles, warn
from gtsam_mamd.errors import DataError

DEFAULT_DEPTH_SCALE = 6553.5


def _read_camera_json(path: Path) -> tuple[Camera, dict]:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object")
    return camera_from_mapping(data, str(path)), data


def _meta_number(meta: dict, key: str, default: float, path: Path) -> float:
    value = meta.get(key)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise DataError(f"{path}: '{key}' must be a positive number, got {value!r}")
    return float(value)


def _camera(root: Path, first_image: Path, options: LoaderOptions) -> tuple[Camera, dict]:
    """The camera and the camera.json fields, by precedence options > camera.json > preset."""
    meta: dict = {}
    cam_json = root / "camera.json"
    camera = None
    if cam_json.is_file():
        camera, meta = _read_camera_json(cam_json)
    if options.camera is not None:
        return options.camera, meta
    if camera is not None:
        return camera, meta
    if options.preset is not None:
        return CAMERA_PRESETS[options.preset], meta
    h, w = read_rgb(first_image).shape[:2]
    for preset in CAMERA_PRESETS.values():
        if preset.size == (w, h):
            return preset, meta
    raise DataError(f"{root}: no camera.json and the image size {w}x{h} matches no known dataset "
                    f"camera ({', '.join(f'{k} {c.width}x{c.height}' for k, c in CAMERA_PRESETS.items())}); "
                    f"add a camera.json or give options.camera")


def open_replica(root: Path, options: LoaderOptions) -> FileSource:
    """Read the file lists, poses and camera of one ReplicaMultiagent-style agent folder."""
    require_dir(root, "sequence folder")
    results = require_dir(root / "results", "'results' folder")
    images = list_images(results, "frame*")
    if not images:
        raise DataError(f"no frame*.jpg images in {results}")
    depths = list_images(results, "depth*")
    if depths and len(depths) != len(images):
        raise DataError(f"{results}: {len(images)} frame images but {len(depths)} depth images")
    camera, meta = _camera(root, images[0], options)
    poses = read_pose_matrices(root / "traj.txt")
    if len(poses) < len(images):
        raise DataError(f"{root / 'traj.txt'}: {len(poses)} poses for {len(images)} images")
    if len(poses) > len(images):
        warn(f"{root / 'traj.txt'}: {len(poses)} poses for {len(images)} images; using the first {len(images)}")
    cam_json = root / "camera.json"
    rate = options.rate or _meta_number(meta, "rate", DEFAULT_RATE, cam_json)
    depth_scale = options.depth_scale or _meta_number(meta, "depth_scale", DEFAULT_DEPTH_SCALE, cam_json)
    records = [FrameFiles(k / rate, img, depths[k] if depths else None, poses[k])
               for k, img in enumerate(images)]
    return FileSource("replica_multiagent", root, camera, records, depth_scale=depth_scale)
