"""The ``depth`` export: per keyframe a z-depth and a confidence PNG aligned with its image.

Layout::

    images/<agent>/<frame>.png       keyframe colour (the network resolution)
    depth/<agent>/<frame>.png        uint16 z-depth, DEPTH_UNIT metres (1 mm) per unit, 0 = none
    confidence/<agent>/<frame>.png   uint16 confidence, CONF_UNIT per unit
    depth.json                       per image: files, camera, camera-to-world pose, units

Depth is in the scene's units: the keyframe's Sim(3) scale times the pointmap's z, so that
back-projecting it with the camera and the rigid pose gives the exported points; metres when the
run is metric, else the agent's arbitrary scale (``scale_ambiguous`` in the metadata).
"""

from __future__ import annotations

import json

import numpy as np

from factors import sim3
from gtsam_mamd.export.points import png_bytes, write_keyframe_images
from gtsam_mamd.export.scene import AgentScene, Scene
from gtsam_mamd.submap.store import Store

#: Metres (scene units) per depth PNG unit, and confidence per confidence PNG unit.
DEPTH_UNIT = 0.001
CONF_UNIT = 0.01
DEPTH_JSON = "depth.json"


def keyframe_depth(agent: AgentScene, row: int, conf: float) -> np.ndarray:
    """(H, W) float64 z-depth of a keyframe in the scene's units, 0 where ``C <= conf`` or invalid."""
    X = agent.data.X[row].astype(np.float64)
    z = float(sim3.scale(agent.T_wc[row])) * X[..., 2]
    valid = (agent.data.C[row].astype(np.float32) > conf) & np.isfinite(X).all(-1) & (z > 0)
    return np.where(valid, z, 0.0)


def encode_units(values: np.ndarray, unit: float) -> tuple[np.ndarray, int]:
    """uint16 ``round(values / unit)``; values beyond the range become 0. Returns the image and
    how many values overflowed."""
    q = np.rint(np.nan_to_num(values, nan=0.0) / unit)
    over = q > 65535
    return np.where(over, 0, np.clip(q, 0, 65535)).astype(np.uint16), int(over.sum())


def export_depth(scene: Scene, store: Store, conf: float) -> list[str]:
    """Write the layout of the module docstring; returns the paths written."""
    files = write_keyframe_images(store, scene)
    entries, overflow = [], 0
    for a in scene.agents:
        for r, index in enumerate(a.data.frame_index):
            depth, n_over = encode_units(keyframe_depth(a, r, conf), DEPTH_UNIT)
            confidence, _ = encode_units(np.minimum(a.data.C[r].astype(np.float64), 65535 * CONF_UNIT), CONF_UNIT)
            name = a.image_name(index)
            store.write_bytes(f"depth/{name}", png_bytes(depth))
            store.write_bytes(f"confidence/{name}", png_bytes(confidence))
            files += [f"depth/{name}", f"confidence/{name}"]
            overflow += n_over
            R, t, s = sim3.decompose(a.T_wc[r])
            entries.append({"agent": a.name, "frame_index": int(index), "timestamp": float(a.data.timestamp[r]),
                            "image": f"images/{name}", "depth": f"depth/{name}", "confidence": f"confidence/{name}",
                            "camera": a.camera.to_dict(), "T_wc": sim3.make(R, t).tolist(), "sim3_scale": float(s)})
    doc = {"depth_unit": DEPTH_UNIT, "confidence_unit": CONF_UNIT, "confidence_threshold": conf,
           "depth": "z along the optical axis in the scene's units (metres unless scale_ambiguous); 0 = no "
                    "value (confidence at or below the threshold, or beyond 65.535)",
           "pose": "T_wc: rigid camera-to-world, OpenCV camera axes (x right, y down, z forward)",
           "overflowed_pixels": overflow, "images": entries, "gtsam_mamd": scene.metadata()}
    store.write_bytes(DEPTH_JSON, json.dumps(doc, indent=2).encode())
    return files + [DEPTH_JSON]
