"""``table.md`` of one evaluated run: the paper-shaped ATE tables, the reconstruction and the runtime."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

from gtsam_mamd.eval.runtime import runtime_table
from gtsam_mamd.eval.tables import BASELINES_FILE, ate_table, load_baselines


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
