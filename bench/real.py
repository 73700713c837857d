"""The ``rgbd`` prior on the real HoloLens clip: both agents and their fusion.

Per agent (``holo_agent1``: frames 0-99, ``holo_agent2``: frames 60-159): frames/s, the per-stage
split in ms per frame, lost frames and ATE (SE(3), the depth being metric, and Sim(3)); then the
server's fusion of both: its stage split, the accepted inter-agent loops and the joint ATE.

    python bench/real.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402

AGENTS = ("holo_agent1", "holo_agent2")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="img_size 160 instead of 256")
    args = ap.parse_args()
    import torch

    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.registry import find_shared_data_root, open_sequence, resolve_sequence
    from gtsam_mamd.eval.ate import Trajectory, ate, joint_ate
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.fuse import fuse

    clip = find_shared_data_root()[0] / "hololens_000"
    if not (clip / "images").is_dir():
        sys.exit(f"the HoloLens clip is not at {clip}: set $MAMD_SHARED_DATA to the folder that holds hololens_000")
    torch.set_num_threads(1)
    info = print_machine()
    size = 160 if args.quick else 256
    cfg = load_config(overrides=(f"dataset.img_size={size}", "local_opt.pixel_stride=8", "matching.radius=1",
                                 "matching.dilation_max=1"))
    rows, pairs = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        outs = []
        for name in AGENTS:
            spec = resolve_sequence(name)
            run = run_agent(spec, Path(tmp) / name, make_prior("rgbd", device="cpu"), cfg, progress=False)
            m = run.manifest
            gt = Trajectory(*open_sequence(spec, cfg.dataset).gt_trajectory(), "gt")
            est = Trajectory.read(Path(tmp) / name / "trajectory.txt")
            n = m.counts.frames
            rows.append({"agent": name, "frames": n, "lost": m.counts.lost, "keyframes": m.counts.keyframes,
                         "fps": m.fps, "ms_per_frame": {k: round(1e3 * v / n, 1) for k, v in m.timings.items()},
                         "ate_se3_m": ate(gt, est, "se3").stats.rmse, "ate_sim3_m": ate(gt, est, "sim3").stats.rmse})
            pairs[name] = gt
            outs.append(run.out)
        t0 = time.perf_counter()
        res = fuse(outs, Path(tmp) / "fused", make_prior("rgbd", device="cpu"), cfg)
        fuse_s = time.perf_counter() - t0
        fused = {a: (pairs[a], Trajectory.read(Path(tmp) / "fused" / "trajectories" / f"{a}.txt")) for a in AGENTS}
        joint = {al: joint_ate(fused, al).rmse for al in ("se3", "sim3")}
        loops = res.report["loops"].get("|".join(AGENTS), {})
        timings = res.report["timings"]
    print(f"\nHoloLens clip, rgbd prior, img_size {size}, 1 torch thread on {info['cpu']}")
    print(f"{'agent':>12} {'frames':>6} {'lost':>4} {'KF':>4} {'fps':>5} {'ATE SE3':>8} {'ATE Sim3':>9}  ms/frame by stage")
    for r in rows:
        split = ", ".join(f"{k} {v}" for k, v in sorted(r["ms_per_frame"].items(), key=lambda kv: -kv[1]))
        print(f"{r['agent']:>12} {r['frames']:>6} {r['lost']:>4} {r['keyframes']:>4} {r['fps']:>5.2f} "
              f"{100 * r['ate_se3_m']:>6.2f}cm {100 * r['ate_sim3_m']:>7.2f}cm  {split}")
    print(f"{'fused':>12} inter-agent loops accepted {loops.get('accepted', 0)} of {loops.get('candidates', 0)}, "
          f"joint ATE SE(3) {100 * joint['se3']:.2f} cm, Sim(3) {100 * joint['sim3']:.2f} cm, {fuse_s:.1f} s "
          f"(" + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + ")")
    print(json.dumps({"img_size": size, "agents": [{k: (round(v, 4) if isinstance(v, float) else v)
                                                     for k, v in r.items() if k != "ms_per_frame"} for r in rows],
                      "fused": {"inter_loops_accepted": loops.get("accepted", 0), "fuse_s": round(fuse_s, 2),
                                "joint_ate_se3_m": round(joint["se3"], 4), "joint_ate_sim3_m": round(joint["sim3"], 4)}}))


if __name__ == "__main__":
    main()
