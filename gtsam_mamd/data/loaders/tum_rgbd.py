"""TUM RGB-D layout: ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` (``timestamp ...`` lists).

Depth and ground truth are associated with each colour image by the nearest timestamp within
``MAX_DT`` (as TUM's ``associate.py``); a colour image without a match has no depth or no pose.
The intrinsics and distortion are the Freiburg calibrations chosen by ``freiburgN`` in the
folder's path (spec §10.1); depth is ``value / 5000`` metres.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gtsam_mamd.data.associate import nearest_stamp
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.io import read_timestamped_list, require_dir
from gtsam_mamd.data.loaders.options import LoaderOptions
from gtsam_mamd.data.sequence import FileSource, FrameFiles
from gtsam_mamd.data.tum import read_tum
from gtsam_mamd.errors import DataError

DEFAULT_DEPTH_SCALE = 5000.0
#: Largest colour/depth/ground-truth timestamp difference accepted, seconds.
MAX_DT = 0.02

#: The Freiburg cameras at 640x480, with OpenCV distortion (k1, k2, p1, p2, k3).
FREIBURG_CAMERAS: dict[int, Camera] = {
    1: Camera(640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    2: Camera(640, 480, 520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    3: Camera(640, 480, 535.4, 539.2, 320.1, 247.6),
}


def freiburg_camera(root: Path) -> Camera:
    """The camera named by ``freiburgN`` in the folder name (else anywhere in its path)."""
    match = re.search(r"freiburg(\d+)", root.name) or re.search(r"freiburg(\d+)", str(root.resolve()))
    if match is None or int(match.group(1)) not in FREIBURG_CAMERAS:
        raise DataError(f"{root}: cannot tell the TUM camera: the path names no freiburg1/2/3; "
                        f"give options.camera")
    return FREIBURG_CAMERAS[int(match.group(1))]


def _file_list(root: Path, name: str) -> tuple[np.ndarray, list[Path]]:
    rows = read_timestamped_list(root / name)
    if not rows:
        raise DataError(f"{root / name}: no entries")
    return np.array([float(r[0]) for r in rows]), [root / r[1] for r in rows]


def open_tum(root: Path, options: LoaderOptions) -> FileSource:
    """Read the lists, associations and camera of a TUM RGB-D sequence folder."""
    require_dir(root, "sequence folder")
    t_rgb, rgb_files = _file_list(root, "rgb.txt")
    depth_files = [None] * len(rgb_files)
    if (root / "depth.txt").is_file():
        t_depth, depth_paths = _file_list(root, "depth.txt")
        match = nearest_stamp(t_rgb, t_depth, MAX_DT)
        depth_files = [depth_paths[m] if m >= 0 else None for m in match]
    poses = [None] * len(rgb_files)
    gt_path = root / (options.gt or "groundtruth.txt")
    if options.gt is not None or gt_path.is_file():
        t_gt, T_gt = read_tum(gt_path)
        match = nearest_stamp(t_rgb, t_gt, MAX_DT)
        poses = [T_gt[m] if m >= 0 else None for m in match]
    camera = options.camera or freiburg_camera(root)
    records = [FrameFiles(float(t), f, d, T) for t, f, d, T in zip(t_rgb, rgb_files, depth_files, poses)]
    return FileSource("tum", root, camera, records, depth_scale=options.depth_scale or DEFAULT_DEPTH_SCALE)
