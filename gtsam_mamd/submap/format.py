"""The submap format (version 1): what an agent publishes and the server reads.

A submap is a directory (local or any fsspec URL, e.g. ``s3://bucket/run/agent1``)::

    manifest.json            written last; names the payload folder and every file's checksum
    keyframes.txt            keyframe poses, TUM (timestamps in seconds; Sim(3) scale kept in t)
    trajectory.txt           every tracked frame's pose, TUM
    map.ply                  keyframe points with mean confidence > 1.5, coloured
    data-<id>/keyframes.npz  kf_id, frame_index, timestamp (K,), T_wc (K, 4, 4) float64,
                             X (K, H, W, 3) float16 canonical points (camera frame), C (K, H, W) float16
                             mean confidence, N (K,) fused observations, rgb (K, H, W, 3) uint8
    data-<id>/encodings.npz  the prior's per-keyframe arrays ``enc_<name>`` (K, ...) (or, when their
                             shapes differ, concatenated along the first axis with
                             ``encoff_<name>`` (K + 1,) row offsets), and the
                             retrieval descriptors ``retrieval`` (sum T_k, d) float16 with
                             ``retrieval_offsets`` (K + 1,); or, when they are rows of an
                             encoding array (MASt3R's tokens), ``retrieval_source`` (its name)
                             and ``retrieval_rows`` (sum T_k,) int32 instead of ``retrieval``
    data-<id>/frames.npz     frame_index, timestamp, kf (F,), T_kf (F, 4, 4), status (F,) codes
    data-<id>/retrieval/     the agent's retrieval index (``retrieval.KeyframeIndex.save``)

Publishing is atomic: the payload goes to a fresh ``data-<id>/`` folder, then the manifest is
written in one step (temporary file + rename locally; a single PUT on object stores) and the
previous payload is deleted. A reader therefore sees either the old or the new submap, never a
mixture, and a killed agent leaves no manifest, hence no submap that looks complete.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Optional, Union

import numpy as np
import torch

from gtsam_mamd.data.camera import Camera
from gtsam_mamd.frontend.geometry import constrain_to_rays

FORMAT_NAME = "gtsam-mamd-submap"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"

#: Frame status codes in ``frames.npz``.
STATUS_CODES = {"tracked": 0, "keyframe": 1, "relocalised": 2, "lost": 3}
STATUS_NAMES = {v: k for k, v in STATUS_CODES.items()}

#: Confidence threshold of the exported point cloud (MASt3R-SLAM's viewer default).
PLY_CONF_THRESHOLD = 1.5


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass
class SubmapData:
    """The content of a submap, as plain arrays (no agent classes).

    Keyframe arrays are stacked over K keyframes of one image size (H, W) at the network
    resolution; frame arrays over F frames.
    """

    manifest: dict
    kf_id: np.ndarray
    frame_index: np.ndarray
    timestamp: np.ndarray
    T_wc: np.ndarray
    X: np.ndarray
    C: np.ndarray
    N: np.ndarray
    rgb: np.ndarray
    #: name -> per-keyframe arrays, indexable by keyframe row: a (K, ...) array, or a list of K
    #: arrays when their shapes differ (e.g. a variable number of keypoints).
    encodings: dict[str, Union[np.ndarray, list[np.ndarray]]]
    retrieval: list[np.ndarray]
    frames: dict[str, np.ndarray]
    edges: list[dict] = field(default_factory=list)
    retrieval_index: Optional[object] = None
    retrieval_rows: Optional[tuple[str, list[np.ndarray]]] = None

    @property
    def num_keyframes(self) -> int:
        return int(len(self.kf_id))

    @property
    def calibrated(self) -> bool:
        """The run was calibrated (the manifest's ``use_calib``, else its config's)."""
        return bool(self.manifest.get("use_calib", (self.manifest.get("config") or {}).get("use_calib", False)))

    def points(self, r: int) -> np.ndarray:
        """Keyframe row ``r``'s canonical points (H, W, 3) float64 in its camera.

        Calibrated runs give the points on their pixels' rays (z kept; the points the keyframe graph
        optimised), as MASt3R-SLAM's ``save_reconstruction`` exports them (``mast3r_slam/evaluate.py``).
        """
        X = self.X[r].astype(np.float64)
        if not self.calibrated:
            return X
        K = Camera.from_dict(self.manifest["camera"]).K
        return constrain_to_rays(torch.from_numpy(X), torch.as_tensor(K, dtype=torch.float64)).numpy()

    def keyframe_arrays(self) -> dict[str, np.ndarray]:
        return {"kf_id": self.kf_id, "frame_index": self.frame_index, "timestamp": self.timestamp,
                "T_wc": self.T_wc, "X": self.X, "C": self.C, "N": self.N, "rgb": self.rgb}

    def frame_poses(self, T_wc: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
        """Timestamps (F',) and poses (F', 4, 4) of every frame with a pose: ``T_wk T_kf``.

        Args:
            T_wc: (K, 4, 4) keyframe poses to compose with, in keyframe order (default: the
                submap's own; the server passes its fused ones).
        """
        T_wc = self.T_wc if T_wc is None else T_wc
        kf = self.frames["kf"]
        keep = kf >= 0
        row = {int(k): r for r, k in enumerate(self.kf_id)}
        poses = np.array([T_wc[row[int(k)]] @ T for k, T in zip(kf[keep], self.frames["T_kf"][keep])])
        return self.frames["timestamp"][keep], poses.reshape(-1, 4, 4)
