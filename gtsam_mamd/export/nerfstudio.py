"""The ``nerfstudio`` export: ``transforms.json`` in nerfstudio's convention, for ``ns-train``
(``splatfacto``, ``nerfacto``) with the default ``nerfstudio-data`` parser.

Layout::

    transforms.json                  cameras and frames (below), ``ply_file_path``, metadata
    images/<agent>/<frame>.png       keyframe colour (or every posed frame's with ``--frames``)
    depth/<agent>/<frame>.png        uint16 z-depth in millimetres (the parser's default
                                     ``depth_unit_scale_factor`` 1e-3), 0 = none; keyframes only
    points.ply                       the confident points, splatfacto's initial Gaussians

nerfstudio's conventions: ``transform_matrix`` is the rigid camera-to-world pose with OpenGL
camera axes (x right, y up, z backwards), i.e. ours times ``diag(1, -1, -1, 1)``; the intrinsics
``fl_x fl_y cx cy`` have the top-left pixel's centre at (0.5, 0.5); each frame carries its own
(agents may have different cameras).
"""

from __future__ import annotations

import json
import os
from typing import Optional, Union

import numpy as np

from factors import sim3
from gtsam_mamd.export.depth import DEPTH_UNIT, encode_units, keyframe_depth
from gtsam_mamd.export.points import png_bytes, scene_ply, views, write_view_images
from gtsam_mamd.export.scene import Scene
from gtsam_mamd.submap.store import Store

TRANSFORMS_JSON = "transforms.json"
POINTS_PLY = "points.ply"
#: OpenCV camera axes (x right, y down, z forward) to OpenGL ones (x right, y up, z backwards).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def transform_matrix(T_wc: np.ndarray) -> np.ndarray:
    """nerfstudio's (4, 4) ``transform_matrix`` of a camera-to-world Sim(3) (the scale is dropped)."""
    R, t, _ = sim3.decompose(np.asarray(T_wc, dtype=np.float64))
    return sim3.make(R, t) @ CV_TO_GL


def export_nerfstudio(scene: Scene, store: Store, conf: float, stride: int, frames: bool = False,
                      data_root: Optional[Union[str, os.PathLike]] = None) -> list[str]:
    """Write the layout of the module docstring; returns the paths written.

    With ``frames`` every posed frame is a training image (taken from the agent's sequence under
    ``data_root``) and no frame has a depth file, since nerfstudio takes depth for all frames or none.
    """
    views_ = views(scene, conf, stride, frames)
    files = write_view_images(store, scene, views_, data_root)
    out = []
    for v in views_:
        cam = v.agent.camera
        frame = {"file_path": f"images/{v.name}", "transform_matrix": transform_matrix(v.T_wc).tolist(),
                 "fl_x": cam.fx, "fl_y": cam.fy, "cx": cam.cx + 0.5, "cy": cam.cy + 0.5,
                 "w": cam.width, "h": cam.height, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
                 "agent": v.agent.name, "frame_index": v.frame_index}
        if not frames:
            depth, _ = encode_units(keyframe_depth(v.agent, v.points.row, conf), DEPTH_UNIT)
            store.write_bytes(f"depth/{v.name}", png_bytes(depth))
            files.append(f"depth/{v.name}")
            frame["depth_file_path"] = f"depth/{v.name}"
        out.append(frame)
    store.write_bytes(POINTS_PLY, scene_ply(scene, conf, stride))
    doc = {"camera_model": "OPENCV", "frames": out, "ply_file_path": POINTS_PLY, "gtsam_mamd": scene.metadata()}
    store.write_bytes(TRANSFORMS_JSON, json.dumps(doc, indent=2).encode())
    return files + [POINTS_PLY, TRANSFORMS_JSON]
