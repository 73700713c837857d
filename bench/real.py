"""The ``rgbd`` prior on the real HoloLens clip: each pipeline stage side by side, fusion, and its bound.

Per agent (``holo_agent1``: frames 0-99, ``holo_agent2``: frames 60-159), in one run:

- ``guess``: the prior's own poses alone (its dense alignment of the constant-velocity guess, or its
  feature registration), no tracking solve and no graph (``tracking.max_iters=0``, ``local_opt.max_iters=0``);
- ``tracking``: plus the dense tracking solve of the pipeline's own residual (still no graph);
- ``graph``: plus the agent's local keyframe graph (the defaults);
- ``fused``: plus the server's fusion of both agents;
- ``oracle``: the fusion again with every inter-agent edge placed at the ground-truth relative pose,
  which bounds what the server can give.

Each row gives the SE(3) ATE (the depth is metric) on all frames and on the keyframes, each under its
own alignment (docs/fidelity.md); the fused rows also the joint ATE of both agents under one alignment.
Then each inter-agent edge the server decoded: its pose error against the ground truth and its status.
``--sweep`` adds the keyframe rule's threshold (``tracking.match_frac_thresh``) against keyframe
count, frames/s, frame / keyframe ATE per agent alone and fused, the fused joint ATE and the
fusion's time; ``--sweep-only`` runs only the default stage, its fusion and the sweep.

    python bench/real.py [--quick] [--sweep [--sweep-only]]

``--localize`` measures an agent that starts inside a map (``agent --map``) instead, on two splits
of the clip: ``halves`` (the first half, frames 0-79, makes the map; the second half, 80-159,
starts in it) and ``overlap`` (the registry's two agents: frames 0-99 make the map, frames 60-159
start in it, 40 frames in common). The map is one agent fused alone; the other part then runs four
ways side by side: alone (its own map and frame), mapping inside the map, localising only in it
(``--localize-only``), and localising only under the lenient rule (``reloc.strict=false``: one
retrieved keyframe passing suffices, against all of them). Per run: frames placed and lost, new
keyframes, ms per frame, the SE(3) ATE on the placed frames under their own alignment and in the
map's frame (under the map agent's alignment onto the ground truth, applied unchanged). The
issue's goals for localising only: every frame placed or reported lost, 0 new keyframes, SE(3)
ATE at most 2 cm. On the halves split the walk leaves what the first half saw after about frame
82 (no retrieval hit above the minimum score from there on), so most of the second half is
rightly reported lost.

    python bench/real.py --localize [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402

AGENTS = ("holo_agent1", "holo_agent2")
#: The stages' overrides on top of the bench's configuration.
STAGES = {"guess": ("tracking.max_iters=0", "local_opt.max_iters=0"), "tracking": ("local_opt.max_iters=0",),
          "graph": ()}
#: ``--sweep``'s keyframe thresholds (the default 0.333 first).
SWEEP = (0.333, 0.4, 0.5, 0.7)


def _ate(gt, path: Path) -> float:
    """SE(3) ATE RMSE (metres) of the TUM file at ``path`` against ``gt``, under its own alignment."""
    from gtsam_mamd.eval.ate import Trajectory, ate

    return ate(gt, Trajectory.read(path), "se3").stats.rmse


def _gt_pose(gt, t: float) -> np.ndarray:
    """The ground-truth (4, 4) pose nearest in time to ``t`` (seconds)."""
    return gt.poses[int(np.argmin(np.abs(np.asarray(gt.timestamps) - t)))]


def recording_prior(gts: dict, oracle: bool):
    """An rgbd prior that records the pose of every inter-agent pair it places, with its ground truth,
    and with ``oracle`` places them at the ground truth instead."""
    from factors import sim3
    from gtsam_mamd.prior import make_prior

    base = type(make_prior("rgbd", device="cpu"))

    class Recording(base):
        def __init__(self):
            super().__init__(device="cpu")
            self.edges: dict[tuple[str, str], tuple[Optional[np.ndarray], np.ndarray]] = {}

        def relative_pose(self, frame_i, frame_j, T_ij=None):
            a_i, a_j = (f.source.split(" ")[0] for f in (frame_i, frame_j))
            if a_i == a_j or a_i not in gts or a_j not in gts:
                return super().relative_pose(frame_i, frame_j, T_ij)
            truth = sim3.relative(_gt_pose(gts[a_i], frame_i.timestamp), _gt_pose(gts[a_j], frame_j.timestamp))
            T = truth if oracle else super().relative_pose(frame_i, frame_j, T_ij)
            self.edges[(frame_i.source, frame_j.source)] = (T, truth)
            return T

    return Recording()


def run_stage(cfg_overrides: tuple, tmp: Path, tag: str, gts: dict) -> dict:
    """Both agents with the bench configuration plus ``cfg_overrides``: per agent frame / keyframe ATE,
    keyframes, lost frames, frames/s and the per-stage split (ms per frame); ``out`` the submap folders."""
    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.registry import resolve_sequence
    from gtsam_mamd.prior import make_prior

    cfg = load_config(overrides=cfg_overrides)
    rows, outs = {}, []
    for name in AGENTS:
        out = tmp / tag / name
        run = run_agent(resolve_sequence(name), out, make_prior("rgbd", device="cpu"), cfg, progress=False)
        m = run.manifest
        n = m.counts.frames
        rows[name] = {"frames": n, "lost": m.counts.lost, "keyframes": m.counts.keyframes, "fps": round(m.fps, 2),
                      "ms_per_frame": {k: round(1e3 * v / n, 1) for k, v in m.timings.items()},
                      "ate_frames_m": _ate(gts[name], out / "trajectory.txt"),
                      "ate_keyframes_m": _ate(gts[name], out / "keyframes.txt")}
        outs.append(run.out)
    return {"agents": rows, "outs": outs, "cfg": cfg}


def run_fusion(stage: dict, tmp: Path, tag: str, gts: dict, oracle: bool) -> dict:
    """The server's fusion of a stage's submaps: per agent frame / keyframe ATE, joint ATE, loops and
    the inter-agent edges' pose errors."""
    from factors import sim3
    from gtsam_mamd.eval.ate import Trajectory, joint_ate
    from gtsam_mamd.server.format import keyframes_file, trajectory_file
    from gtsam_mamd.server.fuse import fuse

    prior = recording_prior(gts, oracle)
    out = tmp / tag
    t0 = time.perf_counter()
    res = fuse(stage["outs"], out, prior, stage["cfg"])
    fuse_s = time.perf_counter() - t0
    trajs = {a: (gts[a], Trajectory.read(out / trajectory_file(a))) for a in AGENTS}
    status = {(tuple(r["i"]), tuple(r["j"])): r["status"] for r in res.report["edges"]}
    edges = []
    for (si, sj), (T, truth) in prior.edges.items():
        ki, kj = ((s.split(" ")[0], int(s.split(" ")[-1])) for s in (si, sj))
        row = {"i": si, "j": sj, "status": str(status.get((ki, kj), status.get((kj, ki), "decoded"))),
               "t_err_cm": None, "r_err_deg": None}
        if T is not None:  # None: the prior found no pose
            row["t_err_cm"] = round(100 * float(np.linalg.norm(sim3.relative(truth, T)[:3, 3])), 2)
            row["r_err_deg"] = round(float(np.degrees(sim3.rotation_angle(truth, T))), 2)
        edges.append(row)
    loops = res.report["loops"].get("|".join(AGENTS), {})
    return {"agents": {a: {"ate_frames_m": _ate(gts[a], out / trajectory_file(a)),
                           "ate_keyframes_m": _ate(gts[a], out / keyframes_file(a))} for a in AGENTS},
            "joint_se3_m": joint_ate(trajs, "se3").rmse, "joint_sim3_m": joint_ate(trajs, "sim3").rmse,
            "loops_accepted": loops.get("accepted", 0), "loops_candidates": loops.get("candidates", 0),
            "edges": edges, "fuse_s": fuse_s, "timings": res.report["timings"]}


#: ``--localize``'s splits: (map part, part that starts in it), each as [start, stop) frames of the clip.
SPLITS = {"halves": ((0, 80), (80, 160)), "overlap": ((0, 100), (60, 160))}
#: ``--localize``'s runs of the second part: (starts in the map, localises only, extra overrides).
LOCALIZE_RUNS = {"alone": (False, False, ()), "in map": (True, False, ()), "localize": (True, True, ()),
                 "lenient": (True, True, ("reloc.strict=false",))}


def _map_frame_ate(gt, est, T_align: np.ndarray) -> float:
    """Position RMSE (metres) of ``est`` (the map's frame) under ``T_align`` (the map's alignment), against ``gt``."""
    from factors import sim3

    idx = np.abs(np.asarray(gt.timestamps)[None] - np.asarray(est.timestamps)[:, None]).argmin(1)
    err = np.linalg.norm(sim3.act(T_align, est.positions) - np.asarray(gt.positions)[idx], axis=1)
    return float(np.sqrt(np.mean(err ** 2)))


def localize_bench(cfg_overrides: tuple, tmp: Path, split: str) -> dict:
    """The ``--localize`` runs of one split (see the module docstring): one row per way of running its second part."""
    import dataclasses

    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.registry import open_sequence, resolve_sequence
    from gtsam_mamd.errors import MapError
    from gtsam_mamd.eval.ate import Trajectory, ate
    from gtsam_mamd.pipeline.base_map import load_base_map
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.format import trajectory_file
    from gtsam_mamd.server.fuse import fuse

    (a0, a1), (b0, b1) = SPLITS[split]
    cfg = load_config(overrides=cfg_overrides)
    prior = make_prior("rgbd", device="cpu")
    clip = resolve_sequence(AGENTS[0])
    first = dataclasses.replace(clip, name="holo_first", start=a0, stop=a1)
    second = dataclasses.replace(clip, name="holo_second", start=b0, stop=b1, agent_id=1)
    gt_first, gt_second = (Trajectory(*open_sequence(s, cfg.dataset).gt_trajectory(), "gt") for s in (first, second))
    tmp = tmp / split
    t0 = time.perf_counter()
    run_agent(first, tmp / "first", prior, cfg, progress=False)
    map_dir = tmp / "map"
    fuse([tmp / "first"], map_dir, prior, cfg)
    map_s = time.perf_counter() - t0
    T_align = ate(gt_first, Trajectory.read(map_dir / trajectory_file("holo_first")), "se3").T_align
    rows = {}
    for tag, (in_map, only, extra) in LOCALIZE_RUNS.items():
        run_cfg = load_config(overrides=cfg_overrides + extra)
        t0 = time.perf_counter()
        try:
            run = run_agent(second, tmp / tag, prior, run_cfg, progress=False,
                            base=load_base_map(str(map_dir), prior, run_cfg) if in_map else None, localize_only=only)
        except MapError as exc:  # mapping in the map, and no frame could be placed: nothing published
            print(f"{split} / {tag}: {exc}")
            continue
        wall = time.perf_counter() - t0
        c = run.manifest.counts
        rows[tag] = {"frames": c.frames, "placed": c.tracked, "lost": c.lost, "new_keyframes": c.keyframes,
                     "placements": c.placements, "ms_per_frame": round(1e3 * wall / c.frames, 1),
                     "ate_se3_m": None, "map_frame_m": None}
        if c.tracked >= 3:  # an alignment needs three poses
            est = Trajectory.read(tmp / tag / "trajectory.txt")
            rows[tag]["ate_se3_m"] = ate(gt_second, est, "se3").stats.rmse
            rows[tag]["map_frame_m"] = _map_frame_ate(gt_second, est, T_align) if in_map else None
    return {"map_s": map_s, "rows": rows, "split": split}


def print_localize(size: int, info: dict, results: list[dict]) -> None:
    """The ``--localize`` tables (one per split) and their JSON line."""
    def cm(x) -> str:
        return "-" if x is None else f"{100 * x:.2f}"

    print(f"\nHoloLens clip, rgbd prior, img_size {size}, 1 torch thread on {info['cpu']}; ATE in cm")
    for res in results:
        (a0, a1), (b0, b1) = SPLITS[res["split"]]
        print(f"{res['split']}: frames {b0}-{b1 - 1} in a map of frames {a0}-{a1 - 1} (made in {res['map_s']:.0f} s)")
        print(f"{'run':>9} {'placed':>6} {'lost':>4} {'new KF':>6} {'ms/frame':>8} {'SE(3) own':>9} {'map frame':>9}")
        for tag, r in res["rows"].items():
            print(f"{tag:>9} {r['placed']:>6} {r['lost']:>4} {r['new_keyframes']:>6} {r['ms_per_frame']:>8.1f} "
                  f"{cm(r['ate_se3_m']):>9} {cm(r['map_frame_m']):>9}")
    print(json.dumps({"img_size": size, "localize": {
        res["split"]: {tag: {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}
                       for tag, r in res["rows"].items()} for res in results}}))


def holo_setup(quick: bool) -> tuple[dict, int, tuple[str, ...]]:
    """The HoloLens benches' start: the clip checked, one torch thread, the machine printed; returns the
    machine, the image size (160 with ``quick``, else 256) and the benches' configuration overrides."""
    import torch

    from gtsam_mamd.data.registry import find_shared_data_root

    clip = find_shared_data_root()[0] / "hololens_000"
    if not (clip / "images").is_dir():
        sys.exit(f"the HoloLens clip is not at {clip}: set $MAMD_SHARED_DATA to the folder that holds hololens_000")
    torch.set_num_threads(1)
    info = print_machine()
    size = 160 if quick else 256
    return info, size, (f"dataset.img_size={size}", "local_opt.pixel_stride=8", "matching.radius=1",
                        "matching.dilation_max=1", "prior.name=rgbd")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="img_size 160 instead of 256")
    ap.add_argument("--sweep", action="store_true", help="also sweep tracking.match_frac_thresh")
    ap.add_argument("--sweep-only", action="store_true",
                    help="with --sweep: only the default stage and the sweep (no guess, tracking or oracle runs)")
    ap.add_argument("--localize", action="store_true",
                    help="the second half of the clip started in a map of the first half (agent --map, --localize-only)")
    args = ap.parse_args()
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.registry import open_sequence, resolve_sequence
    from gtsam_mamd.eval.ate import Trajectory

    info, size, base = holo_setup(args.quick)
    if args.localize:
        with tempfile.TemporaryDirectory() as tmp:
            print_localize(size, info, [localize_bench(base, Path(tmp), split) for split in SPLITS])
        return
    dataset = load_config(overrides=base).dataset
    gts = {a: Trajectory(*open_sequence(resolve_sequence(a), dataset).gt_trajectory(), "gt") for a in AGENTS}
    results: dict[str, dict] = {}
    sweep = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        stages = {tag: run_stage(base + extra, tmp, tag, gts) for tag, extra in STAGES.items()
                  if tag == "graph" or not args.sweep_only}
        results = {tag: s["agents"] for tag, s in stages.items()}
        fused = run_fusion(stages["graph"], tmp, "fused", gts, oracle=False)
        oracle = None if args.sweep_only else run_fusion(stages["graph"], tmp, "oracle", gts, oracle=True)
        for thresh in (SWEEP if args.sweep else ()):
            s = stages["graph"] if thresh == SWEEP[0] else \
                run_stage(base + (f"tracking.match_frac_thresh={thresh}",), tmp, f"kf{thresh}", gts)
            f = fused if thresh == SWEEP[0] else run_fusion(s, tmp, f"kf{thresh}_fused", gts, oracle=False)
            sweep.append({"match_frac_thresh": thresh, "agents": s["agents"], "fused": f})

    def cm(x: float) -> str:
        return f"{100 * x:6.2f}"

    print(f"\nHoloLens clip, rgbd prior, img_size {size}, 1 torch thread on {info['cpu']}; ATE SE(3) in cm, "
          "each agent under its own alignment")
    print(f"{'stage':>9} {'agent':>12} {'KF':>4} {'lost':>4} {'fps':>5} {'frames':>6} {'KFs':>6}  ms/frame by stage")
    for tag, rows in results.items():
        for a, r in rows.items():
            split = ", ".join(f"{k} {v}" for k, v in sorted(r["ms_per_frame"].items(), key=lambda kv: -kv[1]))
            print(f"{tag:>9} {a:>12} {r['keyframes']:>4} {r['lost']:>4} {r['fps']:>5.2f} {cm(r['ate_frames_m'])} "
                  f"{cm(r['ate_keyframes_m'])}  {split}")
    fusions = [("fused", fused)] + ([("oracle", oracle)] if oracle is not None else [])
    for tag, f in fusions:
        for a, r in f["agents"].items():
            print(f"{tag:>9} {a:>12} {'':>4} {'':>4} {'':>5} {cm(r['ate_frames_m'])} {cm(r['ate_keyframes_m'])}")
        print(f"{tag:>9} {'joint':>12} SE(3) {cm(f['joint_se3_m'])}, Sim(3) {cm(f['joint_sim3_m'])}; inter-agent "
              f"loops accepted {f['loops_accepted']} of {f['loops_candidates']}; {f['fuse_s']:.1f} s ("
              + ", ".join(f"{k} {v:.1f} s" for k, v in f["timings"].items()) + ")")
    print("inter-agent edges decoded by the server (pose error against the ground truth):")
    for e in fused["edges"]:
        err = "no pose" if e["t_err_cm"] is None else f"{e['t_err_cm']:6.2f} cm {e['r_err_deg']:5.2f} deg"
        print(f"  {e['i']:>26} -> {e['j']:<26} {err}  {e['status']}")
    if sweep:
        print("keyframe threshold sweep (tracking.match_frac_thresh), per agent: keyframes, frames/s, frame / "
              "keyframe ATE alone -> frame ATE fused; then the fused joint ATE and the fusion's time")
        for s in sweep:
            per = "; ".join(f"{a} {r['keyframes']} KF {r['fps']:.2f} fps {cm(r['ate_frames_m'])} / "
                            f"{cm(r['ate_keyframes_m'])} -> {cm(s['fused']['agents'][a]['ate_frames_m'])}"
                            for a, r in s["agents"].items())
            print(f"  {s['match_frac_thresh']:5.3f}: {per}; joint {cm(s['fused']['joint_se3_m'])}, "
                  f"{s['fused']['fuse_s']:.1f} s")

    def head(rows: dict) -> dict:
        return {a: {"frames_m": round(r["ate_frames_m"], 4), "keyframes_m": round(r["ate_keyframes_m"], 4),
                    **({"keyframes": r["keyframes"], "lost": r["lost"]} if "keyframes" in r else {})}
                for a, r in rows.items()}

    print(json.dumps({"img_size": size, "stages": {tag: head(rows) for tag, rows in results.items()},
                      **{tag: {"agents": head(f["agents"]), "joint_se3_m": round(f["joint_se3_m"], 4),
                               "joint_sim3_m": round(f["joint_sim3_m"], 4), "loops_accepted": f["loops_accepted"],
                               "edge_t_err_cm": [e["t_err_cm"] for e in f["edges"] if e["status"] == "accepted"]}
                         for tag, f in fusions},
                      "sweep": [{"match_frac_thresh": s["match_frac_thresh"], "agents": head(s["agents"]),
                                 "fused": head(s["fused"]["agents"]),
                                 "joint_se3_m": round(s["fused"]["joint_se3_m"], 4)} for s in sweep]}))


if __name__ == "__main__":
    main()
