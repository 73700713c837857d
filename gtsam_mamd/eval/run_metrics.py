"""What the evaluation of a run computes beyond the ATE: the scene's name, the reconstruction section
(the map against the keyframes' ground-truth depth) and the runtime section (metres and seconds)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np

from factors.sim3 import act
from gtsam_mamd.eval.ate import joint_ate
from gtsam_mamd.eval.ground_truth import GroundTruth, keyframe_gt_cloud
from gtsam_mamd.eval.recon import ReconProtocol, evaluate_reconstruction, reconstruction_metrics, voxel_downsample
from gtsam_mamd.eval.runtime import summarize_runtime
from gtsam_mamd.server.format import Run
from gtsam_mamd.submap.store import Store


def keyframe_alignment(run: Run, gts: Mapping[str, GroundTruth], names: Sequence[str]) -> np.ndarray:
    """The evaluation's (4, 4) Sim(3) from the run's frame onto the ground truth's: one joint
    Umeyama fit of the keyframes of the agents ``names`` (the map's alignment before ICP)."""
    return joint_ate({n: (gts[n].trajectory, run.agents[n].keyframes) for n in names}, "sim3").T_align


def scene_names(run: Run, gts: Mapping[str, GroundTruth], sequence: Optional[str]) -> tuple[str, Optional[str]]:
    """The table column and dataset of the run: a submap's sequence name, a fused run's scene."""
    specs = [g.spec for g in gts.values() if g.spec is not None]
    fused = run.layout == "fused"
    scenes = sorted({s.path.parent.name if fused and s.format == "replica_multiagent" else s.name for s in specs})
    datasets = sorted({s.dataset for s in specs if s.dataset})
    scene = sequence or ("+".join(scenes) if scenes else Path(Store(run.url).root).name)
    return scene, datasets[0] if len(datasets) == 1 else None


def recon_section(run: Run, gts: Mapping[str, GroundTruth], icp: bool,
           protocol: ReconProtocol = ReconProtocol()) -> tuple[Optional[dict], list[str]]:
    """The ``recon`` section (None when it cannot be computed) and notes on what was left out.

    Only the agents with points in ``map.ply`` count (a fused run's map holds the reference
    component); their keyframes' joint Sim(3) maps the map onto the ground truth before ICP.
    ``protocol`` gives the conventions (:class:`~gtsam_mamd.eval.recon.ReconProtocol`, the paper's by default).
    """
    if run.map_xyz is None or len(run.map_xyz) == 0:
        return None, ["reconstruction: the run has no map.ply points"]
    names = list(run.agents)
    if run.map_labels is None:
        in_map = names
    else:
        in_map = [n for k, n in enumerate(names) if np.any(run.map_labels == k)]
    notes = [f"reconstruction: agent {n} has no points in map.ply (not in the reference component)"
             for n in names if n not in in_map]
    clouds = {}
    for name in in_map:
        g = gts[name]
        if g.sequence is None or not g.sequence.has_depth:
            why = g.note or ("its sequence has no depth" if g.sequence is not None else "no sequence")
            notes.append(f"reconstruction: agent {name} has no GT depth ({why})")
            continue
        clouds[name] = keyframe_gt_cloud(g.sequence, g.trajectory, run.agents[name].keyframes.timestamps,
                                         protocol.voxel)
    if not in_map or len(clouds) != len(in_map):
        return None, notes
    T = keyframe_alignment(run, gts, in_map)
    keep = np.ones(len(run.map_xyz), bool) if run.map_labels is None else \
        np.isin(run.map_labels, [names.index(n) for n in in_map])
    reference = np.concatenate(list(clouds.values()))
    if protocol.voxel:
        reference = voxel_downsample(reference, protocol.voxel)
    merged = evaluate_reconstruction(run.map_xyz[keep], reference, T_align=T, icp=icp, protocol=protocol)
    out = {"merged": merged.to_dict()}
    if run.map_labels is not None and len(in_map) > 1:
        for name in in_map:
            est = act(merged.T_est_to_gt, run.map_xyz[run.map_labels == names.index(name)])
            if protocol.voxel:
                est = voxel_downsample(est, protocol.voxel)
            out[name] = reconstruction_metrics(est, clouds[name], T_est_to_gt=merged.T_est_to_gt,
                                               beyond=protocol.beyond).to_dict()
    return out, notes


def runtime_section(run: Run) -> Optional[dict]:
    """The ``runtime`` section: FPS per agent and overall and the per-stage split, from the manifests and the
    server's report; None without a manifest."""
    records = {}
    for name, agent in run.agents.items():
        m = agent.manifest
        if m is None:
            continue
        records[name] = {"timings": m.timings, "frames": m.counts.frames, "seconds": m.wall_seconds}
    if not records:
        return None
    summary = summarize_runtime(records)
    for name in records:
        summary["per_agent"][name]["fps_excluding_network"] = run.agents[name].manifest.fps_excluding_network
    timings = (run.report or {}).get("timings")
    if isinstance(timings, dict) and timings:
        seconds = (run.report or {}).get("seconds", (run.report or {}).get("wall_seconds"))
        server = summarize_runtime({"server": {"timings": timings, "frames": summary["overall"]["frames"],
                                               "seconds": seconds}})["per_agent"]["server"]
        summary["server"] = server
        longest = max(a["seconds"] for a in summary["per_agent"].values())
        frames = summary["overall"]["frames"]
        total = longest + server["seconds"]
        summary["overall"]["fps_pipeline"] = frames / total if frames is not None and total > 0 else None
    return summary
