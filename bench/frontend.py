"""Per-stage time per frame of the non-network frontend: matching, refinement, tracking, fusion.

Frames of the synthetic room (one agent) are tracked against keyframe 0 by
:class:`~gtsam_mamd.frontend.tracking.FrameTracker` with the ``simulated`` prior, whose own cost
stands in for the network and is excluded. The tracker's ``matching`` stage is then split into
the projective LM (ray image, per-pixel LM, distance check) and the descriptor refinement by
timing those functions on the same pairs, side by side.

Memory-bandwidth check: every aten op run in a stage is counted (a dispatch mode) with the bytes
of its inputs and outputs (for gathers, ``index_select`` / ``grid_sample``, the gathered elements
rather than the whole source), i.e. the traffic of eager torch, where every intermediate is
materialised. Times are the best frame of each stage (the machine is shared, so the median is
noisier). Bytes over time give each stage's achieved GB/s, compared with a large
``Tensor.copy_`` (read + write) on this machine.

    python bench/frontend.py [--quick] [--size 512x384] [--frames 10] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402
from factors.sim3 import psi  # noqa: E402
from gtsam_mamd.config import load_config  # noqa: E402
from gtsam_mamd.data.frame import Frame  # noqa: E402
from gtsam_mamd.data.synth import SynthParams, build_scene, parse_size  # noqa: E402
from gtsam_mamd.frontend.fusion import CanonicalPointmap  # noqa: E402
from gtsam_mamd.frontend.keyframes import Keyframe  # noqa: E402
from gtsam_mamd.frontend.matching import (check_distance, index_to_pixel, project_rays, ray_image,  # noqa: E402
                                          refine_matches)
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.frontend.tracking import FrameTracker  # noqa: E402
from gtsam_mamd.prior.simulated import SimulatedPrior  # noqa: E402
from gtsam_mamd.timing import StageTimer  # noqa: E402

GATHERS = ("index_select", "grid_sampler", "gather", "index.Tensor")
STAGES = ("matching", "refinement", "tracking", "fusion")


class ByteCounter(TorchDispatchMode):
    """Sums the bytes each aten op reads and writes, per label (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__()
        self.label = "other"
        self.bytes: dict[str, float] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        if func.is_view:
            return out  # no data moves
        outs = [t for t in tree_flatten(out)[0] if isinstance(t, torch.Tensor)]
        ins = [t for t in tree_flatten((args, kwargs or {}))[0] if isinstance(t, torch.Tensor)]
        out_bytes = sum(t.numel() * t.element_size() for t in outs)
        name = str(func)
        if any(g in name for g in GATHERS):
            # the gathered source elements (as many as the output's), plus the index/grid tensors
            in_bytes = out_bytes * (4 if "grid_sampler" in name else 1) + sum(
                t.numel() * t.element_size() for t in ins[1:])
        else:
            in_bytes = sum(t.numel() * t.element_size() for t in ins)
        self.bytes[self.label] = self.bytes.get(self.label, 0.0) + in_bytes + out_bytes
        return out


class LabelTimer(StageTimer):
    """A StageTimer that also labels the byte counter with the current stage."""

    def __init__(self, counter: ByteCounter | None = None):
        super().__init__()
        self.counter = counter

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        if self.counter is not None:
            self.counter.label = name
        with super().stage(name):
            yield


def copy_bandwidth(mbytes: int = 256, repeats: int = 5) -> float:
    """GB/s of ``dst.copy_(src)`` on a ``mbytes`` float32 tensor, counting read + write."""
    src = torch.ones(mbytes * 2**20 // 4)
    dst = torch.empty_like(src)
    dst.copy_(src)
    best = min(_timed(lambda: dst.copy_(src)) for _ in range(repeats))
    return 2 * src.numel() * 4 / best / 1e9


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def render_frames(size: tuple[int, int], n: int) -> list[Frame]:
    """Frames 0..n of agent 0 of a 300-frame synthetic room (about 1.8 cm between frames)."""
    scene = build_scene(SynthParams(agents=1, frames=300, width=size[0], height=size[1], seed=0))
    renderer = scene.renderer()
    frames = []
    for i in range(n + 1):
        rgb, depth = renderer.render(scene.poses[0][i])
        frames.append(Frame(i, i / 30.0, rgb, scene.camera, depth, scene.poses[0][i], source=f"bench/{i}"))
    return frames


def lm_part(pred, cfg, idx_init):
    """Ray image, per-pixel LM and distance check (``match`` before refinement)."""
    X11, X21 = pred.X_ii[None], pred.X_ji[None]
    H, W = X11.shape[1:3]
    rays = ray_image(X11)
    targets = psi(X21.reshape(1, H * W, 3))
    p, converged = project_rays(rays, targets, index_to_pixel(idx_init, W), cfg.max_iter, cfg.lambda_init,
                                cfg.convergence_thresh)
    p1 = p.long()
    return p1, converged & check_distance(X11, X21, p1, cfg.dist_thresh)


def run(frames: list[Frame], counter: ByteCounter | None = None) -> dict[str, list[float]]:
    """Track frames 1.. against keyframe 0; per-frame seconds of each stage (lists over frames)."""
    cfg = load_config()
    prior = SimulatedPrior("cpu", seed=0)
    X, C = prior.mono(frames[0])
    kf = Keyframe(0, frames[0], frames[0].T_wc_gt.copy(), CanonicalPointmap.first(X, C))
    timer = LabelTimer(counter)
    tracker = FrameTracker(prior, cfg.tracking, cfg.matching, ResidualModel(cfg.use_calib), timer)
    T_guess = kf.T_wc
    H, W = frames[0].shape
    out: dict[str, list[float]] = {k: [] for k in ("wall", "prior", "match_total", "tracking", "fusion", "matching",
                                                   "refinement")}
    for f in frames[1:]:
        idx_init = tracker.idx_init if tracker.idx_init is not None else torch.arange(H * W)[None]
        before = dict(timer.seconds)
        t0 = time.perf_counter()
        res = tracker.track(f, kf, T_guess)
        out["wall"].append(time.perf_counter() - t0)
        if not res.ok:
            raise RuntimeError(f"frame {f.index}: tracking lost ({res.reason})")
        T_guess = res.T_wf
        # the same matching call, split into its two parts (the prior is deterministic)
        pred = prior.pair(f, kf.frame)
        with timer.stage("matching-lm"):
            p1, _ = lm_part(pred, cfg.matching, idx_init)
        with timer.stage("matching-refine"):
            refine_matches(pred.D_ii[None], pred.D_ji[None], p1, cfg.matching.radius, cfg.matching.dilation_max)
        for key, stage in (("prior", "prior"), ("match_total", "matching"), ("tracking", "tracking"),
                           ("fusion", "fusion"), ("matching", "matching-lm"), ("refinement", "matching-refine")):
            out[key].append(timer.seconds[stage] - before.get(stage, 0.0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="160x120, 4 frames")
    ap.add_argument("--size", default="512x384", help="WxH (default 512x384)")
    ap.add_argument("--frames", type=int, default=10, help="tracked frames (default 10)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: as started)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    size, n = ((160, 120), 4) if args.quick else (parse_size(args.size), args.frames)
    info = print_machine()
    frames = render_frames(size, n)
    run(frames[:2])  # warm-up: allocator, first-call costs
    r = run(frames)
    bw = copy_bandwidth(64 if args.quick else 256)
    counter = ByteCounter()
    with counter:
        run(frames[:2], counter)  # one tracked frame, counted
    b = counter.bytes
    traffic = {"matching": b.get("matching-lm", 0.0), "refinement": b.get("matching-refine", 0.0),
               "tracking": b.get("tracking", 0.0), "fusion": b.get("fusion", 0.0)}
    best = {k: float(np.min(v)) for k, v in r.items()}
    per = {k: best[k] for k in STAGES}
    wall = np.array(r["wall"]) - np.array(r["prior"])
    non_network = float(np.min(wall))
    other = float(np.min(wall - np.array(r["match_total"]) - np.array(r["tracking"]) - np.array(r["fusion"])))
    W, H = size
    print(f"\nfrontend, {W}x{H}, {n} frames tracked against keyframe 0, simulated prior (excluded), "
          f"torch threads {torch.get_num_threads()}")
    print(f"copy bandwidth (read + write): {bw:.1f} GB/s; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores; best frame per stage (shared machine)")
    print(f"{'stage':14s}{'ms/frame':>10s}{'share':>8s}{'MB/frame':>10s}{'GB/s':>8s}{'of copy':>9s}")
    for k in STAGES:
        gbs = traffic[k] / (per[k] or float("nan")) / 1e9
        print(f"{k:14s}{per[k] * 1e3:10.1f}{per[k] / non_network:8.1%}{traffic[k] / 1e6:10.1f}{gbs:8.2f}"
              f"{gbs / bw:9.1%}")
    print(f"{'other':14s}{other * 1e3:10.1f}{other / non_network:8.1%}")
    print(f"{'total':14s}{non_network * 1e3:10.1f}   -> {1 / non_network:.1f} frames/s without the network "
          f"(goal 10)")
    print(f"(tracker's own matching stage {best['match_total'] * 1e3:.1f} ms/frame vs matching + refinement "
          f"timed apart {(per['matching'] + per['refinement']) * 1e3:.1f} ms/frame)")
    bottleneck = max(STAGES, key=lambda k: per[k])
    print(json.dumps({"bench": "frontend", "size": f"{W}x{H}", "frames": n, "threads": torch.get_num_threads(),
                      "cpu": info["cpu"], **{f"{k}_ms": round(per[k] * 1e3, 2) for k in STAGES},
                      "other_ms": round(other * 1e3, 2), "total_ms": round(non_network * 1e3, 2),
                      "fps_without_network": round(1 / non_network, 2), "bottleneck": bottleneck,
                      "bottleneck_gb_per_s": round(traffic[bottleneck] / per[bottleneck] / 1e9, 2),
                      "copy_gb_per_s": round(bw, 2), "load_average": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
