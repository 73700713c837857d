"""The ``colmap`` export: a COLMAP workspace that COLMAP, pycolmap, nerfstudio and the Gaussian
splatting trainers read.

Layout::

    images/<agent>/<frame>.png         the registered images (keyframes, the network resolution)
    sparse/0/cameras.bin|txt           one PINHOLE camera per agent
    sparse/0/images.bin|txt            one registered image per keyframe, world-to-camera pose
    sparse/0/points3D.bin|txt          the confident canonical pointmap points (on a stride grid),
                                       each observed at its pixel in its keyframe

COLMAP's conventions: the centre of the top-left pixel is (0.5, 0.5) (ours is (0, 0), so
``cx`` and each 2D point gain 0.5); ``images`` hold the rigid world-to-camera rotation as a
quaternion ``qw qx qy qz`` and the translation; a point's ``error`` is its reprojection error
in pixels. A Sim(3) keyframe's scale only moves its points (projection does not depend on it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from factors import sim3
from gtsam_mamd.export.points import KeyframePoints, keyframe_points, write_keyframe_images
from gtsam_mamd.export.scene import AgentScene, Scene
from gtsam_mamd.submap.store import Store

SPARSE = "sparse/0"
#: COLMAP's id of the PINHOLE camera model (fx, fy, cx, cy).
PINHOLE = 1


@dataclass
class _Image:
    image_id: int
    camera_id: int
    name: str
    q_wxyz: np.ndarray
    t: np.ndarray
    points: KeyframePoints
    first_point_id: int


def world_to_camera(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP's pose of a camera-to-world Sim(3): quaternion ``[qw, qx, qy, qz]`` (4,) and
    translation (3,) of the rigid world-to-camera transform (the scale is dropped)."""
    R, t, _ = sim3.decompose(np.asarray(T_wc, dtype=np.float64))
    t_cw, q_xyzw = sim3.to_tum(sim3.inverse(sim3.make(R, t)))
    return np.roll(q_xyzw, 1), t_cw


def reprojection_error(agent: AgentScene, row: int, pts: KeyframePoints) -> np.ndarray:
    """(M,) pixels between each point's pixel and its projection into its keyframe."""
    R, t, _ = sim3.decompose(agent.T_wc[row])
    p = (pts.xyz - t) @ R  # R^T (p - t), rows
    cam = agent.camera
    uv = np.stack([cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy], axis=1)
    return np.linalg.norm(uv - pts.uv, axis=1)


def _images(scene: Scene, conf: float, stride: int) -> list[tuple[AgentScene, _Image]]:
    out, next_point = [], 1
    for cam_id, a in enumerate(scene.agents, 1):
        for pts in keyframe_points(a, conf, stride):
            q, t = world_to_camera(a.T_wc[pts.row])
            img = _Image(len(out) + 1, cam_id, f"{a.image_name(a.data.frame_index[pts.row])}", q, t, pts, next_point)
            out.append((a, img))
            next_point += len(pts.xyz)
    return out


def _camera_params(agent: AgentScene) -> list[float]:
    c = agent.camera
    return [c.fx, c.fy, c.cx + 0.5, c.cy + 0.5]


def _binary(scene: Scene, images: list[tuple[AgentScene, _Image]]) -> dict[str, bytes]:
    cams = [np.array([len(scene.agents)], "<u8").tobytes()]
    for cam_id, a in enumerate(scene.agents, 1):
        cams += [np.array([cam_id, PINHOLE], "<i4").tobytes(), np.array([a.camera.width, a.camera.height], "<u8").tobytes(),
                 np.array(_camera_params(a), "<f8").tobytes()]
    imgs = [np.array([len(images)], "<u8").tobytes()]
    pts_dtype = np.dtype([("id", "<u8"), ("xyz", "<f8", 3), ("rgb", "u1", 3), ("error", "<f8"), ("track", "<u8"),
                          ("image_id", "<i4"), ("point2d", "<i4")])
    point_rows = []
    for a, img in images:
        n = len(img.points.xyz)
        obs = np.zeros(n, dtype=[("xy", "<f8", 2), ("id", "<i8")])
        obs["xy"] = img.points.uv + 0.5
        obs["id"] = np.arange(img.first_point_id, img.first_point_id + n)
        imgs += [np.array([img.image_id], "<i4").tobytes(), np.concatenate([img.q_wxyz, img.t]).astype("<f8").tobytes(),
                 np.array([img.camera_id], "<i4").tobytes(), img.name.encode() + b"\0",
                 np.array([n], "<u8").tobytes(), obs.tobytes()]
        rows = np.zeros(n, dtype=pts_dtype)
        rows["id"] = obs["id"]
        rows["xyz"], rows["rgb"] = img.points.xyz, img.points.rgb
        rows["error"] = reprojection_error(a, img.points.row, img.points)
        rows["track"], rows["image_id"], rows["point2d"] = 1, img.image_id, np.arange(n)
        point_rows.append(rows)
    points = np.concatenate(point_rows) if point_rows else np.zeros(0, pts_dtype)
    return {"cameras.bin": b"".join(cams), "images.bin": b"".join(imgs),
            "points3D.bin": np.array([len(points)], "<u8").tobytes() + points.tobytes()}


def _text(scene: Scene, images: list[tuple[AgentScene, _Image]]) -> dict[str, bytes]:
    cams = ["# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"]
    for cam_id, a in enumerate(scene.agents, 1):
        cams.append(f"{cam_id} PINHOLE {a.camera.width} {a.camera.height} "
                    + " ".join(f"{v:.10g}" for v in _camera_params(a)))
    imgs = ["# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", "# POINTS2D[] as (X, Y, POINT3D_ID)"]
    pts = ["# POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    for a, img in images:
        imgs.append(f"{img.image_id} " + " ".join(f"{v:.12g}" for v in (*img.q_wxyz, *img.t))
                    + f" {img.camera_id} {img.name}")
        ids = range(img.first_point_id, img.first_point_id + len(img.points.xyz))
        imgs.append(" ".join(f"{u + 0.5:.1f} {v + 0.5:.1f} {i}" for (u, v), i in zip(img.points.uv, ids)))
        err = reprojection_error(a, img.points.row, img.points)
        for k, (i, p, c, e) in enumerate(zip(ids, img.points.xyz, img.points.rgb, err)):
            pts.append(f"{i} {p[0]:.9g} {p[1]:.9g} {p[2]:.9g} {c[0]} {c[1]} {c[2]} {e:.6g} {img.image_id} {k}")
    return {name: ("\n".join(lines) + "\n").encode() for name, lines in
            (("cameras.txt", cams), ("images.txt", imgs), ("points3D.txt", pts))}


def export_colmap(scene: Scene, store: Store, conf: float, stride: int, text: bool = False) -> list[str]:
    """Write the layout of the module docstring (binary, or text with ``text``); returns the paths."""
    files = write_keyframe_images(store, scene)
    images = _images(scene, conf, stride)
    for name, blob in (_text if text else _binary)(scene, images).items():
        store.write_bytes(f"{SPARSE}/{name}", blob)
        files.append(f"{SPARSE}/{name}")
    return files
