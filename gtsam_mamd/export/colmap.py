"""The ``colmap`` export: a COLMAP workspace that COLMAP, pycolmap, nerfstudio and the Gaussian
splatting trainers read.

Layout::

    images/<agent>/<frame>.png         the registered images (keyframes, or every frame with a pose
                                       with ``--frames``; the network resolution)
    sparse/0/cameras.bin|txt           one PINHOLE camera per agent
    sparse/0/images.bin|txt            one registered image per keyframe (or frame), world-to-camera
    sparse/0/points3D.bin|txt          the confident canonical pointmap points (on a stride grid),
                                       each observed at its pixel in its keyframe

COLMAP's conventions: the centre of the top-left pixel is (0.5, 0.5) (ours is (0, 0), so
``cx`` and each 2D point gain 0.5); ``images`` hold the rigid world-to-camera rotation as a
quaternion ``qw qx qy qz`` and the translation; a point's ``error`` is its reprojection error
in pixels. A Sim(3) keyframe's scale only moves its points (projection does not depend on it).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np

from factors import sim3
from gtsam_mamd.export.points import View, views, write_view_images
from gtsam_mamd.export.scene import AgentScene, Scene
from gtsam_mamd.submap.store import Store

SPARSE = "sparse/0"
#: COLMAP's id of the PINHOLE camera model (fx, fy, cx, cy).
PINHOLE = 1


@dataclass
class _Image:
    image_id: int
    camera_id: int
    view: View
    q_wxyz: np.ndarray
    t: np.ndarray
    first_point_id: int

    @property
    def uv(self) -> np.ndarray:
        return np.zeros((0, 2), np.int64) if self.view.points is None else self.view.points.uv

    @property
    def n(self) -> int:
        return len(self.uv)


def world_to_camera(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP's pose of a camera-to-world Sim(3): quaternion ``[qw, qx, qy, qz]`` (4,) and
    translation (3,) of the rigid world-to-camera transform (the scale is dropped)."""
    R, t, _ = sim3.decompose(np.asarray(T_wc, dtype=np.float64))
    t_cw, q_xyzw = sim3.to_tum(sim3.inverse(sim3.make(R, t)))
    return np.roll(q_xyzw, 1), t_cw


def reprojection_error(view: View) -> np.ndarray:
    """(M,) pixels between each of a keyframe's points' pixel and its projection into the keyframe."""
    R, t, _ = sim3.decompose(view.T_wc)
    p = (view.points.xyz - t) @ R  # R^T (p - t), rows
    cam = view.agent.camera
    uv = np.stack([cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy], axis=1)
    return np.linalg.norm(uv - view.points.uv, axis=1)


def _images(scene: Scene, views_: list[View]) -> list[_Image]:
    out, next_point = [], 1
    cam_ids = {id(a): k for k, a in enumerate(scene.agents, 1)}
    for v in views_:
        q, t = world_to_camera(v.T_wc)
        out.append(_Image(len(out) + 1, cam_ids[id(v.agent)], v, q, t, next_point))
        next_point += out[-1].n
    return out


def _camera_params(agent: AgentScene) -> list[float]:
    c = agent.camera
    return [c.fx, c.fy, c.cx + 0.5, c.cy + 0.5]


def _binary(scene: Scene, images: list[_Image]) -> dict[str, bytes]:
    cams = [np.array([len(scene.agents)], "<u8").tobytes()]
    for cam_id, a in enumerate(scene.agents, 1):
        cams += [np.array([cam_id, PINHOLE], "<i4").tobytes(), np.array([a.camera.width, a.camera.height], "<u8").tobytes(),
                 np.array(_camera_params(a), "<f8").tobytes()]
    imgs = [np.array([len(images)], "<u8").tobytes()]
    pts_dtype = np.dtype([("id", "<u8"), ("xyz", "<f8", 3), ("rgb", "u1", 3), ("error", "<f8"), ("track", "<u8"),
                          ("image_id", "<i4"), ("point2d", "<i4")])
    point_rows = [np.zeros(0, pts_dtype)]
    for img in images:
        obs = np.zeros(img.n, dtype=[("xy", "<f8", 2), ("id", "<i8")])
        obs["xy"] = img.uv + 0.5
        obs["id"] = np.arange(img.first_point_id, img.first_point_id + img.n)
        imgs += [np.array([img.image_id], "<i4").tobytes(), np.concatenate([img.q_wxyz, img.t]).astype("<f8").tobytes(),
                 np.array([img.camera_id], "<i4").tobytes(), img.view.name.encode() + b"\0",
                 np.array([img.n], "<u8").tobytes(), obs.tobytes()]
        if img.view.points is None:
            continue
        rows = np.zeros(img.n, dtype=pts_dtype)
        rows["id"] = obs["id"]
        rows["xyz"], rows["rgb"] = img.view.points.xyz, img.view.points.rgb
        rows["error"] = reprojection_error(img.view)
        rows["track"], rows["image_id"], rows["point2d"] = 1, img.image_id, np.arange(img.n)
        point_rows.append(rows)
    points = np.concatenate(point_rows)
    return {"cameras.bin": b"".join(cams), "images.bin": b"".join(imgs),
            "points3D.bin": np.array([len(points)], "<u8").tobytes() + points.tobytes()}


def _text(scene: Scene, images: list[_Image]) -> dict[str, bytes]:
    cams = ["# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"]
    for cam_id, a in enumerate(scene.agents, 1):
        cams.append(f"{cam_id} PINHOLE {a.camera.width} {a.camera.height} "
                    + " ".join(f"{v:.10g}" for v in _camera_params(a)))
    imgs = ["# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", "# POINTS2D[] as (X, Y, POINT3D_ID)"]
    pts = ["# POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    for img in images:
        imgs.append(f"{img.image_id} " + " ".join(f"{v:.12g}" for v in (*img.q_wxyz, *img.t))
                    + f" {img.camera_id} {img.view.name}")
        ids = range(img.first_point_id, img.first_point_id + img.n)
        imgs.append(" ".join(f"{u + 0.5:.1f} {v + 0.5:.1f} {i}" for (u, v), i in zip(img.uv, ids)))
        if img.view.points is None:
            continue
        err = reprojection_error(img.view)
        for k, (i, p, c, e) in enumerate(zip(ids, img.view.points.xyz, img.view.points.rgb, err)):
            pts.append(f"{i} {p[0]:.9g} {p[1]:.9g} {p[2]:.9g} {c[0]} {c[1]} {c[2]} {e:.6g} {img.image_id} {k}")
    return {name: ("\n".join(lines) + "\n").encode() for name, lines in
            (("cameras.txt", cams), ("images.txt", imgs), ("points3D.txt", pts))}


def export_colmap(scene: Scene, store: Store, conf: float, stride: int, text: bool = False, frames: bool = False,
                  data_root: Optional[Union[str, os.PathLike]] = None) -> list[str]:
    """Write the layout of the module docstring (binary, or text with ``text``; every posed frame
    registered with ``frames``, its image from the sequence under ``data_root``); returns the paths."""
    views_ = views(scene, conf, stride, frames)
    files = write_view_images(store, scene, views_, data_root)
    for name, blob in (_text if text else _binary)(scene, _images(scene, views_)).items():
        store.write_bytes(f"{SPARSE}/{name}", blob)
        files.append(f"{SPARSE}/{name}")
    return files
