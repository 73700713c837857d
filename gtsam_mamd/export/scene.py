"""A run (one submap, or a fused folder) as the scene an export writes: per agent its camera,
keyframes (pose, canonical pointmap, confidence, colour) and every frame's pose, in one frame.

Poses are camera-to-world Sim(3), ``p_w = s R p_c + t`` (a keyframe's scale ``s`` applies to its
pointmap); cameras are pinhole with pixel (u, v) = (column, row) and the centre of the top-left
pixel at (0, 0) (:class:`gtsam_mamd.data.camera.Camera`). The writers convert to each tool's
conventions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Optional, Union

import numpy as np

from factors import sim3
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.preprocess import network_frames
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.errors import DataError
from gtsam_mamd.eval.ground_truth import ground_truths
from gtsam_mamd.eval.run_metrics import keyframe_alignment
from gtsam_mamd.server.format import KEYFRAME_SCALES, TRANSFORMS, Run, open_run
from gtsam_mamd.submap.format import Manifest, SubmapData
from gtsam_mamd.submap.reader import read_submap
from gtsam_mamd.submap.store import Store

@dataclass(eq=False)
class AgentScene:
    """One agent's part of the scene.

    Attributes:
        name: the agent's name.
        camera: pinhole camera of the keyframe images (the network resolution), no distortion.
        camera_source: ``"calibration"`` (calibrated run) or ``"fitted to the pointmaps"``.
        ray_deviation: the pointmaps' rays against the camera (:func:`ray_deviation`); the
            exported points and depth lie on the camera's rays, at the pointmaps' depth.
        data: the agent's submap (keyframe arrays: ``X`` (K, H, W, 3) canonical points in the
            camera frame, ``C`` (K, H, W) confidence, ``rgb`` (K, H, W, 3) uint8).
        T_wc: (K, 4, 4) keyframe poses in the scene's frame.
        metric: the agent's units are metres (its poses were solved with the scale fixed, as with
            a metric prior, or the scene is aligned to the ground truth).
    """

    name: str
    camera: Camera
    camera_source: str
    ray_deviation: dict[str, float]
    data: SubmapData
    T_wc: np.ndarray
    metric: bool

    def frame_poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every frame with a pose: frame indices (F,), timestamps (F,) seconds, poses (F, 4, 4)."""
        ts, poses = self.data.frame_poses(self.T_wc)
        return self.data.frames["frame_index"][self.data.frames["kf"] >= 0], ts, poses

    def image_name(self, frame_index: int) -> str:
        """The relative file name of a frame's image (``<agent>/<index>.png``)."""
        return f"{self.name}/{int(frame_index):06d}.png"


@dataclass
class Scene:
    """What an export writes.

    Attributes:
        source: the run's URL.
        layout: ``"submap"`` or ``"fused"``.
        agents: the agents in one frame (a fused run's reference component).
        others: agents of further components (own frames): only trajectory exports include them.
        left_out: agent or submap -> why it is not in the export.
        T_align: (4, 4) Sim(3) applied to everything (the evaluation's alignment onto the ground
            truth), or None.
    """

    source: str
    layout: str
    agents: list[AgentScene]
    others: list[AgentScene] = field(default_factory=list)
    left_out: dict[str, str] = field(default_factory=dict)
    T_align: Optional[np.ndarray] = None

    @property
    def scale_ambiguous(self) -> bool:
        """Whether the units are arbitrary (uncalibrated monocular, not aligned to metric GT)."""
        return not all(a.metric for a in self.agents + self.others)

    def metadata(self) -> dict:
        """The ``gtsam_mamd`` block every export carries: source, units, alignment, cameras."""
        ambiguous = self.scale_ambiguous
        units = ("arbitrary: monocular without metric depth, the scale is unobservable (set by the "
                 "reference agent's first keyframe), so distances are not metres" if ambiguous else "metres")
        return {"source": self.source, "layout": self.layout, "scale_ambiguous": ambiguous, "units": units,
                "aligned_to_gt": None if self.T_align is None else
                {"T": self.T_align.tolist(), "scale": float(sim3.scale(self.T_align)),
                 "how": "the evaluation's joint Sim(3) of the keyframes onto the ground truth"},
                "agents": {a.name: {"metric": a.metric, "camera": a.camera.to_dict(),
                                    "camera_source": a.camera_source,
                                    "ray_deviation": a.ray_deviation, "keyframes": a.data.num_keyframes,
                                    "in_scene": a in self.agents} for a in self.agents + self.others},
                "left_out": dict(self.left_out),
                "points": "each keyframe's confident pointmap depth, back-projected through its agent's camera "
                          "(on the camera's rays: ray_deviation says how far the pointmap's own rays are)",
                "convention": "camera-to-world Sim(3) p_w = s R p_c + t; the gtsam-mamd camera has the "
                              "top-left pixel's centre at (0, 0)"}


def _confident(X: np.ndarray, C: np.ndarray, conf: float) -> np.ndarray:
    """(K, H, W) pixels with ``C > conf`` and a finite point in front of the camera."""
    return (C.astype(np.float32) > conf) & np.isfinite(X).all(-1) & (X[..., 2] > 0)


def _ratios(X: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, ...]:
    """Pixel columns, rows and the points' x / z, y / z at the ``keep`` pixels, float64 (n,) each."""
    K, H, W, _ = X.shape
    v, u = np.broadcast_to(np.mgrid[0:H, 0:W][:, None], (2, K, H, W))
    P = X[keep].astype(np.float64)
    return u[keep].astype(np.float64), v[keep].astype(np.float64), P[:, 0] / P[:, 2], P[:, 1] / P[:, 2]


def fit_camera(X: np.ndarray, C: np.ndarray, conf: float) -> Camera:
    """The pinhole camera that best explains canonical pointmaps: per axis the least-squares
    ``u = fx x / z + cx`` (and ``v = fy y / z + cy``) over the confident pixels.

    Args:
        X: (K, H, W, 3) points in the camera frame.
        C: (K, H, W) confidence.
        conf: pixels with ``C > conf`` (and ``z > 0``) are used.

    Raises:
        DataError: fewer than 10 usable pixels.
    """
    keep = _confident(X, C, conf)
    if keep.sum() < 10:
        raise DataError(f"cannot fit a camera: only {int(keep.sum())} confident pixels")
    u, v, a, b = _ratios(X, keep)
    params = []
    for pix, ratio in ((u, a), (v, b)):
        A = np.stack([ratio, np.ones_like(ratio)], axis=1)
        params.append(np.linalg.solve(A.T @ A, A.T @ pix))
    (fx, cx), (fy, cy) = params
    return Camera(X.shape[2], X.shape[1], float(fx), float(fy), float(cx), float(cy))


def ray_deviation(camera: Camera, X: np.ndarray, C: np.ndarray, conf: float) -> dict[str, float]:
    """How far the pointmaps' rays are from the camera's: median and 90th percentile, in pixels,
    of the distance between each confident pixel and its point's projection."""
    keep = _confident(X, C, conf)
    if not keep.any():
        return {"median_px": 0.0, "p90_px": 0.0}
    u, v, a, b = _ratios(X, keep)
    d = np.hypot(camera.fx * a + camera.cx - u, camera.fy * b + camera.cy - v)
    return {"median_px": round(float(np.median(d)), 4), "p90_px": round(float(np.percentile(d, 90)), 4)}


def _camera(data: SubmapData, conf: float) -> tuple[Camera, str]:
    m: Manifest = data.manifest
    H, W = data.X.shape[1:3]
    if m.use_calib and m.camera is not None and (m.camera.width, m.camera.height) == (W, H) and not m.camera.distorted:
        return m.camera, "calibration"
    return fit_camera(data.X, data.C, conf), "fitted to the pointmaps"


def _agent(name: str, data: SubmapData, T_wc: np.ndarray, conf: float) -> AgentScene:
    cam, how = _camera(data, conf)
    return AgentScene(name, cam, how, ray_deviation(cam, data.X, data.C, conf), data, T_wc, data.manifest.fix_scale)


def _fused_keyframes(store: Store, run: Run, name: str, data: SubmapData, scales: dict) -> np.ndarray:
    """(K, 4, 4) fused Sim(3) keyframe poses of ``name``: the TUM rotation and position with the
    keyframes' scales of ``transforms.json``."""
    traj = run.agents[name].keyframes
    s = scales.get(name)
    if s is None or len(s) != data.num_keyframes or len(traj.timestamps) != data.num_keyframes:
        raise DataError(f"{store.url}: agent {name}: the fused keyframes do not match its submap "
                        f"({len(traj.timestamps)} poses, {data.num_keyframes} keyframes); re-run the fusion")
    if not np.allclose(traj.timestamps, data.timestamp, atol=1e-5):
        raise DataError(f"{store.url}: agent {name}: fused keyframe timestamps differ from its submap's")
    T = traj.poses.copy()
    T[:, :3, :3] *= np.asarray(s, dtype=np.float64)[:, None, None]
    return T


def sequence_images(agent: AgentScene, indices: Iterable[int],
                    data_root: Optional[Union[str, Path]] = None) -> Iterator[tuple[int, np.ndarray]]:
    """(frame index, (H, W, 3) uint8 image) of the given frames, from the agent's sequence re-opened
    from its manifest and preprocessed as the agent did (the keyframe images' resolution).

    Raises:
        DataError: the sequence cannot be opened, or lacks one of the frames.
    """
    m: Manifest = agent.data.manifest
    seq = m.sequence
    key = None if seq is None else (seq.name if seq.registered else seq.path)
    if not key:
        raise DataError(f"agent {agent.name}: its manifest names no sequence to take the frames' images from")
    sequence = open_sequence(resolve_sequence(key, data_root=data_root, fmt=seq.format), m.config.dataset)
    wanted = set(int(i) for i in indices)
    for frame, _ in network_frames(sequence, m.config):
        if frame.index in wanted:
            wanted.discard(frame.index)
            yield frame.index, frame.rgb
        if not wanted:
            return
    raise DataError(f"agent {agent.name}: sequence '{key}' has no frames {sorted(wanted)[:5]}")


def load_scene(url: Union[str, Path], conf: float, align_to_gt: bool = False,
               data_root: Optional[Union[str, Path]] = None) -> Scene:
    """Read a run for export.

    Args:
        url: a submap or a fused folder (path or fsspec URL).
        conf: confidence threshold of the pixels a fitted camera uses.
        align_to_gt: apply the evaluation's Sim(3) onto the ground truth (sequences re-opened
            from the manifests under ``data_root``).

    Raises:
        DataError: a run of neither layout, a fused run whose submaps cannot be read, or (with
            ``align_to_gt``) an agent without ground truth.
    """
    run = open_run(url)
    store = Store(url)
    agents: list[AgentScene] = []
    others: list[AgentScene] = []
    left_out = dict(run.skipped)
    if run.layout == "submap":
        data = read_submap(url)
        agents.append(_agent(next(iter(run.agents)), data, data.T_wc, conf))
    else:
        scales = {}
        if store.exists(TRANSFORMS):
            doc = json.loads(store.read_bytes(TRANSFORMS))
            scales = {n: a.get(KEYFRAME_SCALES) for n, a in (doc.get("agents") or {}).items()}
        reference = set(((run.report or {}).get("components") or [list(run.agents)])[0])
        for name, entry in _report_urls(run).items():
            if name not in run.agents:
                continue
            if entry is None:
                raise DataError(f"{store.url}: agent {name}: the report names no readable submap")
            data = read_submap(entry)
            a = _agent(name, data, _fused_keyframes(store, run, name, data, scales), conf)
            (agents if name in reference else others).append(a)
        if not agents:
            raise DataError(f"{store.url}: a fused folder whose report.json names none of its agents' submaps")
        for a in others:
            left_out[a.name] = "in its own frame (another component of the fusion): trajectories only"
    scene = Scene(store.url, run.layout, agents, others, left_out)
    if align_to_gt:
        gts = ground_truths(run, data_root)
        T = keyframe_alignment(run, gts, [a.name for a in agents])
        for a in agents:
            a.T_wc = T @ a.T_wc
            a.metric = True
        scene.T_align = T
    return scene


def _report_urls(run: Run) -> dict[str, Optional[str]]:
    """Agent name -> its submap's URL, from the fused report."""
    out = {}
    for a in (run.report or {}).get("agents") or []:
        if isinstance(a, dict) and "name" in a:
            out[str(a["name"])] = a.get("url") if isinstance(a.get("url"), str) else None
    return out
