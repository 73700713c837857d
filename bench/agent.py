"""The full agent on ``synth_agent1`` with the ``simulated`` and ``rgbd`` priors, side by side.

For each prior (each in its own process, so that peak memory is its own): frames/s with and
without the network stages, the per-stage split, ATE (Sim(3) and SE(3)), peak resident memory,
and the submap's size on disk per keyframe. The ``mast3r`` figure is computed from the shapes
its keyframes store (no checkpoint is needed): canonical points and confidences in fp16, RGB,
the encoder tokens in fp16 and the rows of the retrieval tokens among them. Goal: at most 4 MB per keyframe at 512x384.

With ``--viz`` (needs the ``viz`` extra), the cost of ``--viz rerun``: the demo's agent (its scene
size and the ``rgbd`` prior) with and without logging, side by side: frames/s, the logger's own
time (stage ``viz``) and the recording's size. Goal: at most 10 % slower.

    python bench/agent.py [--quick] [--priors simulated rgbd] [--viz]
``--long`` measures long runs instead: one synthetic agent over 3000 frames at 96x72 (``--quick``:
480; ``--frames``, e.g. 10000) with the ``simulated`` prior and ``local_opt.pixel_stride=2``, its
120-frame path played forwards and backwards again and again (a long stay in one room: every pass
revisits the same places). Each in its own process, side by side: MASt3R-SLAM's rule (``reference``:
MASt3R-SLAM's keyframe rule, a new keyframe on every pass; loop neighbours free in the window with
all their edges; every loop edge kept; all runs at once) and the bounded one (``bounded``: reuse of nearby keyframes,
loop neighbours fixed, at most 8 loop edges a keyframe), both with the windowed solve (``local_opt.window``
W and ``full_every`` M, the defaults unless ``--window``/``--full-every``), and the bounded rule
solving the whole graph at every keyframe (W = 0). It prints the keyframes, the solve time per
keyframe against the keyframe count and its flatness, ms per frame in the first and last third,
the resident memory against the frame count and its growth after frame 500, and the ATEs at the end
and online against the whole-graph run's. ``--full-frames`` shortens the whole-graph run; the
online ATEs are then compared at that frame, as the poses stood.

    python bench/agent.py --long [--quick] [--frames N] [--window 12] [--full-every 25] [--settings bounded]
        [--set tracking.reuse_overlap=0.5]

``--settings bounded`` leaves the reference rule out, for runs too long for it (its graph grows with the passes).

``--window`` and ``--full-every`` take several values to sweep every (W, M) pair against the one full run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Optional

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402
from gtsam_mamd.prior.mast3r.prior import RETRIEVAL_TOKENS  # noqa: E402

MB = 1e6
#: Frame size of ``--long`` (the simulated prior's ATE is 2-3 cm here, 25 cm at 64x48).
LONG_SIZE = (96, 72)


def mast3r_bytes_per_keyframe(width: int, height: int, retrieval_tokens: int) -> dict[str, float]:
    """Uncompressed bytes a MASt3R keyframe stores in a submap, by array."""
    from gtsam_mamd.prior.mast3r.model import Mast3rConfig

    cfg = Mast3rConfig()
    tokens = (height // cfg.patch_size) * (width // cfg.patch_size)
    pixels = width * height
    parts = {"X fp16": pixels * 3 * 2, "C fp16": pixels * 2, "rgb": pixels * 3,
             "encoder tokens fp16": tokens * cfg.enc_embed_dim * 2,
             "retrieval rows int32": min(retrieval_tokens, tokens) * 4}
    parts["total"] = sum(parts.values())
    return {k: v / MB for k, v in parts.items()}


def child(prior_name: str, data_root: str, size: int, out: str, viz: bool = False,
          demo_seq: Optional[str] = None) -> dict:
    """One agent run (in a child process) on ``synth_agent1``, or on a demo sequence with the demo's CPU
    config; logged to ``OUT.rrd`` with ``viz``; returns its figures."""
    import torch

    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.registry import open_sequence, resolve_sequence
    from gtsam_mamd.eval.ate import Trajectory, ate
    from gtsam_mamd.pipeline.demo import CPU_OVERRIDES
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.viz.hooks import VizOptions, open_viz

    torch.set_num_threads(1)
    cfg = load_config(overrides=(f"dataset.img_size={size}",) + (CPU_OVERRIDES if demo_seq else ()))
    spec = (resolve_sequence(demo_seq, data_root=data_root, fmt="replica_multiagent") if demo_seq
            else resolve_sequence("synth_agent1", data_root=data_root))
    rrd = f"{out}.rrd"
    with open_viz(VizOptions(out=rrd, recording_id="bench") if viz else None) as logger:
        run = run_agent(spec, out, make_prior(prior_name, device="cpu"), cfg, progress=False, viz=logger)
    seq = open_sequence(spec, cfg.dataset)
    gt = Trajectory(*seq.gt_trajectory(), "gt")
    est = Trajectory.read(Path(out) / "trajectory.txt")
    m = run.manifest
    payload = sum(f.stat().st_size for f in Path(out).rglob("*") if f.is_file())
    kfs = m.counts.keyframes
    path = float(np.sum(np.linalg.norm(np.diff(gt.poses[:, :3, 3], axis=0), axis=1)))
    return {"prior": prior_name, "frames": m.counts.frames, "keyframes": kfs,
            "loop_edges": m.counts.loop_edges, "fps": m.fps,
            "fps_excluding_network": m.fps_excluding_network,
            "stage_ms_per_frame": {k: round(1e3 * v / m.counts.frames, 2) for k, v in m.timings.items()},
            "ate_sim3_m": ate(gt, est, "sim3").stats.rmse, "ate_se3_m": ate(gt, est, "se3").stats.rmse,
            "path_m": path, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3,
            "submap_mb": payload / MB, "mb_per_keyframe": payload / MB / max(kfs, 1),
            "wall_s": m.wall_seconds, "viz_s": m.timings.get("viz", 0.0),
            "recording_mb": Path(rrd).stat().st_size / MB if viz else 0.0}


def run_child(args: list[str]) -> dict:
    """``child`` in a fresh process (its own peak memory); exits with its error output on failure."""
    proc = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"agent run {args} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def viz_cost(quick: bool) -> dict:
    """The demo's first agent with and without ``--viz rerun`` (demo scene size, rgbd prior)."""
    from gtsam_mamd.pipeline.demo import SIZES, demo_scene

    s = SIZES["quick" if quick else "default"]
    with tempfile.TemporaryDirectory() as tmp:
        seq = str(demo_scene(Path(tmp), quick)[0])
        runs = {mode: run_child(["rgbd", tmp, str(s.img_size), f"{tmp}/out-{mode}", mode, seq])
                for mode in ("off", "on")}
    off, on = runs["off"], runs["on"]
    own = on["viz_s"] / max(on["wall_s"] - on["viz_s"], 1e-9)
    print(f"\n--viz rerun on the demo's agent ({s.size[0]}x{s.size[1]}, {s.frames} frames, rgbd prior, "
          "the demo's CPU config):")
    print(f"  frames/s without {off['fps']:.2f}, with {on['fps']:.2f} (ratio {on['fps'] / off['fps']:.3f}); "
          f"logging itself {on['viz_s']:.2f} s of {on['wall_s']:.1f} s = {100 * own:.1f} % (goal <= 10 %); "
          f"recording {on['recording_mb']:.1f} MB")
    return {"size": list(s.size), "frames": s.frames, "fps_without": off["fps"], "fps_with": on["fps"],
            "fps_ratio": round(on["fps"] / off["fps"], 4), "viz_s": round(on["viz_s"], 3),
            "viz_overhead": round(own, 4), "recording_mb": round(on["recording_mb"], 3)}


def _rss_mb() -> float:
    """Current resident memory of this process, MB (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / MB


#: Most loop edges a keyframe keeps in ``--long``'s bounded setting.
BOUNDED_LOOP_EDGES = 8
#: ``--long``'s two keyframe and window settings: the reference (MASt3R-SLAM's keyframe rule, loop neighbours
#: free with all their edges, every loop edge kept; the defaults) and the bounded one (reuse, loop
#: neighbours fixed, at most :data:`BOUNDED_LOOP_EDGES` loop edges a keyframe).
LONG_SETTINGS = {"reference": ("tracking.keyframe_rule=new", "local_opt.window_loops=free", "local_opt.max_loop_edges=0"),
                 "bounded": ("tracking.keyframe_rule=reuse", "local_opt.window_loops=fixed",
                             f"local_opt.max_loop_edges={BOUNDED_LOOP_EDGES}")}


def long_child(data_root: str, size: int, window: int, full_every: int, frames: int, ate_at: int,
               setting: str, overrides: tuple[str, ...] = ()) -> dict:
    """One long agent run in this process with one of :data:`LONG_SETTINGS`: per-keyframe solve seconds,
    RSS and wall time against frames, ATE at the end and, online (the poses as they stand then,
    before any final solve), after ``ate_at`` frames."""
    import time

    import torch

    from gtsam_mamd.agent.slam import AgentSLAM
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.preprocess import network_frames
    from gtsam_mamd.data.registry import open_sequence, resolve_sequence
    from gtsam_mamd.eval.ate import Trajectory, ate
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.timing import StageTimer

    torch.set_num_threads(1)
    cfg = load_config(overrides=(f"dataset.img_size={size}", "local_opt.pixel_stride=2", f"local_opt.window={window}",
                                 f"local_opt.full_every={full_every}", *LONG_SETTINGS[setting], *overrides))
    seq = open_sequence(resolve_sequence("synth_agent1", data_root=data_root), cfg.dataset)
    timer = StageTimer()
    slam = AgentSLAM(make_prior("simulated", device="cpu"), cfg, 0, timer)
    solve_s, rss = [], []
    path = [f for f, _ in network_frames(seq, cfg)]
    dt = float(np.median(np.diff([f.timestamp for f in path])))
    order = [k for p in range(frames // len(path) + 1) for k in (range(len(path)) if p % 2 == 0
                                                                    else range(len(path) - 1, -1, -1))][:frames]

    def ate_now() -> float:
        idx, ts, poses = slam.frame_poses()
        gt = Trajectory(ts, np.array([path[order[i]].T_wc_gt for i in idx]), "gt")
        return ate(gt, Trajectory(ts, poses, "est"), "sim3").stats.rmse

    online = float("nan")
    t0 = time.perf_counter()
    for n, k in enumerate(order, start=1):
        frame = dataclasses.replace(path[k], index=n - 1, timestamp=(n - 1) * dt, encoding=None)
        kfs, before = len(slam.keyframes), timer.seconds["graph"]
        slam.process(frame)
        if len(slam.keyframes) > kfs and kfs:
            solve_s.append([len(slam.keyframes), timer.seconds["graph"] - before, n])
        if n % max(1, frames // 30) == 0:
            rss.append([n, round(_rss_mb(), 1), round(time.perf_counter() - t0, 2)])
        if n == ate_at:
            online = ate_now()
    slam.finish()
    wall = time.perf_counter() - t0
    return {"setting": setting, "window": window, "full_every": full_every, "frames": len(slam.frames),
            "keyframes": len(slam.keyframes), "loop_edges": slam.stats.loop_edges,
            "loop_edges_kept": sum(e.kind != "sequential" for e in slam.edges), "reuses": slam.stats.reuses,
            "lost": slam.stats.lost, "full_solves": slam.stats.full_solves,
            "solves": slam.stats.solves, "graph_s": timer.seconds["graph"], "wall_s": wall,
            "offloaded": slam.payloads.offloads, "reloaded": slam.payloads.loads,
            "edges_offloaded": slam.payloads.edge_offloads,
            "ate_sim3_m": ate_now(), "ate_online_m": online, "solve_s": solve_s, "rss_mb": rss,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3}


def _bins(solve_s: list, edges: list[int]) -> list[float]:
    """Median solve seconds per keyframe-count bin [edges[k], edges[k + 1])."""
    out = []
    for lo, hi in zip(edges, edges[1:]):
        v = [t for k, t, _ in solve_s if lo <= k < hi]
        out.append(float(np.median(v)) if v else float("nan"))
    return out


def _flatness(solve_s: list, kf_from: int) -> Optional[float]:
    """Largest deviation from their median of the per-keyframe solve seconds' medians over five equal
    keyframe bins from keyframe ``kf_from`` to the end (None: fewer than two bins reached)."""
    v = [(k, t) for k, t, _ in solve_s if k >= kf_from]
    if len(v) < 2:
        return None
    last = max(k for k, _ in v)
    cuts = np.linspace(kf_from, last + 1, 6)
    meds = [float(np.median([t for k, t in v if lo <= k < hi])) for lo, hi in zip(cuts, cuts[1:])
            if any(lo <= k < hi for k, _ in v)]
    if len(meds) < 2:
        return None
    mid = float(np.median(meds))
    return round(max(abs(m / mid - 1.0) for m in meds), 3)


def _ms_per_frame(run: dict, lo: int, hi: int) -> float:
    """Wall milliseconds per frame between the samples nearest frames lo and hi."""
    rss = run["rss_mb"]
    a = min(rss, key=lambda r: abs(r[0] - lo))
    b = min(rss, key=lambda r: abs(r[0] - hi))
    return 1e3 * (b[2] - a[2]) / max(b[0] - a[0], 1)


def long_main(quick: bool, windows: Optional[list[int]], full_every: Optional[list[int]],
              frames: Optional[int] = None, full_frames: Optional[int] = None,
              settings: Optional[list[str]] = None, overrides: tuple[str, ...] = ()) -> None:
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.synth import generate_scene

    opt = load_config().local_opt
    grid = [(w, m, name) for w in (windows or [opt.window]) for m in (full_every or [opt.full_every])
            for name in (settings or LONG_SETTINGS)]
    size = LONG_SIZE
    frames = frames or (480 if quick else 3000)
    full_frames = min(full_frames or frames, frames)
    warm = min(500, frames // 6)
    kf_from = 10 if quick else 50
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        generate_scene(Path(tmp) / "SynthMultiagent", agents=1, frames=120, size=size, seed=0)
        # all runs at once, each in its own process: they share the machine alike, and a long bench ends sooner
        procs = {(w, m, name): subprocess.Popen([sys.executable, __file__, "--long-child", tmp, str(size[0]), str(w),
                                                 str(m), str(full_frames if w == 0 else frames), str(full_frames),
                                                 name, *overrides], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                                text=True)
                 for w, m, name in grid + [(0, 0, "bounded")]}
        for (w, m, name), proc in procs.items():
            out, err = proc.communicate()
            if proc.returncode != 0:
                sys.exit(f"long agent run ({name}, window {w}, full every {m}) failed:\n{err[-3000:]}")
            runs[(w, m, name)] = json.loads(out.strip().splitlines()[-1])
    full = runs[(0, 0, "bounded")]

    def label(key) -> str:
        w, m, name = key
        return "full" if w == 0 else f"{name[:3]} {w}/{m}"

    print(f"\nsynth_agent1, {size[0]}x{size[1]}, {frames} frames (its 120-frame path back and forth), simulated "
          "prior, local_opt.pixel_stride=2, 1 torch thread; ref: MASt3R-SLAM's rule (a new keyframe whenever the overlap "
          "falls, loop neighbours free with all their edges, every loop edge kept); bou: the bounded one (reuse "
          f"of nearby keyframes, loop neighbours fixed, at most {BOUNDED_LOOP_EDGES} loop edges a keyframe); W/M: W "
          "keyframes free, a full solve every M keyframes and at the end; full: the bounded rule with the whole "
          f"graph at every keyframe, over {full_frames} frames" + (f"; --set {' '.join(overrides)}" if overrides else ""))
    print(f"  ATE: at the end of each run; online: after {full_frames} frames, the poses as they stood then; "
          f"/full: against the full run's; flat: largest deviation of the solve time per keyframe from its median, "
          f"keyframe {kf_from} to the end; RSS growth: frame {warm} to the end")
    print(f"{'run':>12}{'KF':>6}{'reuses':>7}{'loops':>7}{'kept':>6}{'solves':>7}{'graph s':>9}{'wall s':>8}"
          f"{'ms/frame':>14}{'ATE':>9}{'/full':>7}{'online':>9}{'/full':>7}{'flat':>7}{'peak MB':>9}{'RSS growth':>11}")
    for key, r in runs.items():
        flat = _flatness(r["solve_s"], kf_from)
        mspf = f"{_ms_per_frame(r, 0, r['frames'] // 3):.0f}->{_ms_per_frame(r, 2 * r['frames'] // 3, r['frames']):.0f}"
        print(f"{label(key):>12}{r['keyframes']:>6}{r['reuses']:>7}{r['loop_edges']:>7}{r['loop_edges_kept']:>6}"
              f"{r['solves']:>7}{r['graph_s']:>9.1f}{r['wall_s']:>8.1f}{mspf:>14}{100 * r['ate_sim3_m']:>7.2f}cm"
              f"{r['ate_sim3_m'] / full['ate_sim3_m']:>7.3f}{100 * r['ate_online_m']:>7.2f}cm"
              f"{r['ate_online_m'] / full['ate_online_m']:>7.3f}{'-' if flat is None else f'{100 * flat:.0f}%':>7}"
              f"{r['peak_rss_mb']:>9.0f}{_growth(r, warm):>9.1f}MB")
    n_kf = max(r["keyframes"] for r in runs.values())
    step = max(10, n_kf // 8)
    edges = list(range(0, n_kf + step, step))
    bins = {key: _bins(r["solve_s"], edges) for key, r in runs.items()}
    print("  solve seconds per keyframe (median) against keyframes (-: no keyframe made there):")
    print("    " + f"{'keyframes':>10}" + "".join(f"{label(key):>12}" for key in runs))
    for n, (lo, hi) in enumerate(zip(edges, edges[1:])):
        print("    " + f"{f'{lo}-{hi - 1}':>10}" + "".join(f"{b[n]:>12.3f}" if np.isfinite(b[n]) else f"{'-':>12}"
                                                          for b in bins.values()))
    print("  resident MB against frames:")
    print("    " + f"{'frame':>10}" + "".join(f"{label(key):>12}" for key in runs))
    rss = {key: {f: mb for f, mb, _ in r["rss_mb"]} for key, r in runs.items()}
    longest = max(runs.values(), key=lambda r: r["frames"])["rss_mb"]
    for k in range(0, len(longest), max(1, len(longest) // 10)):
        n = longest[k][0]
        # each run's sample nearest to frame n (runs of other lengths sample other frames)
        near = [min(rss[key], key=lambda f: abs(f - n)) for key in runs]
        print("    " + f"{n:>10}" + "".join(f"{rss[key][f]:>12.1f}" if abs(f - n) <= n // 10 else f"{'-':>12}"
                                          for key, f in zip(runs, near)))
    headline = {"long": True, "size": list(size), "frames": frames, "full_frames": full_frames, "set": list(overrides),
                "ate_full_m": round(full["ate_sim3_m"], 5), "ate_online_full_m": round(full["ate_online_m"], 5),
                "runs": []}
    for key, r in runs.items():
        w, m, name = key
        if w:
            headline["runs"].append({
                "setting": name, "window": w, "full_every": m, "keyframes": r["keyframes"], "reuses": r["reuses"],
                "loop_edges_kept": r["loop_edges_kept"], "ate_m": round(r["ate_sim3_m"], 5),
                "ate_ratio": round(r["ate_sim3_m"] / full["ate_sim3_m"], 3),
                "ate_online_m": round(r["ate_online_m"], 5),
                "ate_online_ratio": round(r["ate_online_m"] / full["ate_online_m"], 3),
                "graph_s": round(r["graph_s"], 1), "wall_s": round(r["wall_s"], 1),
                "solve_flatness": _flatness(r["solve_s"], kf_from), "last_bin_solve_s": _last(bins[key]),
                "rss_growth_mb": round(_growth(r, warm), 1)})
    print(json.dumps(headline))


def _last(bins: list[float]) -> Optional[float]:
    """The last bin a run reached (runs of fewer keyframes leave the later bins empty)."""
    done = [b for b in bins if np.isfinite(b)]
    return round(done[-1], 4) if done else None


def _growth(run: dict, warm: int) -> float:
    """Resident memory growth (MB) from the sample nearest frame ``warm`` to the end of the run."""
    rss = run["rss_mb"]
    start = min(rss, key=lambda r: abs(r[0] - warm))
    return rss[-1][1] - start[1] if len(rss) > 1 else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="160x120, 60 frames instead of 512x384, 300 frames")
    ap.add_argument("--priors", nargs="+", default=["simulated", "rgbd"], choices=["simulated", "rgbd"])
    ap.add_argument("--viz", action="store_true", help="also the cost of --viz rerun on the demo's agent")
    ap.add_argument("--long", action="store_true", help="long runs: windowed against full solve (see above)")
    ap.add_argument("--window", type=int, nargs="+", default=None,
                    help="--long: W, or several to sweep (default: local_opt.window)")
    ap.add_argument("--full-every", type=int, nargs="+", default=None,
                    help="--long: M, or several to sweep (default: local_opt.full_every)")
    ap.add_argument("--frames", type=int, default=None,
                    help="--long: frames (default 3000, --quick 480; e.g. 10000 for a very long run)")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--full-frames", type=int, default=None,
                    help="--long: frames of the whole-graph reference run (default: --frames)")
    ap.add_argument("--settings", nargs="+", choices=sorted(LONG_SETTINGS), default=None,
                    help="--long: the windowed runs' settings (default: both; the whole-graph run is always bounded)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="--long: a config override for every run (e.g. tracking.reuse_overlap=0.5), repeatable")
    ap.add_argument("--long-child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        prior, root, size, out, *rest = args.child
        extra = {"viz": rest[0] == "on", "demo_seq": rest[1]} if rest else {}
        print(json.dumps(child(prior, root, int(size), out, **extra)))
        return
    if args.long_child:
        root, size, w, m, frames, ate_at, setting, *overrides = args.long_child
        print(json.dumps(long_child(root, int(size), int(w), int(m), int(frames), int(ate_at), setting,
                                    tuple(overrides))))
        return
    print_machine()
    if args.long:
        long_main(args.quick, args.window, args.full_every, args.frames, args.full_frames, args.settings,
                  tuple(args.set))
        return
    from gtsam_mamd.data.synth import generate_scene

    W, H, frames = (160, 120, 60) if args.quick else (512, 384, 300)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        generate_scene(Path(tmp) / "SynthMultiagent", agents=1, frames=frames, size=(W, H), seed=0)
        for name in args.priors:
            results.append(run_child([name, tmp, str(W), f"{tmp}/out-{name}"]))
    mast3r = mast3r_bytes_per_keyframe(512, 384, retrieval_tokens=RETRIEVAL_TOKENS)
    print(f"\nsynth_agent1, {W}x{H}, {frames} frames, 1 torch thread")
    print(f"{'prior':>10} {'KF':>4} {'loops':>5} {'fps':>6} {'fps w/o net':>11} {'ATE sim3':>9} {'ATE se3':>8} "
          f"{'peak MB':>8} {'MB/KF':>6}")
    for r in results:
        print(f"{r['prior']:>10} {r['keyframes']:>4} {r['loop_edges']:>5} {r['fps']:>6.2f} "
              f"{r['fps_excluding_network'] or 0:>11.2f} {100 * r['ate_sim3_m']:>7.2f}cm {100 * r['ate_se3_m']:>6.2f}cm "
              f"{r['peak_rss_mb']:>8.0f} {r['mb_per_keyframe']:>6.2f}")
    for r in results:
        split = ", ".join(f"{k} {v:.1f}" for k, v in sorted(r["stage_ms_per_frame"].items(), key=lambda kv: -kv[1]))
        print(f"  {r['prior']} ms/frame: {split}")
    print("  mast3r at 512x384 from shapes (MB/KF, uncompressed): "
          + ", ".join(f"{k} {v:.2f}" for k, v in mast3r.items()) + " (MASt3R-SLAM keeps ~8.7 MB/KF on the GPU)")
    headline = {"size": [W, H], "frames": frames, "mast3r_mb_per_keyframe": round(mast3r["total"], 3)}
    for r in results:
        headline[r["prior"]] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()
                                if k not in ("prior", "stage_ms_per_frame")}
    if args.viz:
        headline["viz"] = viz_cost(args.quick)
    print(json.dumps(headline))


if __name__ == "__main__":
    main()
