"""EuRoC MAV layout: ``mav0/cam0/data.csv``, ``mav0/cam0/data/*.png``, ``mav0/cam0/sensor.yaml``.

Images are grey and are returned as 3-channel RGB. Timestamps are nanoseconds in the files and
seconds here. The camera (``intrinsics`` and radial-tangential ``distortion_coefficients`` of
``sensor.yaml``) is distorted, and the sequence is marked ``always_undistort``: preprocessing
undistorts it even in uncalibrated mode, as MASt3R-SLAM does (spec §1.3).

Ground truth comes from the options' TUM file if given (nanosecond timestamps are converted),
else from ``mav0/state_groundtruth_estimate0/data.csv`` if present. That file gives the pose of
the *body* (IMU) frame; it is moved to the cam0 frame with ``T_BS`` of ``sensor.yaml``,
``T_wc = T_wb T_BS``, so that ``T_wc_gt`` is a camera pose like every other dataset's. Each image
takes the nearest ground-truth sample within ``MAX_DT``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from factors.sim3 import from_tum
from gtsam_mamd.data.associate import nearest_stamp
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.io import read_timestamped_list, require_dir
from gtsam_mamd.data.loaders.options import LoaderOptions
from gtsam_mamd.data.sequence import FileSource, FrameFiles
from gtsam_mamd.data.tum import read_tum
from gtsam_mamd.errors import DataError

#: Largest image/ground-truth timestamp difference accepted, seconds (ground truth is at 200 Hz).
MAX_DT = 0.01


def _ns_to_s(value: str) -> float:
    return int(value) / 1e9


def read_sensor_yaml(path: Path) -> tuple[Camera, np.ndarray]:
    """The camera and the (4, 4) sensor-to-body extrinsic ``T_BS`` of an EuRoC ``sensor.yaml``."""
    if not path.is_file():
        raise DataError(f"camera calibration not found: {path}")
    text = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("%YAML"))
    try:
        data = yaml.safe_load(text)
        w, h = (int(v) for v in data["resolution"])
        fx, fy, cx, cy = (float(v) for v in data["intrinsics"])
        dist = tuple(float(v) for v in data.get("distortion_coefficients", ()))
        T_BS = np.array(data["T_BS"]["data"], dtype=np.float64).reshape(4, 4) if "T_BS" in data else np.eye(4)
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: not an EuRoC sensor.yaml with resolution, intrinsics and "
                        f"distortion_coefficients ({exc})") from None
    return Camera(w, h, fx, fy, cx, cy, dist), T_BS


def read_state_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """EuRoC ``state_groundtruth_estimate0/data.csv``: timestamps (N,) s and body poses (N, 4, 4)."""
    rows = read_timestamped_list(path, min_columns=8, sep=",")
    try:
        vals = np.array([[float(v) for v in r[1:8]] for r in rows], dtype=np.float64)
    except ValueError:
        raise DataError(f"{path}: expected 'timestamp, px, py, pz, qw, qx, qy, qz, ...' rows") from None
    poses = [from_tum(v[:3], np.array([v[4], v[5], v[6], v[3]]) / np.linalg.norm(v[3:7])) for v in vals]
    return np.array([_ns_to_s(r[0]) for r in rows]), np.array(poses).reshape(-1, 4, 4)


def open_euroc(root: Path, options: LoaderOptions) -> FileSource:
    """Read the image list, calibration and ground truth of an EuRoC sequence folder."""
    require_dir(root, "sequence folder")
    cam_dir = require_dir(root / "mav0" / "cam0", "'mav0/cam0' folder")
    rows = read_timestamped_list(cam_dir / "data.csv", sep=",")
    if not rows:
        raise DataError(f"{cam_dir / 'data.csv'}: no entries")
    t_img = np.array([_ns_to_s(r[0]) for r in rows])
    files = [cam_dir / "data" / r[1] for r in rows]
    camera, T_BS = read_sensor_yaml(cam_dir / "sensor.yaml")
    state_gt = root / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    if options.gt is not None:
        t_gt, T_gt = read_tum(root / options.gt)
        if t_gt.size and t_gt.max() > 1e12:
            t_gt = t_gt / 1e9
    elif state_gt.is_file():
        t_gt, T_wb = read_state_groundtruth(state_gt)
        T_gt = T_wb @ T_BS
    else:
        t_gt, T_gt = np.zeros(0), np.zeros((0, 4, 4))
    match = nearest_stamp(t_img, t_gt, MAX_DT)
    poses = [T_gt[m] if m >= 0 else None for m in match]
    records = [FrameFiles(float(t), f, None, T) for t, f, T in zip(t_img, files, poses)]
    return FileSource("euroc", root, options.camera or camera, records, grey=True, always_undistort=True)
