"""The ``tum`` and ``kitti`` exports: every posed frame of every agent, in the scene's frame
(the global frame of a fused run; agents of further components in their own).

- ``<agent>.txt`` (TUM): ``timestamp tx ty tz qx qy qz qw``, seconds; the Sim(3) scale stays in
  the translation and leaves the rotation, as MASt3R-SLAM writes trajectories.
- ``<agent>.kitti`` (KITTI): the rigid camera-to-world 3x4 ``[R | t]`` row-major, 12 values a
  line, and ``<agent>.times`` with the timestamps (KITTI poses carry none).
"""

from __future__ import annotations

import numpy as np

from factors import sim3
from gtsam_mamd.data.tum import format_tum
from gtsam_mamd.export.scene import Scene
from gtsam_mamd.submap.store import Store


def format_kitti(poses: np.ndarray) -> str:
    """KITTI text of (F, 4, 4) camera-to-world poses (rotation re-orthonormalised, scale dropped)."""
    lines = []
    for T in poses:
        t, q = sim3.to_tum(T)
        rigid = sim3.from_tum(t, q)
        lines.append(" ".join(f"{v:.9e}" for v in rigid[:3, :4].reshape(-1)))
    return "\n".join(lines) + ("\n" if lines else "")


def export_trajectories(scene: Scene, store: Store, fmt: str) -> list[str]:
    """``fmt`` ``"tum"`` or ``"kitti"``: one file (two for KITTI) per agent; returns the paths."""
    files = []
    for a in scene.agents + scene.others:
        _, ts, poses = a.frame_poses()
        if fmt == "tum":
            store.write_bytes(f"{a.name}.txt", format_tum(ts, poses).encode())
            files.append(f"{a.name}.txt")
        else:
            store.write_bytes(f"{a.name}.kitti", format_kitti(poses).encode())
            store.write_bytes(f"{a.name}.times", "".join(f"{t:.6f}\n" for t in ts).encode())
            files += [f"{a.name}.kitti", f"{a.name}.times"]
    return files
