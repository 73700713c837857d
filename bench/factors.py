"""The dense factors' cost, side by side in one run.

1. One factor's ``linearize`` and ``error`` at 10 and 50,000 matches: the compiled kernels
   (numba, ``backend="fast"``, the CPU default when numba is installed) against the torch kernels
   (``backend="torch"``, the reference and the GPU path), as ratios; and what float64 Gram
   accumulation costs over float32 on the torch path (residuals in float32, as on a GPU).
2. Compressed (8-row) against uncompressed (4N-row) RayFactors: linearisation throughput and one
   Levenberg-Marquardt iteration on a chain of keyframes (default 20 keyframes, 10,000 matches
   per edge).
3. One Levenberg-Marquardt step on graphs of 250 to 2000 keyframes (a chain and two loop edges per
   keyframe to keyframes among the 40 before it, 200 matches per edge): GTSAM's optimiser, whose
   every Python-factor call copies all the ``Values``, against :mod:`factors.optimizers`, which takes
   the same step without the copies; the step times, their ratio and each one's growth exponent
   against the keyframes.

    python bench/factors.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gtsam
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402
from factors import PixelDepthFactor, RayFactor, fast, sim3  # noqa: E402
from factors.kernels import ray_dist_residual  # noqa: E402
from factors.optimizers import LevenbergMarquardt  # noqa: E402


def chain_problem(n_kf: int, n_match: int, seed: int = 0):
    """Keyframes along a curve, one RayFactor per consecutive pair (10 % wrong matches)."""
    rng = np.random.default_rng(seed)
    poses = [sim3.make(gtsam.Rot3.Ypr(0.05 * k, 0.01 * k, 0.0).matrix(), [0.2 * k, 0.0, 0.05 * k], 1.0)
             for k in range(n_kf)]
    edges = []
    for k in range(n_kf - 1):
        z = rng.uniform(1.0, 5.0, n_match)
        X_j = np.column_stack([rng.uniform(-0.6, 0.6, (n_match, 2)) * z[:, None], z])
        X_i = sim3.act(sim3.relative(poses[k], poses[k + 1]), X_j) + rng.normal(size=X_j.shape) * 1e-3
        bad = rng.choice(n_match, n_match // 10, replace=False)
        X_i[bad] = X_i[rng.permutation(bad)]
        edges.append((k, k + 1, X_i, X_j, rng.uniform(1.5, 3.0, n_match)))
    init = gtsam.Values()
    for k, T in enumerate(poses):
        init.insert(k, sim3.to_gtsam(T if k == 0 else sim3.retract(T, rng.normal(size=7) * 0.01)))
    return edges, init, poses[0]


def loop_graph(n_kf: int, n_match: int = 200, loops: int = 2, reach: int = 40, seed: int = 0):
    """A chain of ``n_kf`` keyframes with ``loops`` edges from each to random keyframes among the
    ``reach`` before it (revisits of the place around it: the elimination stays linear, so that the
    copies are what grows), one RayFactor per edge, keyframe 0 held by a prior; returns the graph and
    perturbed initial values."""
    rng = np.random.default_rng(seed)
    poses = [sim3.make(gtsam.Rot3.Ypr(0.3 * np.sin(0.05 * k), 0.02, 0.0).matrix(),
                       [np.cos(0.01 * k), np.sin(0.01 * k), 0.01 * k], 1.0) for k in range(n_kf)]
    pairs = [(k, k + 1) for k in range(n_kf - 1)]
    pairs += [(int(i), j) for j in range(2, n_kf)
              for i in max(0, j - 1 - reach) + rng.choice(min(j - 1, reach), min(loops, j - 1), replace=False)]
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(poses[0]), gtsam.noiseModel.Isotropic.Sigma(7, 1e-6)))
    for i, j in pairs:
        z = rng.uniform(1.0, 5.0, n_match)
        X_j = np.column_stack([rng.uniform(-0.6, 0.6, (n_match, 2)) * z[:, None], z])
        X_i = sim3.act(sim3.relative(poses[i], poses[j]), X_j) + rng.normal(size=X_j.shape) * 1e-3
        g.add(RayFactor(i, j, X_i, X_j, rng.uniform(1.5, 3.0, n_match)))
    init = gtsam.Values()
    for k, T in enumerate(poses):
        init.insert(k, sim3.to_gtsam(T if k == 0 else sim3.retract(T, rng.normal(size=7) * 0.01)))
    return g, init


def large_graph_section(sizes) -> dict:
    """One LM step at each size: GTSAM's optimiser and :class:`factors.optimizers.LevenbergMarquardt`."""
    rows = {}
    for n in sizes:
        g, init = loop_graph(n)
        theirs = best_of(lambda: gtsam.LevenbergMarquardtOptimizer(g, init).iterate(), 2)
        ours = best_of(lambda: LevenbergMarquardt(g, init).iterate(), 2)
        a, b = gtsam.LevenbergMarquardtOptimizer(g, init), LevenbergMarquardt(g, init)
        a.iterate()
        b.iterate()
        same = b.values().equals(a.values(), 1e-9)
        rows[n] = {"factors": g.size(), "gtsam_step_s": theirs, "ours_step_s": ours, "ratio": theirs / ours,
                   "same_step": same}
        print(f"  {n} keyframes: GTSAM {theirs:.3f} s, factors.optimizers {ours:.3f} s", file=sys.stderr)
    return rows


def build_graph(edges, T0, compress: bool) -> gtsam.NonlinearFactorGraph:
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorSimilarity3(0, sim3.to_gtsam(T0), gtsam.noiseModel.Isotropic.Sigma(7, 1e-6)))
    for i, j, X_i, X_j, q in edges:
        g.add(RayFactor(i, j, X_i, X_j, q, compress=compress))
    return g


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def per_call(fn, min_time: float = 0.2) -> float:
    """Best-of-5 seconds per call of fn, each sample running for about min_time."""
    fn()
    t0 = time.perf_counter()
    fn()
    reps = max(1, int(min_time / max(time.perf_counter() - t0, 1e-7)))
    return min(best_of(lambda: [fn() for _ in range(reps)], 5) / reps, float("inf"))


def one_factor(n: int, seed: int = 1) -> dict:
    """Per-call seconds of one factor's linearize / error with each backend, at n matches."""
    rng = np.random.default_rng(seed)
    T_ij = sim3.make(gtsam.Rot3.Ypr(0.1, -0.05, 0.02).matrix(), [0.3, 0.0, 0.1], 1.2)
    z = rng.uniform(1.0, 5.0, n)
    X_j = np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)) * z[:, None], z])
    X_i = sim3.act(T_ij, X_j) + rng.normal(size=X_j.shape) * 1e-3
    q = rng.uniform(1.5, 3.0, n)
    K = np.array([[300.0, 0, 160.0], [0, 300.0, 120.0], [0, 0, 1]])
    P = sim3.act(T_ij, X_j)
    uv = P[:, :2] / P[:, 2:] * 300.0 + [160.0, 120.0]
    v = gtsam.Values()
    v.insert(0, sim3.to_gtsam(np.eye(4)))
    v.insert(1, sim3.to_gtsam(sim3.retract(T_ij, rng.normal(size=7) * 0.01)))
    out = {}
    backends = ("fast", "torch") if fast.AVAILABLE else ("torch",)
    for be in backends:
        ray = RayFactor(0, 1, X_i, X_j, q, backend=be)
        pix = PixelDepthFactor(0, 1, X_j, uv, np.log(P[:, 2]), q, K, size=(320, 240), backend=be)
        out[be] = {"ray_linearize": per_call(lambda: ray.linearize(v)), "ray_error": per_call(lambda: ray.error(v)),
                   "pixel_linearize": per_call(lambda: pix.linearize(v))}
    # float64 against float32 Gram accumulation on the torch path (float32 residuals, as on a GPU)
    Xi32, Xj32 = torch.tensor(X_i, dtype=torch.float32), torch.tensor(X_j, dtype=torch.float32)
    e, J = ray_dist_residual(Xi32, Xj32, torch.tensor(T_ij, dtype=torch.float32))
    A = torch.cat([J, e[..., None]], dim=-1).reshape(-1, 8)
    out["gram_f32"] = per_call(lambda: A.T @ A)
    out["gram_f64"] = per_call(lambda: (lambda B: B.T @ B)(A.double()))
    return out


def fixed_cost_section(sizes) -> dict:
    rows = {n: one_factor(n) for n in sizes}
    print("\none factor, per call (fast = compiled numba kernels, torch = torch kernels)")
    if not fast.AVAILABLE:
        print("  numba is not installed: torch only (pip install gtsam-mamd[fast])")
    print(f"{'':28s}{'fast':>12s}{'torch':>12s}{'torch/fast':>12s}")
    for n in sizes:
        r = rows[n]
        for key, label in (("ray_linearize", "RayFactor.linearize"), ("ray_error", "RayFactor.error"),
                           ("pixel_linearize", "PixelDepthFactor.linearize")):
            t = r["torch"][key]
            f = r["fast"][key] if "fast" in r else float("nan")
            print(f"{label + f' {n}':28s}{f * 1e6:10.1f}us{t * 1e6:10.1f}us{t / f:12.1f}")
        print(f"{f'Gram f32 -> f64 {n}':28s}{r['gram_f32'] * 1e6:10.1f}us{r['gram_f64'] * 1e6:10.1f}us"
              f"{r['gram_f64'] / r['gram_f32']:12.2f}  (f64/f32, torch, float32 residuals)")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="5 keyframes, 2,000 matches per edge")
    ap.add_argument("--keyframes", type=int, default=20)
    ap.add_argument("--matches", type=int, default=10000)
    args = ap.parse_args()
    n_kf, n_match = (5, 2000) if args.quick else (args.keyframes, args.matches)
    large_sizes = (100, 200) if args.quick else (250, 500, 1000, 2000)
    print_machine()
    torch.set_num_threads(1)
    sizes = (10, 50000)
    fixed = fixed_cost_section(sizes)
    edges, init, T0 = chain_problem(n_kf, n_match)
    repeats = 3
    rows = {}
    for compress in (True, False):
        name = "compressed" if compress else "uncompressed"
        g = build_graph(edges, T0, compress)
        one = build_graph(edges[:1], T0, compress)
        t_lin1 = best_of(lambda: one.linearize(init), repeats)
        t_lin = best_of(lambda: g.linearize(init), repeats)
        lin = g.linearize(init)
        t_solve = best_of(lambda: lin.optimize(), repeats)

        def lm_iteration():
            gtsam.LevenbergMarquardtOptimizer(g, init, gtsam.LevenbergMarquardtParams()).iterate()

        t_iter = best_of(lm_iteration, repeats)
        opt = gtsam.LevenbergMarquardtOptimizer(g, init, gtsam.LevenbergMarquardtParams())
        t0 = time.perf_counter()
        est = opt.optimize()
        t_full = time.perf_counter() - t0
        rows[name] = {"linearize_matches_per_s": n_match / t_lin1, "graph_linearize_s": t_lin,
                      "linear_solve_s": t_solve, "lm_iteration_s": t_iter, "lm_full_s": t_full,
                      "lm_iterations": opt.iterations(), "final_error": g.error(est),
                      "rows_per_factor": 8 if compress else 4 * n_match}
    print(f"\nchain: {n_kf} keyframes, {n_kf - 1} RayFactors x {n_match} matches (10 % wrong matches)")
    print(f"{'':22s}{'compressed':>14s}{'uncompressed':>14s}{'ratio':>9s}")
    for key, label, fmt in [("rows_per_factor", "rows per factor", "{:14.0f}"),
                            ("linearize_matches_per_s", "linearize [match/s]", "{:14.3g}"),
                            ("graph_linearize_s", "graph linearize [s]", "{:14.4f}"),
                            ("linear_solve_s", "linear solve [s]", "{:14.4f}"),
                            ("lm_iteration_s", "1 LM iteration [s]", "{:14.4f}"),
                            ("lm_full_s", "full LM [s]", "{:14.3f}"),
                            ("lm_iterations", "LM iterations", "{:14.0f}"),
                            ("final_error", "final error", "{:14.6g}")]:
        c, u = rows["compressed"][key], rows["uncompressed"][key]
        ratio = (c / u if key == "linearize_matches_per_s" else u / c) if c and u else float("nan")
        print(f"{label:22s}" + fmt.format(c) + fmt.format(u) + f"{ratio:9.2f}")
    big = large_graph_section(large_sizes)
    print("\none LM step on a chain with 2 loop edges per keyframe within 40 (200 matches per edge): GTSAM's optimiser "
          "against factors.optimizers")
    print(f"{'keyframes':>9s}{'factors':>9s}{'GTSAM s':>10s}{'ours s':>9s}{'ratio':>7s}{'same step':>10s}")
    for n, r in big.items():
        print(f"{n:9d}{r['factors']:9d}{r['gtsam_step_s']:10.3f}{r['ours_step_s']:9.3f}{r['ratio']:7.2f}"
              f"{str(r['same_step']):>10s}")
    ns = list(big)
    growth = {k: float(np.polyfit(np.log(ns), np.log([big[n][k] for n in ns]), 1)[0])
              for k in ("gtsam_step_s", "ours_step_s")}
    print(f"growth exponent against keyframes: GTSAM {growth['gtsam_step_s']:.2f}, factors.optimizers "
          f"{growth['ours_step_s']:.2f}")
    speedup = rows["uncompressed"]["lm_iteration_s"] / rows["compressed"]["lm_iteration_s"]
    small, large = fixed[sizes[0]], fixed[sizes[1]]
    headline = {f"{be}_linearize_us_{n}": fixed[n][be]["ray_linearize"] * 1e6 for n in sizes for be in fixed[n]
                if be in ("fast", "torch")}
    if fast.AVAILABLE:
        headline["torch_over_fast_linearize_small"] = small["torch"]["ray_linearize"] / small["fast"]["ray_linearize"]
        headline["torch_over_fast_linearize_large"] = large["torch"]["ray_linearize"] / large["fast"]["ray_linearize"]
    headline["gram_f64_over_f32_large"] = large["gram_f64"] / large["gram_f32"]
    print(json.dumps({"bench": "factors", "keyframes": n_kf, "matches_per_edge": n_match, **headline,
                      "compressed_linearize_matches_per_s": rows["compressed"]["linearize_matches_per_s"],
                      "uncompressed_linearize_matches_per_s": rows["uncompressed"]["linearize_matches_per_s"],
                      "compressed_lm_iteration_s": rows["compressed"]["lm_iteration_s"],
                      "uncompressed_lm_iteration_s": rows["uncompressed"]["lm_iteration_s"],
                      "lm_iteration_speedup": speedup,
                      "large_graph_keyframes": ns, "large_graph_step_ratio": [round(big[n]["ratio"], 2) for n in ns],
                      "large_graph_growth_gtsam": round(growth["gtsam_step_s"], 2),
                      "large_graph_growth_ours": round(growth["ours_step_s"], 2),
                      "large_graph_same_step": all(r["same_step"] for r in big.values())}))


if __name__ == "__main__":
    main()
