"""Export a run in one format and write ``export.json`` (see :mod:`gtsam_mamd.export`)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Optional, Union

from gtsam_mamd.export import DEFAULT_STRIDE, EXPORT_JSON, FORMATS
from gtsam_mamd.export.colmap import export_colmap
from gtsam_mamd.export.depth import export_depth
from gtsam_mamd.export.nerfstudio import export_nerfstudio
from gtsam_mamd.export.points import export_ply
from gtsam_mamd.export.scene import Scene, load_scene
from gtsam_mamd.export.trajectories import export_trajectories
from gtsam_mamd.submap.format import PLY_CONF_THRESHOLD
from gtsam_mamd.submap.store import Store


@dataclass
class ExportResult:
    """What :func:`export_run` wrote: the output folder, the relative paths and the metadata."""

    out: str
    files: list[str]
    metadata: dict
    scene: Scene


def export_run(run: Union[str, os.PathLike], fmt: str, out: Union[str, os.PathLike],
               conf: float = PLY_CONF_THRESHOLD, stride: int = DEFAULT_STRIDE, text: bool = False,
               frames: bool = False, align_to_gt: bool = False,
               data_root: Optional[Union[str, os.PathLike]] = None) -> ExportResult:
    """Export a run.

    Args:
        run: a submap or a fused folder (path or fsspec URL).
        fmt: one of :data:`FORMATS`.
        out: output folder (path or fsspec URL).
        conf: points and depth only where the keyframe's confidence is above this.
        stride: points on every ``stride``-th pixel of each keyframe (``colmap``, ``nerfstudio``, ``ply``).
        text: ``colmap``: the text model instead of the binary one.
        frames: ``colmap``, ``nerfstudio``: register every frame with a pose, not only the
            keyframes (their images re-read from the agents' sequences).
        align_to_gt: move everything by the evaluation's Sim(3) onto the ground truth.
        data_root: dataset root of registered sequences (ground truth, ``frames``' images).
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r} (choose from {', '.join(FORMATS)})")
    scene = load_scene(run, conf, align_to_gt, data_root)
    store = Store(out)
    if fmt == "colmap":
        files = export_colmap(scene, store, conf, stride, text, frames, data_root)
    elif fmt == "nerfstudio":
        files = export_nerfstudio(scene, store, conf, stride, frames, data_root)
    elif fmt == "depth":
        files = export_depth(scene, store, conf)
    elif fmt == "ply":
        files = export_ply(scene, store, conf, stride)
    else:
        files = export_trajectories(scene, store, fmt)
    meta = {"format": fmt, "confidence_threshold": conf, "stride": stride, "frames": frames, **scene.metadata(),
            "files": files}
    store.write_bytes(EXPORT_JSON, json.dumps(meta, indent=2).encode())
    return ExportResult(store.url, files + [EXPORT_JSON], meta, scene)
