"""Fidelity to MASt3R-SLAM: each remaining deviation measured both ways, side by side (docs/fidelity.md).

On the synthetic scene (``synth_agent1``, simulated prior, 128x96, 120 frames) and on the HoloLens
clip (``holo_agent1``, rgbd prior, 256 px, 100 frames), one agent run per setting:

- tracking's stopping cost: MASt3R-SLAM's IRLS cost (``tracking.stop_cost=irls``, default) vs the
  true robust cost (``robust``);
- the keyframe-graph solver: GTSAM's LM (``local_opt.solver=lm``, default) vs MASt3R-SLAM's
  undamped Gauss-Newton (``gn``) with the ``delta_norm`` stop;
- calibrated map export (synthetic, calibrated run): the points on the keyframes' rays (MASt3R-SLAM's
  export, default) vs the predicted pointmap, by the reconstruction metrics;
- the reconstruction conventions (``ReconProtocol``): the paper's vs this project's earlier ones, and
  each of the earlier ones alone;
- metric priors on the server (HoloLens agents 1 and 2, rgbd): SE(3) alignment and unit scales
  (default) vs a free scale (``fix_scale=false`` on the agents and the server, which refuses to
  mix them), by the fused scales and joint ATE.

    python bench/fidelity.py [--quick]

``--quick`` skips the HoloLens clip, ``--real-only`` the synthetic scene. Ends with one line of JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402

SYNTH_OVERRIDES = ("dataset.img_size=128", "local_opt.pixel_stride=2")
HOLO_OVERRIDES = ("dataset.img_size=256", "local_opt.pixel_stride=8", "matching.radius=1", "matching.dilation_max=1")
#: One agent run per (label, overrides) on each scene.
VARIANTS = (("default (stop_cost irls, solver lm)", ()), ("tracking.stop_cost=robust", ("tracking.stop_cost=robust",)),
            ("local_opt.solver=gn", ("local_opt.solver=gn",)))


def _gt(spec, cfg):
    from gtsam_mamd.data.registry import open_sequence
    from gtsam_mamd.eval.ate import Trajectory

    seq = open_sequence(spec, cfg.dataset)
    ts, poses = seq.gt_trajectory()
    return seq, Trajectory(ts, poses, spec.name)


def _agent(spec, out: Path, prior_name: str, overrides, calib: bool = False) -> dict:
    """One agent run: ATE on keyframes and frames (SE(3) and Sim(3), metres), timings in ms per frame."""
    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.config import load_config
    from gtsam_mamd.eval.ate import Trajectory, ate
    from gtsam_mamd.prior import make_prior

    cfg = load_config(overrides=overrides, calib=calib)
    t0 = time.perf_counter()
    run = run_agent(spec, out, make_prior(prior_name, device="cpu"), cfg, progress=False)
    wall = time.perf_counter() - t0
    _, gt = _gt(spec, cfg)
    m = run.manifest
    n = m.counts.frames
    row = {"frames": n, "lost": m.counts.lost, "keyframes": m.counts.keyframes, "wall_s": round(wall, 1),
           "ms_per_frame": {k: round(1e3 * v / n, 1) for k, v in m.timings.items()}}
    for subset, name in (("kf", "keyframes.txt"), ("frames", "trajectory.txt")):
        est = Trajectory.read(out / name)
        for al in ("se3", "sim3"):
            row[f"ate_{subset}_{al}_cm"] = round(100 * ate(gt, est, al).stats.rmse, 3)
    return row


def _recon(submap: Path, spec, protocols: dict, calibrated_too: bool = False) -> dict:
    """Reconstruction metrics of a submap's map under each protocol (cm); with ``calibrated_too`` also
    of the predicted (not ray-constrained) pointmap."""
    from gtsam_mamd.config import load_config
    from gtsam_mamd.eval.ate import Trajectory, ate
    from gtsam_mamd.eval.recon import evaluate_reconstruction, voxel_downsample
    from gtsam_mamd.eval.ground_truth import keyframe_gt_cloud
    from gtsam_mamd.submap.reader import read_submap
    from gtsam_mamd.submap.writer import map_points

    data = read_submap(submap)
    seq, gt = _gt(spec, load_config())
    kfs = Trajectory.read(submap / "keyframes.txt")
    T = ate(gt, kfs, "sim3").T_align
    clouds = {"map": map_points(data)[0]}
    if calibrated_too:
        raw = dataclasses.replace(data, manifest=dataclasses.replace(data.manifest, use_calib=False))
        clouds["predicted pointmap (not on the rays)"] = map_points(raw)[0]
    reference = keyframe_gt_cloud(seq, gt, kfs.timestamps)
    out = {}
    for label, protocol in protocols.items():
        ref = voxel_downsample(reference, protocol.voxel) if protocol.voxel else reference
        for cloud, pts in clouds.items():
            m = evaluate_reconstruction(pts, ref, T_align=T, protocol=protocol)
            out[f"{label} | {cloud}" if calibrated_too else label] = {
                "acc_cm": round(100 * m.accuracy, 3), "comp_cm": round(100 * m.completion, 3),
                "chamfer_cm": round(100 * m.chamfer, 3), "fscore": round(m.fscore, 4),
                "est_beyond": round(m.est_excluded, 4)}
    return out


def _fuse(submaps, out: Path, prior_name: str, overrides, specs) -> dict:
    """Fuse submaps: per agent T_fused scale, the keyframe scale range, joint ATE (cm) on frames."""
    import numpy as np

    from factors import sim3
    from gtsam_mamd.config import load_config
    from gtsam_mamd.eval.ate import Trajectory, joint_ate
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.fuse import fuse

    cfg = load_config(overrides=overrides)
    t0 = time.perf_counter()
    res = fuse(submaps, out, make_prior(prior_name, device="cpu"), cfg)
    wall = time.perf_counter() - t0
    pairs = {s.name: (_gt(s, cfg)[1], Trajectory.read(out / "trajectories" / f"{s.name}.txt")) for s in specs}
    scales = np.array([sim3.scale(T) for T in res.poses.values()])
    return {"T_fused_scale": {a: round(t["scale"], 5) for a, t in res.transforms["agents"].items()},
            "T_estimated_scale": {a: round(float(sim3.scale(np.array(t["T_estimated"]))), 5)
                                  for a, t in res.transforms["agents"].items()},
            "kf_scale_min_max": [round(float(scales.min()), 6), round(float(scales.max()), 6)],
            "joint_ate_se3_cm": round(100 * joint_ate(pairs, "se3").rmse, 3),
            "joint_ate_sim3_cm": round(100 * joint_ate(pairs, "sim3").rmse, 3), "wall_s": round(wall, 1)}


def _print(title: str, rows: dict) -> None:
    print(f"\n{title}")
    for label, row in rows.items():
        print(f"  {label:<44} " + ", ".join(f"{k} {v}" for k, v in row.items()))


def _synthetic(tmp: Path, protocols: dict, results: dict) -> None:
    """The synthetic scene: the agent variants, the reconstruction conventions, the calibrated map."""
    from gtsam_mamd.data.registry import resolve_sequence
    from gtsam_mamd.data.synth import generate_scene
    from gtsam_mamd.eval.recon import ReconProtocol

    generate_scene(tmp / "data" / "SynthMultiagent", agents=2, frames=120, size=(128, 96), seed=0)
    synth = resolve_sequence("synth_agent1", data_root=tmp / "data")
    rows = {label: _agent(synth, tmp / f"synth{k}", "simulated", SYNTH_OVERRIDES + o)
            for k, (label, o) in enumerate(VARIANTS)}
    _print("Synthetic scene, simulated prior, 128x96 (tracking stop, graph solver)", rows)
    recon = _recon(tmp / "synth0", synth, protocols)
    _print("Synthetic scene: reconstruction conventions (default run)", recon)
    results["synth_agent"], results["synth_recon"] = rows, recon
    calib_row = _agent(synth, tmp / "sc", "simulated", SYNTH_OVERRIDES + ("dataset.subsample=1",), calib=True)
    calib = _recon(tmp / "sc", synth, {"paper": ReconProtocol()}, calibrated_too=True)
    _print("Synthetic scene, calibrated: map on the keyframe rays vs the predicted pointmap", calib)
    results["synth_calib"] = {"agent": calib_row, "recon": calib}


def _real(tmp: Path, protocols: dict, results: dict) -> None:
    """The HoloLens clip: the agent variants, fusion with the metric prior both ways, the conventions."""
    from gtsam_mamd.data.registry import find_shared_data_root, resolve_sequence

    clip = find_shared_data_root()[0] / "hololens_000"
    if not (clip / "images").is_dir():
        sys.exit(f"the HoloLens clip is not at {clip}: set $MAMD_SHARED_DATA, or run with --quick")
    holo, holo2 = resolve_sequence("holo_agent1"), resolve_sequence("holo_agent2")
    results["holo_agent"] = {label: _agent(holo, tmp / f"holo{k}", "rgbd", HOLO_OVERRIDES + o)
                             for k, (label, o) in enumerate(VARIANTS)}
    _print("HoloLens clip, rgbd prior, 256 px (tracking stop, graph solver)", results["holo_agent"])
    # a free scale on the server needs agents with a free scale too (the server refuses to mix them)
    settings = (("metric: SE(3), unit scales (default)", ()), ("fix_scale=false (Sim(3))", ("fix_scale=false",)))
    fused = {}
    for k, (label, o) in enumerate(settings):
        a1 = tmp / "holo0" if not o else tmp / f"holo1_free{k}"
        if o:
            _agent(holo, a1, "rgbd", HOLO_OVERRIDES + o)
        _agent(holo2, tmp / f"holo2_{k}", "rgbd", HOLO_OVERRIDES + o)
        fused[label] = _fuse([a1, tmp / f"holo2_{k}"], tmp / f"f{k}", "rgbd", HOLO_OVERRIDES + o, [holo, holo2])
    _print("HoloLens clip, agents 1 + 2 fused (metric prior on the server)", fused)
    results["holo_fused"] = fused
    results["holo_recon"] = _recon(tmp / "holo0", holo, protocols)
    _print("HoloLens clip, rgbd prior, 256 px: reconstruction conventions (default run)", results["holo_recon"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the synthetic scene only")
    ap.add_argument("--real-only", action="store_true", help="the HoloLens clip only")
    args = ap.parse_args()
    import torch

    from gtsam_mamd.eval.recon import ReconProtocol

    torch.set_num_threads(1)
    info = print_machine()
    protocols = {"paper (clip, GT->est ICP, no voxels)": ReconProtocol(),
                 "beyond=exclude": ReconProtocol(beyond="exclude"), "icp=est_to_gt": ReconProtocol(icp="est_to_gt"),
                 "voxel=0.01": ReconProtocol(voxel=0.01), "ours before (exclude, est->GT, 1 cm)": ReconProtocol.ours()}
    results: dict = {"machine": info["cpu"]}
    with tempfile.TemporaryDirectory() as tmp:
        if not args.real_only:
            _synthetic(Path(tmp), protocols, results)
        if not args.quick:
            _real(Path(tmp), protocols, results)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
