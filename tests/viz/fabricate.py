"""Small made-up runs in the project's own formats (submaps via ``write_submap``, a fused folder
as the server writes it), so that the viewer tests need no SLAM run.

Each agent walks an arc; every 4th frame is a keyframe; frame ``LOST`` has no pose. Keyframe
pointmaps are a plane 2 m ahead whose left ``DIM_COLUMNS`` columns have confidence 1 (below the
viewer's 1.5) and the rest 3, so that the confident count is known.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from factors import sim3
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.ply import ply_bytes
from gtsam_mamd.data.tum import format_tum
from gtsam_mamd.submap.format import STATUS_CODES, AgentInfo, Manifest, RunCounts, SubmapData
from gtsam_mamd.submap.store import Store
from gtsam_mamd.submap.writer import write_submap

H, W = 12, 16
FRAMES = 20
KF_EVERY = 4
LOST = 10
DIM_COLUMNS = 4
CAMERA = Camera(W, H, 10.0, 10.0, (W - 1) / 2, (H - 1) / 2)
#: Loop records of the fused report: (agent a, kf, agent b, kf, kind, status).
REPORT_EDGES = [(0, 1, 1, 2, "inter", "accepted"), (0, 3, 1, 4, "inter", "accepted"),
                (1, 0, 2, 1, "inter", "rejected_robust"), (0, 2, 2, 3, "inter", "rejected_alignment"),
                (0, 4, 2, 4, "inter", "unverified"), (0, 0, 0, 4, "loop", "accepted")]


def _pose(angle: float, centre: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return sim3.make(R, centre + np.array([np.cos(angle), 0.0, np.sin(angle)]))


def agent_names(n: int) -> list[str]:
    return [f"agent{k + 1}" for k in range(n)]


def agent_submap(k: int, name: str) -> SubmapData:
    """Agent ``k``'s submap (see the module docstring)."""
    poses = [_pose(0.12 * f + k, np.array([0.5 * k, 0.1 * k, 0.0])) for f in range(FRAMES)]
    stamps = 0.1 * np.arange(FRAMES)
    kf_frames = list(range(0, FRAMES, KF_EVERY))
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    X = np.stack([(u - CAMERA.cx) / CAMERA.fx * 2.0, (v - CAMERA.cy) / CAMERA.fy * 2.0, np.full(u.shape, 2.0)], -1)
    C = np.where(u < DIM_COLUMNS, 1.0, 3.0)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 40 * k + 50, (u * 15).astype(np.uint8), (v * 20).astype(np.uint8)
    K = len(kf_frames)
    kf_of = [min(f // KF_EVERY, K - 1) for f in range(FRAMES)]
    status = ["keyframe" if f in kf_frames else "tracked" for f in range(FRAMES)]
    status[LOST] = "lost"
    T_kf = [sim3.relative(poses[kf_frames[kf_of[f]]], poses[f]) for f in range(FRAMES)]
    edges = [{"i": i, "j": i + 1, "kind": "sequential", "match_frac": 0.8} for i in range(K - 1)]
    edges.append({"i": 0, "j": K - 1, "kind": "loop", "match_frac": 0.5})
    manifest = Manifest(agent=AgentInfo(id=k, name=name), camera=CAMERA, counts=RunCounts(frames=FRAMES))
    return SubmapData(
        manifest=manifest, kf_id=np.arange(K), frame_index=np.array(kf_frames), timestamp=stamps[kf_frames],
        T_wc=np.array([poses[f] for f in kf_frames]), X=np.repeat(X[None], K, 0).astype(np.float16),
        C=np.repeat(C[None], K, 0).astype(np.float16), N=np.ones(K, np.int32), rgb=np.repeat(rgb[None], K, 0),
        encodings={}, retrieval=[np.zeros((1, 4), np.float32) for _ in range(K)],
        frames={"frame_index": np.arange(FRAMES), "timestamp": stamps,
                "kf": np.array([-1 if s == "lost" else kf_of[f] for f, s in enumerate(status)]),
                "T_kf": np.array(T_kf), "status": np.array([STATUS_CODES[s] for s in status], np.int8)},
        edges=edges)


def agent_transform(k: int) -> np.ndarray:
    """Agent ``k``'s Sim(3) into the fused frame (the first agent is the reference)."""
    c, s = np.cos(0.3 * k), np.sin(0.3 * k)
    return sim3.make(np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]), np.array([1.0 * k, 0.0, 0.0]),
                     1.0 + 0.1 * k)


def fabricate_run(root: Path, agents: int = 3) -> dict:
    """Submaps under ``root/agents/<name>`` and a fused folder ``root/fused``; returns what was written."""
    names = agent_names(agents)
    subs = {}
    fused = Store(root / "fused")
    xyz, labels = [], []
    for k, name in enumerate(names):
        data = agent_submap(k, name)
        write_submap(root / "agents" / name, data)
        subs[name] = data
        T = agent_transform(k)
        ts, P = data.frame_poses()
        fused.write_bytes(f"trajectories/{name}.txt", format_tum(ts, [T @ p for p in P]).encode())
        fused.write_bytes(f"keyframes/{name}.txt", format_tum(data.timestamp, [T @ p for p in data.T_wc]).encode())
        for r in range(len(data.kf_id)):
            keep = data.C[r].astype(np.float32) > 1.5
            xyz.append(sim3.act(T @ data.T_wc[r], data.X[r][keep].astype(np.float64)))
            labels.append(np.full(int(keep.sum()), k, np.uint8))
    xyz, labels = np.concatenate(xyz), np.concatenate(labels)
    fused.write_bytes("map.ply", ply_bytes(xyz, np.zeros((len(xyz), 3), np.uint8), {"agent": labels}))
    fused.write_bytes("transforms.json", json.dumps(
        {"agents": {n: {"T_fused": agent_transform(k).tolist()} for k, n in enumerate(names)}}).encode())
    edges = [{"i": [names[a], ka], "j": [names[b], kb], "kind": kind, "source": "retrieval", "match_frac": 0.4,
              "status": status} for a, ka, b, kb, kind, status in REPORT_EDGES if max(a, b) < agents]
    report = {"reference": names[0], "agents": [{"name": n, "url": str(root / "agents" / n), "keyframes":
                                                 len(subs[n].kf_id), "complete": True} for n in names],
              "skipped": [], "components": [names], "edges": edges, "residuals": {"after": 12.5}}
    fused.write_bytes("report.json", json.dumps(report).encode())
    return {"names": names, "submaps": subs, "fused": root / "fused", "map_points": len(xyz), "report": report}
