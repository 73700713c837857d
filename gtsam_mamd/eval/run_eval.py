"""Evaluate a run folder: one agent's submap, or the server's fused folder (``gtsam-mamd eval``).

Run layouts (a local path or an fsspec URL), read by :func:`gtsam_mamd.server.format.open_run`:
one agent's **submap** (:mod:`gtsam_mamd.submap.format`), in its own frame, or the server's
**fused** folder (:mod:`gtsam_mamd.server.format`), in the global frame. A fused folder without a
report has no manifests, so its agents' ground truth must be given with ``gt``.

Ground truth: each agent's sequence is re-opened from its manifest (``sequence`` name, format,
path; registered names resolved against ``data_root``) with the run's ``dataset.subsample`` and
``max_frames``; ``gt`` overrides the poses with one TUM file per agent.

Measured (``eval.json``, :mod:`gtsam_mamd.eval.results`; metres and seconds):

- ``ate``: on keyframes and on all frames, per agent (Sim(3) and SE(3)) and jointly;
- ``recon``: where the sequences have depth, the whole map (``merged``) against the cloud of all
  agents' keyframe GT depth back-projected with GT poses, after the keyframes' joint Sim(3) and
  ICP; in a fused run with per-point agent labels also each agent's points against its own
  keyframes' cloud, under the same transform;
- ``runtime``: FPS per agent and overall and the per-stage split, from the manifests and the
  report.

Written atomically (:class:`~gtsam_mamd.submap.store.Store`) to the output folder, by default
the run folder: ``eval.json``, ``table.md``, ``trajectories.png`` and ``map.png``.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import cv2
import numpy as np

from factors.sim3 import act
from gtsam_mamd.data.preprocess import undistortion
from gtsam_mamd.data.registry import SequenceSpec, open_sequence, resolve_sequence
from gtsam_mamd.data.sequence import FrameSequence
from gtsam_mamd.errors import DataError, MamdError
from gtsam_mamd.eval.associate import associate
from gtsam_mamd.eval.ate import MAX_DIFF, Trajectory, evaluate_agents, joint_ate
from gtsam_mamd.eval.plots import plot_trajectories, render_map
from gtsam_mamd.eval.recon import backproject_depths, evaluate_reconstruction, reconstruction_metrics, voxel_downsample
from gtsam_mamd.eval.results import eval_bytes, make_eval
from gtsam_mamd.eval.runtime import runtime_table, summarize_runtime
from gtsam_mamd.eval.tables import BASELINES_FILE, ate_table, load_baselines
from gtsam_mamd.server.format import Run, RunAgent, open_run
from gtsam_mamd.submap.format import Manifest
from gtsam_mamd.submap.store import Store

__all__ = ["GroundTruth", "Run", "RunAgent", "RunEvaluation", "evaluate_run", "locate_ground_truth", "open_run"]

EVAL_JSON = "eval.json"
TABLE_MD = "table.md"
TRAJECTORIES_PNG = "trajectories.png"
MAP_PNG = "map.png"
#: Pixel size (width, height) of both figures.
FIGURE_SIZE = (1200, 900)
#: Voxel (metres) of the reference and estimated clouds.
RECON_VOXEL = 0.01


@dataclass
class GroundTruth:
    """An agent's ground-truth poses and, when it could be opened, its sequence (for depth)."""

    trajectory: Trajectory
    sequence: Optional[FrameSequence] = None
    spec: Optional[SequenceSpec] = None
    note: str = ""


@dataclass
class RunEvaluation:
    """What :func:`evaluate_run` computed and wrote: the document, the Markdown and the output URLs."""

    doc: dict
    table: str
    files: dict[str, str]


def _open_agent_sequence(manifest: Manifest, data_root: Optional[Union[str, Path]]
                         ) -> tuple[SequenceSpec, FrameSequence]:
    seq = manifest.sequence
    if seq is None or not (seq.name or seq.path):
        raise DataError("its manifest names no sequence")
    spec = resolve_sequence(seq.name if seq.registered else seq.path, data_root=data_root, fmt=seq.format)
    return spec, open_sequence(spec, manifest.config.dataset)


def locate_ground_truth(agent: RunAgent, data_root: Optional[Union[str, Path]] = None,
                        gt_file: Optional[Union[str, Path]] = None) -> GroundTruth:
    """An agent's ground truth: its sequence re-opened from the manifest, or the TUM ``gt_file``.

    With ``gt_file`` the sequence is still opened when possible, for the depth of the
    reconstruction metrics; the poses then come from the file.

    Raises:
        DataError: naming the agent, when neither the sequence nor ``gt_file`` gives poses.
    """
    spec = seq = None
    note = ""
    if agent.manifest is not None:
        try:
            spec, seq = _open_agent_sequence(agent.manifest, data_root)
        except MamdError as exc:
            if gt_file is None:
                raise DataError(f"agent {agent.name}: cannot locate its ground truth: {exc}; or pass "
                                f"--gt {agent.name}=TUM_FILE") from None
            note = f"sequence not opened ({exc})"
    elif gt_file is None:
        raise DataError(f"agent {agent.name}: the run has no manifest that names its sequence; pass "
                        f"--gt {agent.name}=TUM_FILE")
    else:
        note = "no manifest, so no sequence to take depth from"
    if gt_file is not None:
        return GroundTruth(Trajectory.read(gt_file), seq, spec, note)
    if not seq.has_gt:
        raise DataError(f"agent {agent.name}: sequence '{spec.name}' ({spec.path}) has no ground-truth poses; "
                        f"pass --gt {agent.name}=TUM_FILE")
    ts, poses = seq.gt_trajectory()
    return GroundTruth(Trajectory(ts, poses, f"ground truth of {spec.name} ({spec.path})"), seq, spec)


def keyframe_gt_cloud(sequence: FrameSequence, gt: Trajectory, keyframe_stamps: np.ndarray,
                      voxel: Optional[float] = RECON_VOXEL) -> np.ndarray:
    """The reference cloud of one agent: the GT depth of its keyframes back-projected with GT poses.

    Args:
        sequence: the agent's sequence (depth and camera at the original resolution; a distorted
            camera's depth is undistorted first).
        gt: ground-truth poses, paired with the keyframes by timestamp (evo's 0.01 s).
        keyframe_stamps: (K,) seconds.
        voxel: voxel size of the result in metres.

    Returns:
        (M, 3) float64 world points in metres.
    """
    if not sequence.has_depth:
        raise DataError(f"sequence '{sequence.name}' ({sequence.path}) has no depth")
    what = f"keyframes vs sequence '{sequence.name}'"
    i_seq, _ = associate(sequence.timestamps, keyframe_stamps, MAX_DIFF, what=what)
    i_seq = np.unique(i_seq)
    i_gt, i_frame = associate(gt.timestamps, sequence.timestamps[i_seq], MAX_DIFF, what=f"{gt.name} vs {what}")
    camera = sequence.camera
    remap = undistortion(camera) if camera.distorted else None
    depths = []
    for k in i_seq[i_frame]:
        depth = sequence[int(k)].depth
        if depth is None:
            raise DataError(f"sequence '{sequence.name}': frame {int(k)} has no depth")
        if remap is not None:
            depth = cv2.remap(depth.astype(np.float32), remap[1], remap[2], cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        depths.append(depth)
    cam = camera if remap is None else remap[0]
    return backproject_depths(depths, cam, gt.poses[i_gt], voxel=voxel)


def _gt_files(gt: Union[Mapping[str, Union[str, Path]], Sequence[str], None],
              names: Sequence[str]) -> dict[str, Path]:
    """``--gt`` as agent -> file: ``NAME=FILE`` items, or plain files in the run's agent order."""
    if gt is None:
        return {}
    if isinstance(gt, Mapping):
        items = {str(k): Path(v) for k, v in gt.items()}
    else:
        named = [g for g in gt if "=" in str(g)]
        if named and len(named) != len(gt):
            raise DataError("--gt: give either NAME=FILE for each file or plain files in the agents' order, not both")
        if named:
            items = {str(g).split("=", 1)[0]: Path(str(g).split("=", 1)[1]) for g in gt}
        else:
            if len(gt) != len(names):
                raise DataError(f"--gt: {len(gt)} files for {len(names)} agents ({', '.join(names)}); give one "
                                f"per agent or NAME=FILE")
            items = dict(zip(names, (Path(g) for g in gt)))
    unknown = sorted(set(items) - set(names))
    if unknown:
        raise DataError(f"--gt: no agent {', '.join(unknown)} in the run (agents: {', '.join(names)})")
    for name, path in items.items():
        if not path.is_file():
            raise DataError(f"--gt: ground-truth file of agent {name} not found: {path}")
    return items


def _names(run: Run, gts: Mapping[str, GroundTruth], sequence: Optional[str]) -> tuple[str, Optional[str]]:
    """The table column and dataset of the run: a submap's sequence name, a fused run's scene."""
    specs = [g.spec for g in gts.values() if g.spec is not None]
    fused = run.layout == "fused"
    scenes = sorted({s.path.parent.name if fused and s.format == "replica_multiagent" else s.name for s in specs})
    datasets = sorted({s.dataset for s in specs if s.dataset})
    scene = sequence or ("+".join(scenes) if scenes else Path(Store(run.url).root).name)
    return scene, datasets[0] if len(datasets) == 1 else None


def _recon(run: Run, gts: Mapping[str, GroundTruth], icp: bool) -> tuple[Optional[dict], list[str]]:
    """The ``recon`` section (None when it cannot be computed) and notes on what was left out.

    Only the agents with points in ``map.ply`` count (a fused run's map holds the reference
    component); their keyframes' joint Sim(3) maps the map onto the ground truth before ICP.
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
        clouds[name] = keyframe_gt_cloud(g.sequence, g.trajectory, run.agents[name].keyframes.timestamps)
    if not in_map or len(clouds) != len(in_map):
        return None, notes
    T = joint_ate({n: (gts[n].trajectory, run.agents[n].keyframes) for n in in_map}, "sim3").T_align
    keep = np.ones(len(run.map_xyz), bool) if run.map_labels is None else \
        np.isin(run.map_labels, [names.index(n) for n in in_map])
    reference = voxel_downsample(np.concatenate(list(clouds.values())), RECON_VOXEL)
    merged = evaluate_reconstruction(run.map_xyz[keep], reference, T_align=T, icp=icp, voxel=RECON_VOXEL)
    out = {"merged": merged.to_dict()}
    if run.map_labels is not None and len(in_map) > 1:
        for name in in_map:
            pts = run.map_xyz[run.map_labels == names.index(name)]
            est = voxel_downsample(act(merged.T_est_to_gt, pts), RECON_VOXEL)
            out[name] = reconstruction_metrics(est, clouds[name], T_est_to_gt=merged.T_est_to_gt).to_dict()
    return out, notes


def _runtime(run: Run) -> Optional[dict]:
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


def _fmt(x: Optional[float], scale: float = 1.0, digits: int = 2) -> str:
    return "–" if x is None else f"{scale * x:.{digits}f}"


def recon_table(recon: Mapping[str, dict], agents: Sequence[str]) -> str:
    """Markdown table of the ``recon`` section: one row per map, distances in cm, ratios in %."""
    cols = [("Acc. [cm]", "accuracy", 100.0), ("Comp. [cm]", "completion", 100.0),
            ("Chamfer [cm]", "chamfer", 100.0), ("P@5cm [%]", "precision", 100.0),
            ("R@5cm [%]", "recall", 100.0), ("F@5cm [%]", "fscore", 100.0),
            ("Comp. ratio [%]", "completion_ratio", 1.0), ("ICP fitness", "icp_fitness", 1.0)]
    lines = ["| Map | " + " | ".join(c[0] for c in cols) + " |", "|---|" + "---|" * len(cols)]
    labels = {"merged": "All agents" if len(agents) > 1 else "Map"}
    labels.update({a: f"Agent {i + 1} ({a})" for i, a in enumerate(agents)})
    for key, rec in recon.items():
        lines.append(f"| {labels.get(key, key)} | " + " | ".join(_fmt(rec.get(c[1]), c[2]) for c in cols) + " |")
    return "\n".join(lines)


def run_markdown(doc: dict, baselines_file: Optional[Union[str, Path]] = BASELINES_FILE) -> str:
    """``table.md`` of one evaluation: the paper-shaped ATE tables, reconstruction and runtime.

    The keyframe table carries the published rows of ``baselines_file`` for the run's dataset
    (None: no baselines).
    """
    baselines = []
    if baselines_file is not None and doc.get("dataset"):
        baselines = load_baselines(baselines_file, dataset=doc["dataset"])
    agents = doc["agents"]
    parts = [f"# Evaluation of {doc['sequence']}" + (f" ({doc['dataset']})" if doc.get("dataset") else ""), "",
             f"Agents: {', '.join(f'Agent {i + 1} = {a}' for i, a in enumerate(agents))}.", ""]
    subsets = [s for s in ("keyframes", "frames") if s in doc["ate"]]
    for subset in subsets:
        parts += [ate_table([doc], subset, "sim3", "per_agent", baselines if subset == "keyframes" else ()), ""]
    if len(agents) > 1:
        for subset in subsets:
            parts += [ate_table([doc], subset, "sim3", "joint"), ""]
    parts += [ate_table([doc], subsets[-1], "se3", "per_agent"), ""]
    if doc.get("recon"):
        parts += ["Reconstruction (distances within 0.5 m; P/R/F within 5 cm).", "",
                  recon_table(doc["recon"], agents), ""]
    if doc.get("runtime"):
        parts += ["Runtime.", "", runtime_table(doc["runtime"]), ""]
        server = doc["runtime"].get("server")
        if server:
            stages = ", ".join(f"{k} {v['seconds']:.2f} s" for k, v in server["stages"].items())
            fps = doc["runtime"]["overall"].get("fps_pipeline")
            parts += [f"Server: {server['seconds']:.2f} s ({stages}); end to end, with the agents side by side "
                      f"and then the server: {_fmt(fps, digits=1)} FPS.", ""]
    notes = doc.get("run", {}).get("notes") or []
    if notes:
        parts += ["Notes:", "", *[f"- {n}" for n in notes], ""]
    return "\n".join(parts)


def _write_png(store: Store, rel: str, draw) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        path = draw(Path(tmp) / rel)
        store.write_bytes(rel, Path(path).read_bytes())
    return store.url_of(rel)


def evaluate_run(run: Union[str, Path], out: Optional[Union[str, Path]] = None,
                 gt: Union[Mapping[str, Union[str, Path]], Sequence[str], None] = None,
                 data_root: Optional[Union[str, Path]] = None, sequence: Optional[str] = None,
                 recon: bool = True, icp: bool = True, plots: bool = True,
                 baselines_file: Optional[Union[str, Path]] = BASELINES_FILE) -> RunEvaluation:
    """Evaluate a run folder and write ``eval.json``, ``table.md`` and the figures.

    Args:
        run: the run folder (submap or fused, a path or fsspec URL).
        out: output folder (default: the run folder).
        gt: ground-truth TUM files, agent name -> file, or a list of ``NAME=FILE`` / plain files
            in the run's agent order; overrides the sequences' poses.
        data_root: dataset root for registered sequences (``--data-root``).
        sequence: the column name in tables (default: a submap's sequence name; for a fused run
            the scene, i.e. the folder of the agents' ``replica_multiagent`` parts).
        recon: compute the reconstruction metrics (when the sequences have depth).
        icp: refine the map alignment with ICP.
        plots: write ``trajectories.png`` and ``map.png``.
        baselines_file: published rows printed in ``table.md`` (None: none).

    Raises:
        DataError: a missing or malformed run, or an agent whose ground truth cannot be found.
    """
    r = open_run(run)
    names = list(r.agents)
    gt_files = _gt_files(gt, names)
    gts = {n: locate_ground_truth(a, data_root, gt_files.get(n)) for n, a in r.agents.items()}
    ate = {"keyframes": evaluate_agents({n: (gts[n].trajectory, a.keyframes) for n, a in r.agents.items()})}
    if all(a.frames is not None for a in r.agents.values()):
        ate["frames"] = evaluate_agents({n: (gts[n].trajectory, a.frames) for n, a in r.agents.items()})
    notes = [f"left out {n}: {why}" for n, why in r.skipped.items()]
    components = (r.report or {}).get("components") or []
    if len(components) > 1:
        notes.append("the agents form separate components (each but the first in its own frame): "
                     + "; ".join(", ".join(map(str, c)) for c in components))
    notes += [f"agent {n}: {g.note}" for n, g in gts.items() if g.note]
    recon_doc = None
    if recon:
        recon_doc, recon_notes = _recon(r, gts, icp)
        notes += recon_notes
    scene, dataset = _names(r, gts, sequence)
    doc = make_eval(scene, ate, dataset=dataset, agents=names, recon=recon_doc, runtime=_runtime(r))
    doc["run"] = {"url": r.url, "layout": r.layout, "skipped": r.skipped, "notes": notes,
                  "ground_truth": {n: g.trajectory.name for n, g in gts.items()}}
    store = Store(run if out is None else out)
    files: dict[str, str] = {}
    if plots:
        subset = "frames" if "frames" in ate else "keyframes"
        pairs = {n: (gts[n].trajectory, a.frames if subset == "frames" else a.keyframes) for n, a in r.agents.items()}
        T = joint_ate(pairs, "sim3").T_align
        tracks = {f"Agent {i + 1} ({n})": (gts[n].trajectory.positions, act(T, est.positions))
                  for i, (n, (_, est)) in enumerate(pairs.items())}
        rmse = ate[subset]["joint"]["sim3"]["rmse"]
        title = f"{scene}: {subset}, one Sim(3) for all agents, ATE RMSE {100 * rmse:.2f} cm"
        files["trajectories"] = _write_png(store, TRAJECTORIES_PNG, lambda p: plot_trajectories(
            p, tracks, size=FIGURE_SIZE, title=title))
        if r.map_xyz is not None and len(r.map_xyz):
            labels = r.map_labels if r.map_labels is not None else np.zeros(len(r.map_xyz), np.int64)
            files["map"] = _write_png(store, MAP_PNG, lambda p: render_map(
                p, r.map_xyz, labels=labels, label_names=[f"Agent {i + 1} ({n})" for i, n in enumerate(names)],
                size=FIGURE_SIZE, title=f"{scene}: map coloured by agent"))
    table = run_markdown(doc, baselines_file)
    store.write_bytes(TABLE_MD, table.encode())
    files["table"] = store.url_of(TABLE_MD)
    store.write_bytes(EVAL_JSON, eval_bytes(doc))
    files["eval"] = store.url_of(EVAL_JSON)
    return RunEvaluation(doc, table, files)
