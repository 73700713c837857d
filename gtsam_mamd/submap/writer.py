"""Publish a submap atomically (see :mod:`gtsam_mamd.submap.format`)."""

from __future__ import annotations

import dataclasses
import json
import tempfile
import uuid
from pathlib import Path
from typing import Union

import numpy as np

from factors import sim3
from gtsam_mamd.data.ply import ply_bytes
from gtsam_mamd.data.tum import format_tum
from gtsam_mamd.submap.format import (KEYFRAMES_TUM, LOCALIZATION_FRAMES, MANIFEST, MAP_PLY, PLY_CONF_THRESHOLD,
                                      TRAJECTORY_TUM, FileEntry, Manifest, SubmapData, sha256)
from gtsam_mamd.submap.store import Store, npz_bytes


def map_points(data: SubmapData, threshold: float = PLY_CONF_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """World points (M, 3) and colours (M, 3) of all keyframes where ``C > threshold``
    (:meth:`SubmapData.points`: on the keyframes' rays in calibrated mode)."""
    xyz, rgb = [], []
    for r, (T, C, img) in enumerate(zip(data.T_wc, data.C, data.rgb)):
        X = data.points(r)
        keep = (C.astype(np.float32) > threshold) & np.isfinite(X).all(-1)
        xyz.append(sim3.act(T, X[keep]))
        rgb.append(img[keep])
    if not xyz:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    return np.concatenate(xyz), np.concatenate(rgb)


def _payload(data: SubmapData) -> dict[str, bytes]:
    enc: dict[str, np.ndarray] = {}
    for name, arrays in data.encodings.items():
        arrays = [np.asarray(a) for a in arrays]
        if len({a.shape for a in arrays}) <= 1:
            enc[f"enc_{name}"] = np.stack(arrays) if arrays else np.zeros((0,))
        else:
            enc[f"enc_{name}"] = np.concatenate(arrays)
            enc[f"encoff_{name}"] = np.concatenate([[0], np.cumsum([len(a) for a in arrays])]).astype(np.int64)
    lengths = [len(r) for r in data.retrieval]
    if data.retrieval_rows is not None:
        source, rows = data.retrieval_rows
        enc["retrieval_source"] = np.array(source)
        enc["retrieval_rows"] = np.concatenate(rows).astype(np.int32)
    else:
        enc["retrieval"] = (np.concatenate(data.retrieval).astype(np.float16) if data.retrieval
                            else np.zeros((0, 1), np.float16))
    enc["retrieval_offsets"] = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    # the dense arrays uncompressed: the server reads one keyframe's rows by offset (submap/rows.py)
    files = {"keyframes.npz": npz_bytes(data.keyframe_arrays(), compress=False),
             "encodings.npz": npz_bytes(enc, compress=False),
             "frames.npz": npz_bytes(data.frames), "edges.json": json.dumps(data.edges).encode()}
    if data.retrieval_index is not None:
        with tempfile.TemporaryDirectory() as tmp:
            saved = Path(data.retrieval_index.save(Path(tmp) / "retrieval"))
            for f in sorted(saved.rglob("*")):
                if f.is_file():
                    files[f"retrieval/{f.relative_to(saved).as_posix()}"] = f.read_bytes()
    return files


def write_submap(url: Union[str, Path], data: SubmapData) -> Manifest:
    """Publish ``data`` at ``url`` (a folder path or fsspec URL); returns the written manifest.

    The payload goes to a new ``data-<id>/`` folder, the TUM and PLY files beside the manifest,
    and the manifest is written last, in one atomic step; older payload folders are then removed.
    """
    store = Store(url)
    store.fs.makedirs(store.root, exist_ok=True)
    payload_dir = f"data-{uuid.uuid4().hex[:12]}"
    files: dict[str, bytes] = {f"{payload_dir}/{k}": v for k, v in _payload(data).items()}
    ts, poses = data.frame_poses()
    xyz, rgb = map_points(data)
    files[KEYFRAMES_TUM] = format_tum(data.timestamp, data.T_wc).encode()
    files[TRAJECTORY_TUM] = format_tum(ts, poses).encode()
    files[MAP_PLY] = ply_bytes(xyz, rgb)
    for rel, blob in files.items():
        store.write_bytes(rel, blob)
    manifest = dataclasses.replace(data.manifest, payload=payload_dir,
                                   files={rel: FileEntry(sha256(blob), len(blob)) for rel, blob in files.items()})
    store.write_bytes(MANIFEST, manifest.to_json())
    for name in store.listdir():
        if name.startswith("data-") and name != payload_dir:
            store.remove(name)
    return manifest


def write_localization(url: Union[str, Path], manifest: Manifest, timestamps: np.ndarray,
                       poses: np.ndarray, frames: dict[str, np.ndarray]) -> Manifest:
    """Publish a localisation run (``agent --localize-only``) at ``url``: the placed frames' poses.

    Args:
        manifest: the run's manifest; its ``map`` names the map, with ``localize_only`` set.
        timestamps: (P,) seconds of the frames placed in the map; ``poses``: (P, 4, 4) their
            camera-to-world poses in the map's fused frame.
        frames: every frame's ``frame_index``, ``timestamp`` and ``status`` code (F,), lost ones included.

    ``trajectory.txt`` and ``frames.npz`` are written beside the manifest (no keyframes: the map is
    not grown). The manifest is written last, as for a submap, so a reader sees the old run or the new one.
    """
    if manifest.map is None or not manifest.map.localize_only:
        raise ValueError("write_localization: the manifest is not a localisation run's (map.localize_only)")
    store = Store(url)
    store.fs.makedirs(store.root, exist_ok=True)
    files = {TRAJECTORY_TUM: format_tum(timestamps, poses).encode(), LOCALIZATION_FRAMES: npz_bytes(frames)}
    for rel, blob in files.items():
        store.write_bytes(rel, blob)
    manifest = dataclasses.replace(manifest, payload=None,
                                   files={rel: FileEntry(sha256(blob), len(blob)) for rel, blob in files.items()})
    store.write_bytes(MANIFEST, manifest.to_json())
    return manifest

