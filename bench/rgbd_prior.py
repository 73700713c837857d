"""The rgbd prior's cost per tracked frame on the real HoloLens clip, the tracker's settings side by side.

Frames of ``holo_agent1`` are tracked by :class:`~gtsam_mamd.frontend.tracking.FrameTracker` against a
keyframe every ``--kf-every`` frames (its map the keyframe's own measured pointmap, never fused, so
that every path sees the same inputs), from the constant-velocity guess of the ground truth. Three
paths track each frame in turn, so that the load of a shared machine hits them alike:

- ``old``: up to four re-association rounds (``tracking.reassoc_iters: 4``, the previous default),
  each asking the prior to align the pair again from the solved pose, and each frame's
  measurements (depth masks, points, grey levels, the Open3D image) made once per ``pair`` call:
  a lower bound of the prior before its per-frame cache, which made them once per pose hypothesis;
- ``cached``: the same rounds, the measurements cached per frame;
- ``new``: the default, one round (``tracking.reassoc_iters: 1``), the measurements cached.

Per path and tracked frame: the prior's mean ms, then the median ms of each stage (a shared
machine preempts some frames): the prior, split into the frames' measurements, Open3D's dense
alignment, the consistency scores, the feature registration (SIFT and RANSAC, tried when the
aligned guess is confirmed by less than ``dense.good_consistency``; nested stages count in both)
and the prediction, and the tracker's matching and solve; the rounds; and the pose error of each
path against the ground truth and against ``old``. The last line is one JSON object of the
headline figures.

    python bench/rgbd_prior.py [--quick] [--frames N] [--kf-every K]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.real import holo_setup  # noqa: E402

PATHS = ("old", "cached", "new")
#: ``tracking.reassoc_iters`` of each path.
ROUNDS = {"old": 4, "cached": 4, "new": 1}
#: The prior's own stages, timed by wrapping its methods (``measured`` includes its cache hits).
PRIOR_STAGES = {"measured": "measure", "refine": "dense", "consistency": "consistency", "_predict": "predict",
                "register": "register"}


def timed(fn: Callable, timer, label: str) -> Callable:
    """``fn`` timed under ``label`` of ``timer``."""
    def wrapper(*args, **kwargs):
        with timer.stage(label):
            return fn(*args, **kwargs)
    return wrapper


def make_path(name: str, cfg, kf_frame):
    """A tracker with its own prior, timer and keyframe for one path."""
    from dataclasses import replace

    from gtsam_mamd.frontend.fusion import CanonicalPointmap
    from gtsam_mamd.frontend.keyframes import Keyframe
    from gtsam_mamd.frontend.residual import ResidualModel
    from gtsam_mamd.frontend.tracking import FrameTracker
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.prior.rgbd.measured import MeasuredCache
    from gtsam_mamd.timing import StageTimer

    prior = make_prior(cfg, device="cpu")
    timer = StageTimer()
    for method, label in PRIOR_STAGES.items():
        setattr(prior, method, timed(getattr(prior, method), timer, label))
    if name == "old":
        call = prior.pair

        def fresh(*args, **kwargs):
            prior._measured = MeasuredCache(prior.noise, prior.device)
            return call(*args, **kwargs)
        prior.pair = fresh
    tracking = replace(cfg.tracking, reassoc_iters=ROUNDS[name])
    tracker = FrameTracker(prior, tracking, cfg.matching, ResidualModel.resolve(cfg, prior), timer)
    X, C = prior.mono(kf_frame)
    return tracker, Keyframe(0, kf_frame, kf_frame.T_wc_gt.copy(), CanonicalPointmap.first(X, C))


def pose_error(T: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation degrees) of the pose T (4, 4) against G."""
    from factors import sim3

    return 1e3 * float(np.linalg.norm(sim3.relative(G, T)[:3, 3])), float(np.degrees(sim3.rotation_angle(G, T)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="img_size 160 and 24 frames")
    ap.add_argument("--frames", type=int, default=None, help="frames of the clip (default 100, quick 24)")
    ap.add_argument("--kf-every", type=int, default=3, help="a keyframe every K frames (the agent makes 30 in 100)")
    args = ap.parse_args()
    from factors import sim3
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.preprocess import network_frames
    from gtsam_mamd.data.registry import open_sequence, resolve_sequence

    info, size, base = holo_setup(args.quick)
    n_frames = args.frames or (24 if args.quick else 100)
    cfg = load_config(overrides=base)
    frames = []
    for f, _ in network_frames(open_sequence(resolve_sequence("holo_agent1"), cfg.dataset), cfg):
        frames.append(f)
        if len(frames) >= n_frames:
            break
    H, W = frames[0].shape
    print(f"holo_agent1, {len(frames)} frames at {W}x{H}, a keyframe every {args.kf_every}, load average "
          f"{os.getloadavg()[0]:.2f}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')} (libgomp's "
          f"spinning threads, numba's among them, slow every stage of a loaded 2-core machine; see bench/frontend.py)")

    rows = {p: {"ms": [], "rounds": [], "err": [], "T": []} for p in PATHS}
    stages = ("prior", "measure", "dense", "consistency", "register", "predict", "matching", "tracking")
    paths = {}
    for f in frames:
        if f.index % args.kf_every == 0:
            paths = {p: make_path(p, cfg, f) for p in PATHS}
            continue
        prev = frames[f.index - 1].T_wc_gt
        before = frames[f.index - 2].T_wc_gt if f.index % args.kf_every > 1 else prev
        guess = prev @ sim3.relative(before, prev)
        for p, (tracker, kf) in paths.items():
            before_s = {k: tracker.timer.seconds.get(k, 0.0) for k in stages}
            before_c = tracker.timer.calls.get("prior", 0)
            t0 = time.perf_counter()
            res = tracker.track(f, kf, guess, fuse=False)
            wall = time.perf_counter() - t0
            if not res.ok:
                raise RuntimeError(f"frame {f.index} ({p}): tracking lost ({res.reason})")
            r = rows[p]
            r["ms"].append({k: 1e3 * (tracker.timer.seconds.get(k, 0.0) - before_s[k]) for k in stages}
                           | {"wall": 1e3 * wall})
            r["rounds"].append(tracker.timer.calls["prior"] - before_c)
            r["err"].append(pose_error(res.T_kf, sim3.relative(kf.frame.T_wc_gt, f.T_wc_gt)))
            r["T"].append(res.T_kf)

    n = len(rows["new"]["ms"])
    print(f"\n{n} tracked frames; ms per tracked frame (the prior's mean, then the median of each stage: a shared "
          f"machine preempts some frames), rounds per frame, pose error against the ground truth (median / max), "
          f"and the largest difference from 'old'")
    head = f"{'path':9s}" + "".join(f"{k:>12s}" for k in ("prior mean",) + stages + ("wall",)) + f"{'rounds':>8s}" \
        + f"{'err mm':>14s}{'err deg':>14s}{'vs old':>16s}"
    print(head)
    summary = {}
    for p in PATHS:
        r = rows[p]
        ms = {k: float(np.median([m[k] for m in r["ms"]])) for k in stages + ("wall",)}
        ms["prior_mean"] = float(np.mean([m["prior"] for m in r["ms"]]))
        registered = [m["register"] for m in r["ms"] if m["register"] > 0.0]
        err = np.array(r["err"])
        diff = [pose_error(T, G) for T, G in zip(r["T"], rows["old"]["T"])]
        dt, dr = max(d[0] for d in diff), max(d[1] for d in diff)
        print(f"{p:9s}" + "".join(f"{ms[k]:12.1f}" for k in ("prior_mean",) + stages + ("wall",))
              + f"{np.mean(r['rounds']):8.2f}"
              + f"{np.median(err[:, 0]):7.2f}/{err[:, 0].max():6.2f}{np.median(err[:, 1]):7.3f}/{err[:, 1].max():6.3f}"
              + f"{dt:8.2f}mm {dr:5.3f}d")
        summary[p] = {f"{k}_ms": round(ms[k], 1) for k in ("prior_mean",) + stages + ("wall",)} | {
                      "rounds": round(float(np.mean(r["rounds"])), 2),
                      "err_mm_median": round(float(np.median(err[:, 0])), 3),
                      "err_deg_median": round(float(np.median(err[:, 1])), 4),
                      "vs_old_mm_max": round(dt, 3), "vs_old_deg_max": round(dr, 4),
                      "registered_frames": len(registered),
                      "register_ms_when_tried": round(float(np.median(registered)), 1) if registered else None}
    for p in PATHS:
        print(f"{p}: the feature registration tried in {summary[p]['registered_frames']} of {n} frames, "
              f"{summary[p]['register_ms_when_tried']} ms each (median)")
    ratio = summary["old"]["prior_mean_ms"] / max(summary["new"]["prior_mean_ms"], 1e-9)
    print("\nthe prior per tracked frame (mean / median): "
          + " -> ".join(f"{summary[p]['prior_mean_ms']:.1f} / {summary[p]['prior_ms']:.1f} ms ({p})" for p in PATHS)
          + f", {ratio:.1f}x in the mean; load average {os.getloadavg()[0]:.2f}")
    print(json.dumps({"size": f"{W}x{H}", "tracked_frames": n, "cpu": info["cpu"],
                      "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset"),
                      "load_average": round(os.getloadavg()[0], 2), "paths": summary,
                      "prior_speedup": round(ratio, 2)}))


if __name__ == "__main__":
    main()
