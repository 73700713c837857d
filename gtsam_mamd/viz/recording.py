"""Recordings from saved outputs (``gtsam-mamd view``), the server's rounds, and merging the parts of a run.

A submap folder is replayed frame by frame with its final keyframe poses: each keyframe appears
(pose, points, image) at the frame that created it, the camera and the trajectory follow every
posed frame, and the graph edges appear with their later keyframe. A fused folder adds, for each
fused agent whose submap is still readable, that replay, then the server's entities (fused
trajectories and keyframes, the fused map, the inter- and intra-agent edges of ``report.json``
by status, the per-agent transforms of ``transforms.json``) and the ground truth when the
sequences are found.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import numpy as np
import rerun as rr

from factors import sim3
from gtsam_mamd.errors import DataError, MamdError
from gtsam_mamd.eval.ate import Trajectory, joint_ate
from gtsam_mamd.eval.ground_truth import locate_ground_truth
from gtsam_mamd.server.format import REPORT, TRANSFORMS, RunAgent, open_run
from gtsam_mamd.submap.format import MANIFEST, STATUS_CODES, Manifest, SubmapData
from gtsam_mamd.submap.reader import read_submap
from gtsam_mamd.submap.store import Store
from gtsam_mamd.viz import entities as E
from gtsam_mamd.viz.options import DEFAULT_RECORDING, VizOptions

#: At most this many trajectory updates per agent in a replayed submap (the last frame always).
TRAJECTORY_UPDATES = 200


def log_aligned_gt(rec: rr.RecordingStream, pairs: Mapping[str, tuple[Trajectory, Trajectory]],
                   colours: Mapping[str, int]) -> list[str]:
    """``/gt/<name>/trajectory`` for each (ground truth, estimate) pair, moved onto the estimates by
    one Sim(3) fitted to all pairs' associated positions; returns notes on what was left out."""
    try:
        T_est_to_gt = joint_ate(pairs, "sim3").T_align
    except DataError as exc:
        return [f"ground truth not shown: {exc}"]
    T = sim3.inverse(T_est_to_gt)
    for name, (gt, _) in pairs.items():
        E.log_trajectory(rec, f"gt/{E.part(name)}/trajectory", sim3.act(T, gt.positions), E.gt_colour(colours[name]))
    return []


def _agent_index(manifest: Optional[Manifest], fallback: int) -> int:
    return int(manifest.agent.id) if manifest is not None else fallback


def log_submap(rec: rr.RecordingStream, name: str, index: int, data: SubmapData, options: VizOptions) -> None:
    """Replay one agent's submap on the frame and agent-clock timelines (see the module docstring)."""
    fr = data.frames
    row = {int(k): r for r, k in enumerate(data.kf_id)}
    camera = data.manifest.camera
    if camera is not None and len(data.kf_id):
        finite = data.X[0][..., 2][np.isfinite(data.X[0][..., 2])]
        E.log_pinhole(rec, name, camera, 0.1 * float(np.median(finite)) if finite.size else 0.1)
    shown: set[int] = set()
    edges_shown = 0
    positions = []
    n = len(fr["frame_index"])
    every = max(1, n // TRAJECTORY_UPDATES)
    centres = {int(k): data.T_wc[r][:3, 3] for k, r in row.items()}
    edges = sorted(data.edges, key=lambda e: max(e["i"], e["j"]))
    for f in range(n):
        E.set_time(rec, frame=int(fr["frame_index"][f]), clock=float(fr["timestamp"][f]))
        kf = int(fr["kf"][f])
        new = kf >= 0 and kf not in shown and kf in row and int(fr["status"][f]) != STATUS_CODES["tracked"]
        if new:
            r = row[kf]
            pts = E.keyframe_points(data.X[r], data.C[r], data.rgb[r], options.point_stride, options.min_conf)
            E.log_keyframe(rec, name, kf, T_wc=data.T_wc[r], points=pts)
            shown.add(kf)
            pending = [e for e in edges[edges_shown:] if max(e["i"], e["j"]) <= kf]
            if pending:
                edges_shown += len(pending)
                for e in pending:
                    E.log_scalar(rec, f"plots/match_frac/{E.part(name)}", e.get("match_frac", 0.0))
                E.log_agent_edges(rec, name, edges[:edges_shown], centres)
        if kf >= 0 and kf in row:
            T = data.T_wc[row[kf]] @ fr["T_kf"][f]
            E.log_camera(rec, name, T, E.jpeg(data.rgb[row[kf]]) if new else None)
            positions.append(T[:3, 3])
        if positions and (f % every == 0 or f == n - 1):
            E.log_trajectory(rec, f"agents/{E.part(name)}/trajectory", np.array(positions), E.agent_colour(index))


def _fused_frame(manifests: Sequence[Optional[Manifest]], trajectories: Sequence[Trajectory]) -> tuple[int, float]:
    """The latest frame index (from the manifests' frame counts) and timestamp the fused agents reached."""
    counts = [int(m.counts.frames) if m is not None else 0 for m in manifests]
    frame = max([c - 1 for c in counts if c > 0] or [max(len(t.timestamps) for t in trajectories) - 1])
    return frame, float(max(np.max(t.timestamps) for t in trajectories))


def log_fused(rec: rr.RecordingStream, fused_url: str, round_index: int, options: VizOptions,
              data_root: Optional[str] = None) -> list[str]:
    """The server's entities of one fused folder, at ``server_round = round_index`` (see the module
    docstring); returns notes on what could not be shown (e.g. no ground truth)."""
    run = open_run(fused_url)
    store = Store(fused_url)
    report = run.report or {}
    order = [str(a.get("name")) for a in report.get("agents") or []] or list(run.agents)
    index = {n: _agent_index(run.agents[n].manifest if n in run.agents else None, k) for k, n in enumerate(order)}
    trajs = {n: (a.frames or a.keyframes) for n, a in run.agents.items()}
    frame, clock = _fused_frame([a.manifest for a in run.agents.values()], list(trajs.values()))
    E.set_time(rec, frame=frame, clock=clock, server_round=round_index)
    for n, a in run.agents.items():
        colour = E.agent_colour(index[n])
        E.log_trajectory(rec, f"server/trajectories/{E.part(n)}", trajs[n].positions, colour)
        rec.log(f"server/keyframes/{E.part(n)}", rr.Points3D(a.keyframes.positions, colors=colour, radii=-4.0))
    if store.exists(TRANSFORMS):
        for n, t in (json.loads(store.read_bytes(TRANSFORMS)).get("agents") or {}).items():
            if n in run.agents:
                rec.log(f"agents/{E.part(n)}", E.transform(np.array(t["T_fused"])))
    if run.map_xyz is not None and len(run.map_xyz):
        step = max(1, -(-len(run.map_xyz) // options.max_map_points))
        xyz = run.map_xyz[::step]
        names = list(run.agents)
        labels = run.map_labels[::step] if run.map_labels is not None else np.zeros(len(xyz), np.int64)
        palette = np.array([E.agent_colour(index[names[k]]) for k in range(len(names))])
        rec.log("server/fused_map", rr.Points3D(xyz.astype(np.float32), colors=palette[labels], radii=-1.5))
    _log_report_edges(rec, report, {n: a.keyframes.positions for n, a in run.agents.items()})
    cost = (report.get("residuals") or {}).get("after")
    if cost is not None:
        E.log_scalar(rec, "plots/graph_cost", cost)
    return _fused_gt(rec, run, index, data_root)


def _log_report_edges(rec: rr.RecordingStream, report: dict, centres: Mapping[str, np.ndarray]) -> None:
    """``report.json`` loop records between fused keyframe centres (row = keyframe id), by kind and status."""
    groups: dict[tuple[str, str], list] = {}
    for e in report.get("edges") or []:
        (na, ka), (nb, kb) = e["i"], e["j"]
        if na not in centres or nb not in centres or ka >= len(centres[na]) or kb >= len(centres[nb]):
            continue
        where = "inter_agent_edges" if na != nb else "intra_agent_edges"
        groups.setdefault((where, E.REPORT_STATUS.get(e["status"], "unverified")), []).append(
            (centres[na][ka], centres[nb][kb]))
    for where in ("inter_agent_edges", "intra_agent_edges"):
        for status, colour in E.EDGE_STATUS_COLOURS.items():
            pairs = groups.get((where, status), [])
            E.log_segments(rec, f"server/{where}/{status}", np.array([p[0] for p in pairs]).reshape(-1, 3),
                           np.array([p[1] for p in pairs]).reshape(-1, 3), colour)


def _fused_gt(rec: rr.RecordingStream, run, index: Mapping[str, int], data_root: Optional[str]) -> list[str]:
    pairs, notes = {}, []
    for n, a in run.agents.items():
        try:
            gt = locate_ground_truth(a, data_root)
        except MamdError as exc:
            notes.append(str(exc))
            continue
        pairs[n] = (gt.trajectory, a.frames or a.keyframes)
    return notes + (log_aligned_gt(rec, pairs, index) if pairs else [])


def layout(path: Union[str, Path]) -> str:
    """``"rrd"``, ``"submap"``, ``"fused"`` or ``"run"`` (a folder with ``fused/`` or a recording).

    Raises:
        DataError: naming the path, when it is none of these.
    """
    p = Path(path)
    if p.is_file() and p.suffix == ".rrd":
        return "rrd"
    if p.is_dir():
        if (p / MANIFEST).is_file():
            return "submap"
        if (p / REPORT).is_file() or (p / "keyframes").is_dir():
            return "fused"
        if (p / DEFAULT_RECORDING).is_file() or (p / "fused" / REPORT).is_file():
            return "run"
    raise DataError(f"{path}: not a recording (.rrd), a submap folder ({MANIFEST}), a fused folder ({REPORT}) "
                    f"or a run folder (fused/)")


def build_recording(path: Union[str, Path], out: Union[str, Path], options: VizOptions = VizOptions(),
                    data_root: Optional[str] = None) -> tuple[str, list[str]]:
    """Write a recording of a submap or fused folder to ``out`` (atomically); returns it and notes.

    Raises:
        DataError / SubmapError: the folder is of neither layout or cannot be read.
    """
    kind = layout(path)
    if kind not in ("submap", "fused"):
        raise DataError(f"{path}: a {kind} is viewed as it is; nothing to build")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.tmp-{uuid.uuid4().hex[:8]}")
    notes: list[str] = []
    rec = E.new_stream(uuid.uuid4().hex)
    agents: list[tuple[str, int, SubmapData]] = []
    if kind == "submap":
        data = read_submap(str(path))
        agents.append((str(data.manifest.agent.name or Path(path).name), _agent_index(data.manifest, 0), data))
    else:
        report = json.loads(Store(str(path)).read_bytes(REPORT)) if (Path(path) / REPORT).is_file() else {}
        for k, entry in enumerate(report.get("agents") or []):
            try:
                data = read_submap(str(entry.get("url")))
            except MamdError as exc:
                notes.append(f"agent {entry.get('name')}: its own map is not shown ({exc})")
                continue
            agents.append((str(entry["name"]), _agent_index(data.manifest, k), data))
    if kind == "fused":
        focus = np.concatenate([a.keyframes.positions for a in open_run(str(path)).agents.values()])
    else:
        focus = np.concatenate([d.T_wc[:, :3, 3] for _, _, d in agents])
    rec.save(str(tmp), default_blueprint=E.blueprint([a[0] for a in agents], focus))
    try:
        E.log_world(rec)
        for name, index, data in agents:
            log_submap(rec, name, index, data, options)
        if kind == "submap":
            notes += _submap_gt(rec, *agents[0], data_root)
        else:
            notes += log_fused(rec, str(path), 0, options, data_root)
        rec.flush()
    finally:
        rec.disconnect()
    os.replace(tmp, out)
    return str(out), notes


def _submap_gt(rec: rr.RecordingStream, name: str, index: int, data: SubmapData, data_root: Optional[str]) -> list[str]:
    ts, poses = data.frame_poses()
    if not len(ts):
        return []
    est = Trajectory(ts, poses, name)
    try:
        gt = locate_ground_truth(RunAgent(name, est, est, data.manifest), data_root)
    except MamdError as exc:
        return [str(exc)]
    return log_aligned_gt(rec, {name: (gt.trajectory, est)}, {name: index})


def merge_recordings(parts: Sequence[Union[str, Path]], out: Union[str, Path], recording_id: str,
                     agents: Sequence[str] = ()) -> str:
    """One ``.rrd`` (one recording, with the default layout) from the part files of a run's processes;
    the parts and their folder are removed."""
    from rerun.chunk import RrdReader

    out = Path(out)
    tmp = out.with_name(f"{out.name}.tmp-{uuid.uuid4().hex[:8]}")
    rec = E.new_stream(recording_id)
    rec.save(str(tmp), default_blueprint=E.blueprint(agents))
    try:
        for p in parts:
            rec.send_chunks(RrdReader(str(p)).stream())
        rec.flush()
    finally:
        rec.disconnect()
    os.replace(tmp, out)
    folders = {Path(p).parent for p in parts}
    for p in parts:
        Path(p).unlink(missing_ok=True)
    for d in folders:
        if d.name.endswith(".parts"):
            shutil.rmtree(d, ignore_errors=True)
    return str(out)
