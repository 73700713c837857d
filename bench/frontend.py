"""Per-stage time per frame of the non-network frontend: matching, refinement, tracking, fusion,
for the compiled CPU kernels (numba, :mod:`gtsam_mamd.kernels`) and the torch path side by side.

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

Both backends track the same frames in one run, alternating frame by frame (``kernels.backend``
``torch`` vs ``auto``), so that the load of a shared machine hits both alike; the table gives
their ratio per stage. Without numba only the torch path runs.

The time between those stages is itemised too: the match weights and masks (``weights``), the
keyframe test with the frame's points moved for fusion (``keyframe``), and the rest (``other``).

Each stage is also set against its work (LM pixel-iterations, candidate scores, Gauss-Newton
match-iterations, map pixels: :func:`work`), as ns per unit, the GB/s of the bytes each unit
must read and the operations per second it does, and the run is repeated with
``OMP_WAIT_POLICY`` active and passive (:func:`omp_check`).
The last line is one JSON object of the headline figures.

    python bench/frontend.py [--quick] [--size 512x384] [--frames 10] [--threads N] [--no-omp-check]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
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
from gtsam_mamd import kernels  # noqa: E402
from factors.sim3 import psi  # noqa: E402
from gtsam_mamd.config import load_config  # noqa: E402
from gtsam_mamd.data.frame import Frame  # noqa: E402
from gtsam_mamd.data.synth import SynthParams, build_scene, parse_size  # noqa: E402
from gtsam_mamd.frontend.fusion import CanonicalPointmap  # noqa: E402
from gtsam_mamd.frontend.keyframes import Keyframe  # noqa: E402
from gtsam_mamd.frontend.matching import (check_distance, index_to_pixel, project_rays, ray_image,  # noqa: E402
                                          refine_matches)
from gtsam_mamd.frontend.residual import ResidualModel  # noqa: E402
from gtsam_mamd.frontend.tracking import FrameTracker  # noqa: E402
from gtsam_mamd.prior.simulated import SimulatedPrior  # noqa: E402
from gtsam_mamd.timing import StageTimer  # noqa: E402

GATHERS = ("index_select", "grid_sampler", "gather", "index.Tensor")
STAGES = ("matching", "refinement", "tracking", "fusion")
#: The tracker's stages between those: the match weights and masks (``weights``), and the keyframe
#: test with the frame's points moved for fusion (``keyframe``); ``other`` is what remains.
REST = ("weights", "keyframe")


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


class Session:
    """One backend tracking frames 1.. against keyframe 0, a frame per :meth:`step`."""

    def __init__(self, frames: list[Frame], backend: str, counter: ByteCounter | None = None):
        self.cfg = load_config(overrides=(f"kernels.backend={backend}",))
        self.backend = backend
        self.prior = SimulatedPrior("cpu", seed=0)
        X, C = self.prior.mono(frames[0])
        self.kf = Keyframe(0, frames[0], frames[0].T_wc_gt.copy(), CanonicalPointmap.first(X, C))
        self.timer = LabelTimer(counter)
        self.tracker = FrameTracker(self.prior, self.cfg.tracking, self.cfg.matching,
                                    ResidualModel(self.cfg.use_calib), self.timer)
        self.T_guess = self.kf.T_wc
        self.H, self.W = frames[0].shape
        self.out: dict[str, list[float]] = {k: [] for k in ("wall", "prior", "match_total", "tracking", "fusion",
                                                            "weights", "keyframe", "matching", "refinement",
                                                            "iterations")}

    def step(self, f: Frame) -> None:
        """Track frame f and time matching's two parts apart on the same pair."""
        cfg, timer, tracker = self.cfg, self.timer, self.tracker
        with kernels.backend(self.backend):
            idx_init = tracker.idx_init if tracker.idx_init is not None else torch.arange(self.H * self.W)[None]
            before = dict(timer.seconds)
            t0 = time.perf_counter()
            res = tracker.track(f, self.kf, self.T_guess)
            self.out["wall"].append(time.perf_counter() - t0)
            if not res.ok:
                raise RuntimeError(f"frame {f.index} ({self.backend}): tracking lost ({res.reason})")
            self.T_guess = res.T_wf
            self.out["iterations"].append(float(res.iterations))
            # the same matching call, split into its two parts (the prior is deterministic)
            pred = self.prior.pair(f, self.kf.frame)
            with timer.stage("matching-lm"):
                p1, _ = lm_part(pred, cfg.matching, idx_init)
            with timer.stage("matching-refine"):
                refine_matches(pred.D_ii[None], pred.D_ji[None], p1, cfg.matching.radius, cfg.matching.dilation_max)
        for key, stage in (("prior", "prior"), ("match_total", "matching"), ("tracking", "tracking"),
                           ("fusion", "fusion"), ("weights", "weights"), ("keyframe", "keyframe test"),
                           ("matching", "matching-lm"), ("refinement", "matching-refine")):
            self.out[key].append(timer.seconds[stage] - before.get(stage, 0.0))


def run(frames: list[Frame], backends: tuple[str, ...], counter: ByteCounter | None = None
        ) -> dict[str, dict[str, list[float]]]:
    """Per-frame seconds of each stage (lists over frames) per backend, the backends alternating."""
    sessions = [Session(frames, b, counter) for b in backends]
    for f in frames[1:]:
        for s in sessions:
            s.step(f)
    return {s.backend: s.out for s in sessions}


def summary(r: dict[str, list[float]]) -> dict[str, float]:
    """Best frame per stage, the non-network total and the rest ("other"), in seconds; the mean
    Gauss-Newton iterations per frame, and the tracking time per iteration of the best frame."""
    best = {k: float(np.min(v)) for k, v in r.items() if k != "iterations"}
    best["iterations"] = float(np.mean(r["iterations"]))
    best["tracking_per_iteration"] = float(np.min(np.array(r["tracking"]) / np.maximum(r["iterations"], 1)))
    wall = np.array(r["wall"]) - np.array(r["prior"])
    best["total"] = float(np.min(wall))
    best["other"] = float(np.min(wall - sum(np.array(r[k]) for k in ("match_total", "tracking", "fusion") + REST)))
    return best


def work(W: int, H: int, iterations: float) -> dict[str, tuple[float, str, float, float]]:
    """Per stage and frame: (units of work, unit, bytes each unit reads at least, arithmetic
    operations each unit does), the limits a stage's time is measured against (see
    docs/benchmarks.md's design notes). Operations are counted from the kernels' source, a
    multiply-add as two.

    matching: pixel-iterations of the LM, each a bilinear sample of 4 x 9 float32 (144 B; about
    135 flops with the normalisation and the 2x2 step); refinement: candidate scores, each one
    64-byte int16 row (32 integer multiply-adds); tracking: match-iterations (12 B of float32 point
    and 16 B of weights; about 370 float64 flops: the residual, four components' 3x3 moments and
    one match's blocks of the Gram); fusion: pixels of the canonical map, read and written (32 B;
    about 20 flops of the confidence-weighted mean).
    """
    cfg = load_config().matching
    N = W * H
    return {"matching": (N * (cfg.max_iter + 1), "pixel-iteration", 144.0, 135.0),
            "refinement": (N * cfg.dilation_max * (2 * cfg.radius + 1) ** 2, "candidate", 64.0, 64.0),
            "tracking": (N * max(iterations, 1.0), "match-iteration", 28.0, 370.0),
            "fusion": (float(N), "pixel", 32.0, 20.0)}


def omp_check(args: argparse.Namespace) -> dict[str, float]:
    """Compiled total ms per frame with libgomp's threads spinning (``OMP_WAIT_POLICY=active``)
    and sleeping (``passive``) between torch ops, each in a fresh process: whether torch's idle
    OpenMP threads take cores from numba's workers."""
    out = {}
    for policy in ("active", "passive"):
        cmd = [sys.executable, __file__, "--size", f"{args.size}", "--frames", str(args.frames), "--no-omp-check"]
        cmd += ["--quick"] if args.quick else []
        env = dict(os.environ, OMP_WAIT_POLICY=policy.upper())
        line = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
        out[policy] = json.loads(line)["total_ms"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="160x120, 4 frames")
    ap.add_argument("--size", default="512x384", help="WxH (default 512x384)")
    ap.add_argument("--frames", type=int, default=10, help="tracked frames (default 10)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: as started)")
    ap.add_argument("--no-omp-check", action="store_true",
                    help="skip the OMP_WAIT_POLICY=active/passive reruns (two more processes)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    size, n = ((160, 120), 4) if args.quick else (parse_size(args.size), args.frames)
    info = print_machine()
    frames = render_frames(size, n)
    backends = ("torch", "auto") if kernels.NUMBA_AVAILABLE else ("torch",)
    run(frames[:2], backends)  # warm-up: allocator, first-call costs, numba's compile or cache load
    r = {b: summary(v) for b, v in run(frames, backends).items()}
    bw = copy_bandwidth(64 if args.quick else 256)
    counter = ByteCounter()
    with counter:
        run(frames[:2], ("torch",), counter)  # one tracked frame of the torch path, counted
    b = counter.bytes
    traffic = {"matching": b.get("matching-lm", 0.0), "refinement": b.get("matching-refine", 0.0),
               "tracking": b.get("tracking", 0.0), "fusion": b.get("fusion", 0.0)}
    t = r["torch"]
    c = r.get("auto", t)
    W, H = size
    units = work(W, H, c["iterations"])
    print(f"\nfrontend, {W}x{H}, {n} frames tracked against keyframe 0, simulated prior (excluded), "
          f"torch threads {torch.get_num_threads()}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}")
    print(f"copy bandwidth (read + write): {bw:.1f} GB/s; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores; best frame per stage (shared machine), backends alternating frame by frame")
    if "auto" not in r:
        print("numba is not installed (pip install gtsam-mamd[fast]): the compiled columns repeat the torch path")
    print(f"{'stage':14s}{'torch ms':>10s}{'compiled':>10s}{'speed-up':>10s}{'torch MB':>10s}{'torch GB/s':>12s}"
          f"{'of copy':>9s}   compiled against its work")
    for k in STAGES + REST + ("other", "total"):
        line = f"{k:14s}{t[k] * 1e3:10.1f}{c[k] * 1e3:10.1f}{t[k] / c[k]:9.1f}x"
        if k in traffic:
            gbs = traffic[k] / (t[k] or float("nan")) / 1e9
            line += f"{traffic[k] / 1e6:10.1f}{gbs:12.2f}{gbs / bw:9.1%}"
            count, unit, nbytes, ops = units[k]
            line += (f"   {count / 1e6:.2f} M {unit}s, {c[k] / count * 1e9:.2f} ns each per frame "
                     f"({count * nbytes / c[k] / 1e9:.1f} GB/s of their {nbytes:.0f} B, "
                     f"{count * ops / c[k] / 1e9:.1f} G op/s of their {ops:.0f})")
        print(line)
    print(f"tracking: {c['iterations']:.1f} Gauss-Newton iterations per frame, compiled "
          f"{c['tracking_per_iteration'] * 1e3:.2f} ms per iteration (torch {t['tracking_per_iteration'] * 1e3:.2f})")
    print(f"frames/s without the network: torch {1 / t['total']:.2f}, compiled {1 / c['total']:.2f} (goal 10)")
    print(f"(tracker's own matching stage, compiled {c['match_total'] * 1e3:.1f} ms/frame vs matching + refinement "
          f"timed apart {(c['matching'] + c['refinement']) * 1e3:.1f} ms/frame)")
    omp = {} if args.no_omp_check or "auto" not in r else omp_check(args)
    if omp:
        print(f"OMP_WAIT_POLICY: compiled total {omp['active']:.1f} ms/frame with libgomp spinning (active), "
              f"{omp['passive']:.1f} ms sleeping (passive), each in a fresh process")
    bottleneck = max(STAGES, key=lambda k: c[k])
    print(json.dumps({"bench": "frontend", "size": f"{W}x{H}", "frames": n, "threads": torch.get_num_threads(),
                      "cpu": info["cpu"], "compiled": "auto" in r,
                      **{f"{k}_ms": round(c[k] * 1e3, 2) for k in STAGES + REST + ("other", "total")},
                      **{f"torch_{k}_ms": round(t[k] * 1e3, 2) for k in STAGES + ("total",)},
                      **{f"speedup_{k}": round(t[k] / c[k], 2) for k in STAGES + ("total",)},
                      **{f"{k}_ns_per_{units[k][1].replace('-', '_')}": round(c[k] / units[k][0] * 1e9, 3)
                         for k in STAGES},
                      "tracking_iterations": round(c["iterations"], 2),
                      "tracking_ms_per_iteration": round(c["tracking_per_iteration"] * 1e3, 3),
                      "fps_without_network": round(1 / c["total"], 2),
                      "torch_fps_without_network": round(1 / t["total"], 2), "bottleneck": bottleneck,
                      "torch_gb_per_s": {k: round(traffic[k] / t[k] / 1e9, 2) for k in STAGES},
                      "copy_gb_per_s": round(bw, 2), "omp_wait_policy_total_ms": omp,
                      "load_average": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
