"""Numerical precision: what float64 normal equations cost, and what float16 submaps change.

1. **Normal equations.** The tracker's and the factors' 8x8 Gram ``[s J, s e]^T W [s J, s e]``
   over every match of a 512x384 frame (196 608 matches, 4 residual rows each), accumulated in
   float32 (as before the numerics fix) and in float64 (now), side by side; with the smallest
   eigenvalue of the Hessian relative to its largest, to show why float32 is not enough.
2. **Submap storage.** Agents run once; their submaps are written twice, with the canonical
   pointmaps ``X`` and confidences ``C`` in float16 (the submap format) and in float32, and the
   server fuses each set. Per storage type: the mean match fraction of the verified inter-agent
   edges, the accepted loops, the graph's final cost and the joint ATE (Sim(3) for the simulated
   prior, SE(3) for the metric rgbd prior). Scenes: the synthetic room (3 agents, simulated prior)
   and the real HoloLens clip (2 agents, rgbd prior) when ``$MAMD_SHARED_DATA`` holds it.

    python bench/precision.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402
from factors import sim3  # noqa: E402
from factors.kernels import normal_equations, ray_dist_residual  # noqa: E402
from factors.robust import irls_weight  # noqa: E402

SIZE = (512, 384)


def gram_float32(e: torch.Tensor, J: torch.Tensor, s: torch.Tensor, k: float) -> torch.Tensor:
    """The same Gram as ``normal_equations``, summed in float32 (the behaviour before the fix)."""
    b = s * e
    w = irls_weight(b, k, "huber")
    A = torch.cat([s[..., None] * J, b[..., None]], dim=-1).reshape(-1, 8)
    return A.T @ (A * w.reshape(-1, 1))


def _best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_gram(repeats: int) -> dict:
    rng = np.random.default_rng(0)
    n = SIZE[0] * SIZE[1]
    X_k = torch.as_tensor(rng.uniform([-1, -1, 1], [1, 1, 4], (n, 3)), dtype=torch.float32)
    T = sim3.exp(np.array([0.02, -0.01, 0.03, 0.05, 0.01, -0.02, 0.01]))
    X_f = sim3.act(torch.as_tensor(sim3.inverse(T), dtype=torch.float32), X_k) + 1e-3 * torch.randn(n, 3)
    e, J = ray_dist_residual(X_k, X_f, torch.eye(4))
    s = torch.tensor([1 / 0.003] * 3 + [1 / 10.0]).expand_as(e).contiguous()
    t32 = _best_of(lambda: gram_float32(e, J, s, 1.345), repeats)
    t64 = _best_of(lambda: normal_equations(e, J, s, 1.345), repeats)
    G64 = normal_equations(e, J, s, 1.345)[0].numpy()
    G32 = gram_float32(e, J, s, 1.345).double().numpy()
    lam = np.linalg.eigvalsh(G64[:7, :7])
    rel_err = float(np.abs(G32 - G64).max() / np.abs(G64).max())
    return {"matches": n, "float32_ms": 1e3 * t32, "float64_ms": 1e3 * t64, "float64_over_float32": t64 / t32,
            "hessian_eig_ratio": float(lam[0] / lam[-1]), "float32_rel_error": rel_err}


def _fuse_twice(runs, root: Path, prior_name: str, cfg, alignment: str, gts) -> dict:
    """Write every agent's submap in float16 and float32, fuse each set, and compare."""
    from gtsam_mamd.agent.run import submap_from_slam
    from gtsam_mamd.eval.ate import Trajectory, joint_ate
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.fuse import fuse
    from gtsam_mamd.submap.writer import write_submap

    out = {}
    for label, dtype in (("float16", np.float16), ("float32", np.float32)):
        urls = []
        for name, run in runs.items():
            url = root / label / name
            write_submap(url, submap_from_slam(run.slam, run.manifest, point_dtype=dtype))
            urls.append(url)
        res = fuse(urls, root / label / "fused", make_prior(prior_name, device="cpu"), cfg)
        inter = [r for r in res.report["edges"] if r["kind"] == "inter" and r["status"] != "unverified"]
        fused = {a: (gts[a], Trajectory.read(root / label / "fused" / "trajectories" / f"{a}.txt")) for a in runs}
        out[label] = {"inter_edges": len(inter),
                      "inter_match_frac": float(np.mean([r["match_frac"] for r in inter])) if inter else 0.0,
                      "accepted": sum(r["status"] == "accepted" for r in res.report["edges"]),
                      "final_cost": float(res.report["residuals"]["after"]),
                      "joint_ate_m": joint_ate(fused, alignment).rmse}
    return out


def bench_storage(scene: str, quick: bool) -> dict:
    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.registry import find_shared_data_root, open_sequence, resolve_sequence
    from gtsam_mamd.data.synth import generate_scene
    from gtsam_mamd.eval.ate import Trajectory
    from gtsam_mamd.prior import make_prior

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        if scene == "synth":
            size = (128, 96) if quick else (160, 120)
            generate_scene(root / "data" / "SynthMultiagent", agents=3, frames=90 if quick else 120, size=size, seed=0)
            names, prior_name, alignment = ["synth_agent1", "synth_agent2", "synth_agent3"], "simulated", "sim3"
            cfg = load_config(overrides=(f"dataset.img_size={size[0]}", "local_opt.pixel_stride=2"))
            specs = {n: resolve_sequence(n, data_root=root / "data") for n in names}
        else:
            clip = find_shared_data_root()[0] / "hololens_000"
            if not (clip / "images").is_dir():
                return {"skipped": f"no HoloLens clip at {clip}"}
            names, prior_name, alignment = ["holo_agent1", "holo_agent2"], "rgbd", "se3"
            cfg = load_config(overrides=(f"dataset.img_size={160 if quick else 256}", "local_opt.pixel_stride=8",
                                         "matching.radius=1", "matching.dilation_max=1"))
            specs = {n: resolve_sequence(n) for n in names}
        runs, gts = {}, {}
        for name, spec in specs.items():
            runs[name] = run_agent(spec, root / "agents" / name, make_prior(prior_name, device="cpu"), cfg,
                                   progress=False)
            gts[name] = Trajectory(*open_sequence(spec, cfg.dataset).gt_trajectory(), "gt")
        return _fuse_twice(runs, root, prior_name, cfg, alignment, gts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, smaller synthetic scene, HoloLens at 160 px")
    args = ap.parse_args()
    torch.set_num_threads(1)
    info = print_machine()
    gram = bench_gram(3 if args.quick else 10)
    print(f"\nnormal equations over {gram['matches']} matches ({SIZE[0]}x{SIZE[1]}), 1 torch thread on {info['cpu']}")
    print(f"  float32 {gram['float32_ms']:.1f} ms, float64 {gram['float64_ms']:.1f} ms "
          f"(x{gram['float64_over_float32']:.2f}); Hessian eigenvalue ratio {gram['hessian_eig_ratio']:.1e}, "
          f"float32 Gram error {gram['float32_rel_error']:.1e} relative")
    storage = {}
    for scene in ("synth", "hololens"):
        storage[scene] = res = bench_storage(scene, args.quick)
        print(f"\nsubmap storage, {scene}:")
        if "skipped" in res:
            print(f"  skipped: {res['skipped']}")
            continue
        for label, r in res.items():
            print(f"  {label}: {r['inter_edges']} verified inter-agent edges, mean match fraction "
                  f"{r['inter_match_frac']:.4f}, {r['accepted']} accepted, final cost {r['final_cost']:.4g}, "
                  f"joint ATE {100 * r['joint_ate_m']:.3f} cm")
    print(json.dumps({"gram": {k: round(v, 6) if isinstance(v, float) else v for k, v in gram.items()},
                      "storage": storage}, default=float))


if __name__ == "__main__":
    main()
