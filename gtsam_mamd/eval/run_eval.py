"""Evaluate a run folder: one agent's submap, or the server's fused folder (``gtsam-mamd eval``).

Run layouts (a local path or an fsspec URL), read by :func:`gtsam_mamd.server.format.open_run`:
one agent's **submap** (:mod:`gtsam_mamd.submap.format`), in its own frame, or the server's
**fused** folder (:mod:`gtsam_mamd.server.format`), in the global frame. A fused folder without a
report has no manifests, so its agents' ground truth must be given with ``gt``.

Ground truth (:mod:`.ground_truth`): each agent's sequence is re-opened from its manifest, or a
TUM file per agent given with ``gt``.

Measured (``eval.json``, :mod:`gtsam_mamd.eval.results`; metres and seconds):

- ``ate``: on keyframes and on all frames, per agent (Sim(3) and SE(3)) and jointly;
- ``recon``: where the sequences have depth, the whole map (``merged``) against the cloud of all
  agents' keyframe GT depth back-projected with GT poses, after the keyframes' joint Sim(3) and
  ICP; in a fused run with per-point agent labels also each agent's points against its own
  keyframes' cloud, under the same transform;
- ``runtime``: FPS per agent and overall and the per-stage split, from the manifests and the
  report.

Loading is :mod:`.ground_truth`, computing :mod:`.run_metrics` (and :mod:`.ate`, :mod:`.recon`),
writing the Markdown :mod:`.run_report`; this module puts them together. Written atomically (:class:`~gtsam_mamd.submap.store.Store`) to the output folder, by default
the run folder: ``eval.json``, ``table.md``, ``trajectories.png`` and ``map.png``.
"""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import numpy as np

from factors.sim3 import act
from gtsam_mamd.eval.ate import evaluate_agents, joint_ate
from gtsam_mamd.eval.ground_truth import GroundTruth, ground_truths, keyframe_gt_cloud, locate_ground_truth
from gtsam_mamd.eval.plots import plot_trajectories, render_map
from gtsam_mamd.eval.recon import ReconProtocol
from gtsam_mamd.eval.results import eval_bytes, make_eval
from gtsam_mamd.eval.run_metrics import keyframe_alignment, recon_section, runtime_section, scene_names
from gtsam_mamd.eval.run_report import recon_table, run_markdown
from gtsam_mamd.eval.tables import BASELINES_FILE
from gtsam_mamd.server.format import Run, RunAgent, open_run
from gtsam_mamd.submap.store import Store

__all__ = ["GroundTruth", "Run", "RunAgent", "RunEvaluation", "evaluate_run", "ground_truths", "keyframe_alignment",
           "keyframe_gt_cloud", "locate_ground_truth", "open_run", "recon_table", "run_markdown"]

EVAL_JSON = "eval.json"
TABLE_MD = "table.md"
TRAJECTORIES_PNG = "trajectories.png"
MAP_PNG = "map.png"
#: Pixel size (width, height) of both figures.
FIGURE_SIZE = (1200, 900)


@dataclass
class RunEvaluation:
    """What :func:`evaluate_run` computed and wrote: the document, the Markdown and the output URLs."""

    doc: dict
    table: str
    files: dict[str, str]


def _write_png(store: Store, rel: str, draw) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        path = draw(Path(tmp) / rel)
        store.write_bytes(rel, Path(path).read_bytes())
    return store.url_of(rel)


def evaluate_run(run: Union[str, Path], out: Optional[Union[str, Path]] = None,
                 gt: Union[Mapping[str, Union[str, Path]], Sequence[str], None] = None,
                 data_root: Optional[Union[str, Path]] = None, sequence: Optional[str] = None,
                 recon: bool = True, icp: bool = True, plots: bool = True,
                 baselines_file: Optional[Union[str, Path]] = BASELINES_FILE,
                 protocol: ReconProtocol = ReconProtocol()) -> RunEvaluation:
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
        protocol: the reconstruction conventions (the paper's by default, see docs/fidelity.md).

    Raises:
        DataError: a missing or malformed run, or an agent whose ground truth cannot be found.
    """
    r = open_run(run)
    names = list(r.agents)
    gts = ground_truths(r, data_root, gt)
    ate = {}
    if all(len(a.keyframes.timestamps) for a in r.agents.values()):  # a localisation run has no keyframes
        ate["keyframes"] = evaluate_agents({n: (gts[n].trajectory, a.keyframes) for n, a in r.agents.items()})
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
        recon_doc, recon_notes = recon_section(r, gts, icp, protocol)
        notes += recon_notes
    scene, dataset = scene_names(r, gts, sequence)
    doc = make_eval(scene, ate, dataset=dataset, agents=names, recon=recon_doc, runtime=runtime_section(r))
    doc["run"] = {"url": r.url, "layout": r.layout, "skipped": r.skipped, "notes": notes,
                  "ground_truth": {n: g.trajectory.name for n, g in gts.items()},
                  "recon_protocol": dataclasses.asdict(protocol) if recon else None}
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
