"""The live rerun logger of agents and server rounds (``--viz rerun``); see :mod:`.entities` for the tree.

Cost control: keyframe poses are re-logged only when they change (after a solve), a keyframe's
points when its fused pointmap changed and it is no longer the current keyframe (the current one
at most every ``points_every`` frames), every ``point_stride``-th pixel above ``min_conf``; the
camera image every ``image_every`` frames as JPEG; the trajectory is recomputed only after a solve
moved the keyframes.
"""

from __future__ import annotations

import os
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import rerun as rr

from gtsam_mamd.observe import Observer
from gtsam_mamd.viz import entities as E
from gtsam_mamd.viz.options import VizOptions

#: Frames over which the FPS plot is averaged.
FPS_WINDOW = 10


@dataclass
class _AgentState:
    index: int
    poses: dict[int, np.ndarray] = field(default_factory=dict)
    N: dict[int, int] = field(default_factory=dict)
    points_frame: dict[int, int] = field(default_factory=dict)
    edges: int = 0
    positions: list[np.ndarray] = field(default_factory=list)
    pinhole: bool = False
    times: deque = field(default_factory=lambda: deque(maxlen=FPS_WINDOW + 1))


class RerunViz(Observer):
    """Logs agents and server rounds to a rerun recording (a file, a viewer, or both).

    The file is written to a temporary name beside ``options.out`` and renamed into place by
    :meth:`close`.
    """

    enabled = True

    def __init__(self, options: VizOptions, data_root: Optional[str] = None):
        self.options = options
        self.data_root = data_root
        self.rec = E.new_stream(options.recording_id or uuid.uuid4().hex)
        sinks = []
        self._tmp: Optional[Path] = None
        if options.out:
            out = Path(options.out)
            out.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = out.with_name(f"{out.name}.tmp-{uuid.uuid4().hex[:8]}")
            sinks.append(rr.FileSink(str(self._tmp)))
        if options.connect:
            sinks.append(rr.GrpcSink(options.connect))
        self.rec.set_sinks(*sinks, default_blueprint=E.blueprint(options.agents))
        E.log_world(self.rec)
        self._agents: dict[str, _AgentState] = {}
        self._closed = False

    # ------------------------------------------------------------------ agent
    def _state(self, name: str, index: int) -> _AgentState:
        if name not in self._agents:
            self._agents[name] = _AgentState(index)
        return self._agents[name]

    def _sync_keyframes(self, name: str, st: _AgentState, slam, frame_index: int, final: bool = False) -> bool:
        """Log changed keyframe poses and points; True when an existing keyframe moved."""
        o = self.options
        moved = False
        current = len(slam.keyframes) - 1
        for kf in slam.keyframes:
            last = st.poses.get(kf.id)
            if last is None or np.abs(last - kf.T_wc).max() > 1e-9:
                E.log_keyframe(self.rec, name, kf.id, T_wc=kf.T_wc)
                st.poses[kf.id] = np.array(kf.T_wc, copy=True)
                moved |= last is not None
            n = int(kf.pointmap.N)
            if st.N.get(kf.id) == n:
                continue
            due = kf.id not in st.N or kf.id != current or final or \
                frame_index - st.points_frame[kf.id] >= o.points_every
            if due:
                pts = E.keyframe_points(kf.pointmap.X.cpu().numpy(), kf.pointmap.C_mean.cpu().numpy(),
                                        kf.frame.rgb, o.point_stride, o.min_conf)
                E.log_keyframe(self.rec, name, kf.id, points=pts)
                st.N[kf.id] = n
                st.points_frame[kf.id] = frame_index
        return moved

    def _positions(self, slam) -> list[np.ndarray]:
        return [slam.keyframes[r.kf].T_wc[:3, :3] @ r.T_kf[:3, 3] + slam.keyframes[r.kf].T_wc[:3, 3]
                for r in slam.frames if r.kf >= 0]

    def agent_frame(self, name: str, slam, frame, record) -> None:
        st = self._state(name, slam.agent_id)
        rec = self.rec
        E.set_time(rec, frame=record.index, clock=record.timestamp)
        st.times.append(time.perf_counter())
        if len(st.times) > 1:
            E.log_scalar(rec, f"plots/fps/{E.part(name)}", (len(st.times) - 1) / max(st.times[-1] - st.times[0], 1e-9))
        if not st.pinhole and slam.keyframes:
            depth = float(np.nanmedian(slam.keyframes[0].pointmap.X[..., 2].cpu().numpy()))
            E.log_pinhole(rec, name, frame.camera, 0.1 * depth if np.isfinite(depth) and depth > 0 else 0.1)
            st.pinhole = True
        moved = self._sync_keyframes(name, st, slam, record.index)
        if record.kf >= 0:
            T = slam.keyframes[record.kf].T_wc @ record.T_kf
            image = E.jpeg(frame.rgb) if record.index % max(1, self.options.image_every) == 0 else None
            E.log_camera(rec, name, T, image)
            if not moved:
                st.positions.append(T[:3, 3].copy())
        if moved:
            st.positions = self._positions(slam)
        if st.positions:
            E.log_trajectory(rec, f"agents/{E.part(name)}/trajectory", np.array(st.positions), E.agent_colour(st.index))
        if moved or len(slam.edges) != st.edges:
            for e in slam.edges[st.edges:]:
                E.log_scalar(rec, f"plots/match_frac/{E.part(name)}", e.match_frac)
            st.edges = len(slam.edges)
            self._log_edges(name, slam)

    def _log_edges(self, name: str, slam) -> None:
        centres = {kf.id: kf.T_wc[:3, 3] for kf in slam.keyframes}
        E.log_agent_edges(self.rec, name, [{"i": e.i, "j": e.j, "kind": e.kind} for e in slam.edges], centres)

    def agent_done(self, name: str, slam, sequence) -> None:
        st = self._state(name, slam.agent_id)
        if not slam.frames:
            return
        last = slam.frames[-1]
        E.set_time(self.rec, frame=last.index, clock=last.timestamp)
        self._sync_keyframes(name, st, slam, last.index, final=True)
        st.positions = self._positions(slam)
        self._log_edges(name, slam)
        if st.positions:
            E.log_trajectory(self.rec, f"agents/{E.part(name)}/trajectory", np.array(st.positions),
                             E.agent_colour(st.index))
        if sequence is not None and sequence.has_gt:
            from gtsam_mamd.eval.ate import Trajectory
            from gtsam_mamd.viz.recording import log_aligned_gt

            _, ts, poses = slam.frame_poses()
            log_aligned_gt(self.rec, {name: (Trajectory(*sequence.gt_trajectory(), f"ground truth of {name}"),
                                             Trajectory(ts, poses, name))}, {name: st.index})

    # ------------------------------------------------------------------ server
    def fused(self, fused_url: str, round_index: int = 0) -> None:
        from gtsam_mamd.viz.recording import log_fused

        log_fused(self.rec, fused_url, round_index, self.options, self.data_root)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()
        if self._tmp is not None and self._tmp.exists():
            os.replace(self._tmp, self.options.out)
