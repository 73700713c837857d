"""TUM trajectory files: ``timestamp tx ty tz qx qy qz qw`` per line, timestamps in seconds."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence, Union

import numpy as np

from factors.sim3 import from_tum, to_tum
from gtsam_mamd.errors import DataError


def format_tum(timestamps: Sequence[float], poses: Sequence[np.ndarray]) -> str:
    """TUM text of camera-to-world poses (see :func:`write_tum`)."""
    if len(timestamps) != len(poses):
        raise ValueError(f"{len(timestamps)} timestamps for {len(poses)} poses")
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for ts, T in zip(timestamps, poses):
        t, q = to_tum(T)
        lines.append(f"{float(ts):.6f} " + " ".join(f"{v:.9f}" for v in (*t, *q)))
    return "\n".join(lines) + "\n"


def write_tum(path: Union[str, Path], timestamps: Sequence[float], poses: Sequence[np.ndarray]) -> None:
    """Write camera-to-world poses as a TUM file, atomically (temporary file, then rename).

    Args:
        timestamps: (N,) seconds.
        poses: N (4, 4) Sim(3) camera-to-world poses; the scale stays in the translation and is
            dropped from the rotation, as MASt3R-SLAM writes them.
    """
    path = Path(path)
    text = format_tum(timestamps, poses)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def read_tum(path: Union[str, Path]) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file.

    Returns:
        timestamps (N,) float64 seconds and rigid camera-to-world poses (N, 4, 4) float64.

    Raises:
        DataError: naming the file and line of a malformed entry.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"trajectory file not found: {path}")
    stamps, poses = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise DataError(f"{path}:{lineno}: expected 8 values 'timestamp tx ty tz qx qy qz qw', got {len(parts)}")
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise DataError(f"{path}:{lineno}: not a number in '{line}'") from None
        q = np.array(vals[4:8])
        if not np.all(np.isfinite(vals)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
            raise DataError(f"{path}:{lineno}: non-finite value or non-unit quaternion")
        stamps.append(vals[0])
        poses.append(from_tum(np.array(vals[1:4]), q / np.linalg.norm(q)))
    return np.array(stamps, dtype=np.float64), np.array(poses, dtype=np.float64).reshape(-1, 4, 4)


@dataclass(frozen=True)
class Trajectory:
    """A trajectory: stamps (N,) in seconds and camera-to-world poses (N, 4, 4).

    ``name`` (usually the file path) is used in error messages.
    """

    timestamps: np.ndarray
    poses: np.ndarray
    name: str = "trajectory"

    @classmethod
    def read(cls, path: Union[str, Path]) -> "Trajectory":
        """Read a TUM file; raises :class:`DataError` naming the file when it is bad or empty."""
        stamps, poses = read_tum(path)
        if len(stamps) == 0:
            raise DataError(f"{path}: the trajectory file holds no poses")
        return cls(stamps, poses, str(path))

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) camera centres in the world frame, metres (or the estimate's own unit)."""
        return np.asarray(self.poses, dtype=np.float64)[:, :3, 3]
