"""The points an export writes: each keyframe's confident canonical pointmap pixels, on a grid,
in the scene's frame, on the rays of the exported camera; and the ``ply`` export (the whole map
and one file per agent)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional, Union

import cv2
import numpy as np

from factors import sim3
from gtsam_mamd.data.ply import ply_bytes
from gtsam_mamd.export.scene import AgentScene, Scene, sequence_images
from gtsam_mamd.submap.store import Store

MAP_PLY = "map.ply"


@dataclass
class KeyframePoints:
    """The exported points of one keyframe.

    Attributes:
        row: the keyframe's row in its agent's arrays.
        uv: (M, 2) int64 pixel (column, row) of each point in the keyframe image.
        xyz: (M, 3) float64 points in the scene's frame.
        rgb: (M, 3) uint8 colours.
    """

    row: int
    uv: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray


def keyframe_points(agent: AgentScene, conf: float, stride: int = 1) -> list[KeyframePoints]:
    """Per keyframe, the pixels on a ``stride`` grid with confidence ``> conf`` and a finite point
    in front of the camera: the pointmap's z-depth back-projected through the agent's camera
    (so that every point projects exactly onto its pixel), moved into the scene's frame by the
    keyframe's Sim(3)."""
    data = agent.data
    H, W = data.X.shape[1:3]
    v, u = np.mgrid[0:H:stride, 0:W:stride]
    out = []
    for r in range(data.num_keyframes):
        X = data.X[r, ::stride, ::stride].astype(np.float64)
        keep = (data.C[r, ::stride, ::stride].astype(np.float32) > conf) & np.isfinite(X).all(-1) & (X[..., 2] > 0)
        z = X[..., 2][keep]
        cam = agent.camera
        rays = np.stack([(u[keep] - cam.cx) / cam.fx, (v[keep] - cam.cy) / cam.fy, np.ones_like(z)], axis=1)
        out.append(KeyframePoints(r, np.stack([u[keep], v[keep]], axis=1).astype(np.int64),
                                  sim3.act(agent.T_wc[r], z[:, None] * rays), data.rgb[r, ::stride, ::stride][keep]))
    return out


def png_bytes(image: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB image or an (H, W) uint8/uint16 one."""
    img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"cannot encode a PNG of shape {image.shape}")
    return buf.tobytes()


def write_keyframe_images(store: Store, scene: Scene, folder: str = "images") -> list[str]:
    """Each keyframe's colour image at ``<folder>/<agent>/<frame>.png``; returns the paths written."""
    files = []
    for a in scene.agents:
        for r, index in enumerate(a.data.frame_index):
            rel = f"{folder}/{a.image_name(index)}"
            store.write_bytes(rel, png_bytes(a.data.rgb[r]))
            files.append(rel)
    return files


@dataclass
class View:
    """A registered image: an agent's keyframe (with its points) or, with ``--frames``, any frame.

    Attributes:
        agent: its agent.
        frame_index: the frame's index in the agent's sequence.
        T_wc: (4, 4) camera-to-world Sim(3) in the scene's frame.
        points: a keyframe's exported points, None for another frame.
    """

    agent: AgentScene
    frame_index: int
    T_wc: np.ndarray
    points: Optional[KeyframePoints]

    @property
    def name(self) -> str:
        return self.agent.image_name(self.frame_index)


def views(scene: Scene, conf: float, stride: int, frames: bool = False) -> list[View]:
    """The registered images of every agent: its keyframes, or every frame with a pose (``frames``)."""
    out = []
    for a in scene.agents:
        pts = {int(a.data.frame_index[p.row]): p for p in keyframe_points(a, conf, stride)}
        if frames:
            indices, _, poses = a.frame_poses()
            out += [View(a, int(i), T, pts.get(int(i))) for i, T in zip(indices, poses)]
        else:
            out += [View(a, i, a.T_wc[p.row], p) for i, p in pts.items()]
    return out


def write_view_images(store: Store, scene: Scene, views_: list[View],
                      data_root: Optional[Union[str, os.PathLike]] = None) -> list[str]:
    """The image of every view at ``images/<agent>/<frame>.png``: keyframes from the submap, other
    frames from the agent's sequence (re-opened under ``data_root``); returns the paths written."""
    files = write_keyframe_images(store, scene)
    for a in scene.agents:
        wanted = {v.frame_index for v in views_ if v.agent is a and v.points is None}
        if not wanted:
            continue
        for index, rgb in sequence_images(a, wanted, data_root):
            store.write_bytes(f"images/{a.image_name(index)}", png_bytes(rgb))
            files.append(f"images/{a.image_name(index)}")
    return files


def agent_cloud(agent: AgentScene, conf: float, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """All exported points of an agent: (M, 3) float64 in the scene's frame and (M, 3) uint8 colours."""
    pts = keyframe_points(agent, conf, stride)
    return (np.concatenate([np.zeros((0, 3))] + [p.xyz for p in pts]),
            np.concatenate([np.zeros((0, 3), np.uint8)] + [p.rgb for p in pts]))


def scene_ply(scene: Scene, conf: float, stride: int) -> bytes:
    """PLY bytes of every agent's exported points, with the agent's index as property ``agent``."""
    clouds = [agent_cloud(a, conf, stride) for a in scene.agents]
    who = [np.full(len(xyz), k, np.uint8) for k, (xyz, _) in enumerate(clouds)]
    return ply_bytes(np.concatenate([c[0] for c in clouds]), np.concatenate([c[1] for c in clouds]),
                     {"agent": np.concatenate(who)})


def export_ply(scene: Scene, store: Store, conf: float, stride: int) -> list[str]:
    """``map.ply`` (all agents, property ``agent`` = the agent's index in the scene) and
    ``<agent>.ply`` per agent."""
    store.write_bytes(MAP_PLY, scene_ply(scene, conf, stride))
    files = [MAP_PLY]
    for a in scene.agents:
        store.write_bytes(f"{a.name}.ply", ply_bytes(*agent_cloud(a, conf, stride)))
        files.append(f"{a.name}.ply")
    return files
