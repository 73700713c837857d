"""``gtsam-mamd demo``: the whole system on this machine, with nothing downloaded.

It renders the synthetic 3-agent room (cached under the data root), runs the three agents in
parallel processes, fuses their submaps on the server, evaluates against the renderer's ground
truth and checks the result against fixed thresholds. The prior is the best one available:
``mast3r`` when a checkpoint is configured, else ``rgbd`` (the renderer's depth), and the demo
says which it used.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from gtsam_mamd.config import prior_overrides
from gtsam_mamd.data.registry import find_data_root
from gtsam_mamd.pipeline.jobs import RunOptions
from gtsam_mamd.pipeline.run import PipelineResult, run_pipeline
from gtsam_mamd.submap.store import Store


@dataclass(frozen=True)
class DemoSize:
    """The rendered scene and the network resolution of one demo size."""

    size: tuple[int, int]
    frames: int
    img_size: int
    #: Largest acceptable ATE RMSE of any agent after the joint Sim(3) alignment, metres.
    max_joint_ate: float


#: The rgbd prior's dense alignment needs small inter-frame motion: each agent's path is about 5 m,
#: so 120 frames or more (under 5 cm a step).
SIZES = {"default": DemoSize((256, 192), 200, 256, 0.03), "quick": DemoSize((128, 96), 120, 128, 0.05)}
#: The keyframe graphs use every second pixel on the CPU (the GPU default is every pixel).
CPU_OVERRIDES = ("local_opt.pixel_stride=2",)
AGENTS = 3


def choose_prior(prior: Optional[str], checkpoint: Optional[str]) -> tuple[str, str]:
    """The prior to use and why: the one asked for, else mast3r with a checkpoint, else rgbd."""
    if prior is not None:
        return prior, "as requested"
    if checkpoint or os.environ.get("MAST3R_CHECKPOINT"):
        return "mast3r", "a MASt3R checkpoint is configured"
    return "rgbd", "no MASt3R checkpoint configured (pass --checkpoint or set MAST3R_CHECKPOINT to use mast3r)"


def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()


def demo_scene(data_root: Path, quick: bool) -> list[Path]:
    """Render (or reuse) the demo scene; returns the agents' sequence folders."""
    from gtsam_mamd.data.synth import generate_scene

    s = SIZES["quick" if quick else "default"]
    name = f"demo_room_{s.size[0]}x{s.size[1]}_{s.frames}"
    scene = generate_scene(data_root / "SynthMultiagent", scene=name, agents=AGENTS, frames=s.frames, size=s.size,
                           seed=0)
    return [scene / f"{name}_part{k}" for k in range(1, AGENTS + 1)]


def checks(eval_doc: dict, quick: bool) -> list[tuple[str, bool, str]]:
    """The demo's pass/fail checks on an ``eval.json`` document: (name, passed, detail)."""
    s = SIZES["quick" if quick else "default"]
    ate = eval_doc["ate"]["frames" if "frames" in eval_doc["ate"] else "keyframes"]
    joint = ate["joint"]["sim3"]
    worst = max(float(a["rmse"]) for a in joint["per_agent"].values())
    out = [("ATE of every agent, one Sim(3) for all", worst <= s.max_joint_ate,
            f"worst {100 * worst:.2f} cm <= {100 * s.max_joint_ate:.0f} cm")]
    out.append(("all agents fused", len(ate["per_agent"]) == AGENTS, f"{len(ate['per_agent'])} of {AGENTS}"))
    return out


def run_demo(out: str, quick: bool = False, prior: Optional[str] = None, checkpoint: Optional[str] = None,
             data_root: Optional[str] = None, workers: Optional[int] = None, device: Optional[str] = None,
             log=print) -> tuple[PipelineResult, list[tuple[str, bool, str]]]:
    """Render, run, fuse and evaluate; returns the pipeline result and the checks."""
    name, why = choose_prior(prior, checkpoint)
    log(f"demo: prior '{name}' ({why})")
    root = Path(data_root) if data_root else find_data_root(None)[0]
    seqs = demo_scene(root, quick)
    s = SIZES["quick" if quick else "default"]
    log(f"demo: {AGENTS} agents x {s.frames} frames at {s.size[0]}x{s.size[1]} from {seqs[0].parent}")
    cpu = (device or ("cuda" if _cuda() else "cpu")) == "cpu"
    overrides = (f"dataset.img_size={s.img_size}",) + (CPU_OVERRIDES if cpu else ())
    opts = RunOptions(overrides=overrides + prior_overrides(name, checkpoint, device), data_root=str(root))
    res = run_pipeline([str(p) for p in seqs], out, opts, workers=workers, fmt="replica_multiagent")
    doc = json.loads(Store(res.fused).read_bytes("eval.json")) if res.fused else None
    return res, (checks(doc, quick) if doc else [("fusion", False, "no fused map")])
