"""Server fusion cost against the number of keyframes, with edge building and the graph apart.

For each size K, a synthetic scene of 3 agents is rendered (2K frames each, 128x96) and every
agent's submap is made straight from it, so that only the server is measured: every second frame
is a keyframe carrying the ``simulated`` prior's single-view pointmap and encoding, posed in the
agent's first-camera frame by its ground truth perturbed by 0.5 deg and 1 cm per keyframe, and
linked to its predecessor. ``gtsam-mamd``'s fusion then runs on the three submaps, and its own
stage timer gives, side by side: candidate retrieval, edge building (decoding and matching every
candidate pair), alignment and the graph (every robust round's Levenberg-Marquardt solve). The graph's
cost is also given per edge and LM iteration, and the growth of each stage is fitted as a power
of its natural size (pairs for the edges, edges x iterations for the graph). State: the keyframe
buffer's tensors and the pair cache's matches, in MB.

Edge building is then repeated on the same submaps with ``server.edge_workers`` processes (default:
one per core, each with cores / workers torch threads) and a fresh pair cache, and reported against
the serial run as a ratio; the two must decode the same pairs and accept the same edges. Both run
in this one process, one after the other, on a shared machine: compare them, not other runs.

    python bench/fuse.py [--quick] [--sizes 50 100 200] [--edge-workers N]

The default sizes are 3 agents x 50, 100 and 200 keyframes (about half an hour on two CPU cores,
dominated by matching); ``--quick`` uses 3 x 6, 12 and 24.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402
from factors import sim3  # noqa: E402
from gtsam_mamd.config import load_config  # noqa: E402
from gtsam_mamd.data.preprocess import network_frames  # noqa: E402
from gtsam_mamd.data.registry import open_sequence, resolve_sequence  # noqa: E402
from gtsam_mamd.data.synth import generate_scene  # noqa: E402
from gtsam_mamd.prior import make_prior  # noqa: E402
from gtsam_mamd.server import PairCache, fuse  # noqa: E402
from gtsam_mamd.submap.format import STATUS_CODES, AgentInfo, Manifest, PriorInfo, SubmapData  # noqa: E402
from gtsam_mamd.submap.writer import write_submap  # noqa: E402

AGENTS = 3
OVERRIDES = ("dataset.img_size=128", "local_opt.pixel_stride=2", "server.k_intra=1", "server.k_inter=2")
MB = 1e6


def make_submap(seq_dir: Path, name: str, agent_id: int, prior, cfg, rng: np.random.Generator) -> SubmapData:
    """An agent's submap built from ground truth: every second frame a keyframe (see the docstring)."""
    seq = open_sequence(resolve_sequence(str(seq_dir)), cfg.dataset)
    frames = [f for f, _ in network_frames(seq, cfg)][::2]
    T0_inv = sim3.inverse(frames[0].T_wc_gt)
    poses, X, C, enc, ret = [], [], [], [], []
    for k, f in enumerate(frames):
        T = T0_inv @ f.T_wc_gt
        if k:
            xi = np.concatenate([rng.normal(0, np.radians(0.5) / np.sqrt(3), 3), rng.normal(0, 0.01 / np.sqrt(3), 3),
                                 [0.0]])
            T = sim3.retract(T, xi)
        X_k, C_k = prior.mono(f)
        e = prior.encode(f)
        poses.append(T)
        X.append(X_k.cpu().numpy().astype(np.float16))
        C.append(C_k.cpu().numpy().astype(np.float16))
        enc.append(e.arrays)
        ret.append(e.retrieval)
    K = len(frames)
    return SubmapData(
        manifest=Manifest(agent=AgentInfo(agent_id, name), prior=PriorInfo(prior.name), camera=frames[0].camera),
        kf_id=np.arange(K), frame_index=np.array([f.index for f in frames]),
        timestamp=np.array([f.timestamp for f in frames]), T_wc=np.array(poses), X=np.stack(X), C=np.stack(C),
        N=np.ones(K, np.int32), rgb=np.stack([f.rgb for f in frames]),
        encodings={k: np.stack([a[k] for a in enc]) for k in enc[0]}, retrieval=ret,
        frames={"frame_index": np.array([f.index for f in frames]), "timestamp": np.array([f.timestamp for f in frames]),
                "kf": np.arange(K), "T_kf": np.tile(np.eye(4), (K, 1, 1)),
                "status": np.full(K, STATUS_CODES["keyframe"], np.int8)},
        edges=[{"i": k - 1, "j": k, "kind": "sequential"} for k in range(1, K)])


def state_mb(result, cache: PairCache) -> dict[str, float]:
    """Memory held by the keyframe buffer's pointmaps and by the cached matches."""
    kf = sum(k.pointmap.X.nbytes + k.pointmap.C_sum.nbytes for k in result.buffer.keyframes.values())
    return {"keyframes_mb": kf / MB, "cache_mb": cache.nbytes / MB}


def fuse_timed(urls, out: Path, prior, cfg) -> tuple[dict, PairCache, float, object]:
    """One fusion with a fresh pair cache: its report, the cache, wall seconds and the result."""
    cache = PairCache()
    t0 = time.perf_counter()
    result = fuse(urls, out, prior, cfg, cache=cache)
    return result.report, cache, time.perf_counter() - t0, result


def run_size(K: int, root: Path, prior, cfg, edge_workers: int) -> dict:
    scene = generate_scene(root / f"scene{K}", scene=f"bench{K}", agents=AGENTS, frames=2 * K, size=(128, 96), seed=0)
    rng = np.random.default_rng(K)
    urls = []
    for a in range(AGENTS):
        url = str(root / f"submaps{K}" / f"agent{a + 1}")
        write_submap(url, make_submap(scene / f"bench{K}_part{a + 1}", f"agent{a + 1}", a, prior, cfg, rng))
        urls.append(url)
    rep, cache, wall, result = fuse_timed(urls, root / f"fused{K}", prior, cfg)
    par_cfg = copy.deepcopy(cfg)
    par_cfg.server.edge_workers = edge_workers
    par, par_cache, _, _ = fuse_timed(urls, root / f"fused{K}_parallel", prior, par_cfg)
    if par["counts"] != rep["counts"] or par_cache.decoded != cache.decoded:
        raise RuntimeError(f"K={K}: parallel edges differ from serial ({par['counts']} vs {rep['counts']})")
    t = rep["timings"]
    edges = rep["counts"]["graph_edges"]
    iters = sum(r["iterations"] for r in rep["residuals"]["per_round"])
    solves = len(rep["residuals"]["per_round"])
    return {"keyframes": rep["counts"]["keyframes"], "candidates": rep["counts"]["candidates"],
            "decoded": rep["cache"]["decoded"], "graph_edges": edges, "lm_iterations": iters, "solves": solves,
            "retrieval_s": t["retrieval"], "edges_s": t["edges"], "edges_parallel_s": par["timings"]["edges"],
            "edges_speedup": t["edges"] / par["timings"]["edges"], "align_s": t["align"], "graph_s": t["graph"],
            "output_s": t["output"], "wall_s": wall,
            "edges_ms_per_pair": 1e3 * t["edges"] / max(rep["cache"]["decoded"], 1),
            "graph_ms_per_edge_iter": 1e3 * t["graph"] / max(edges * max(iters, 1), 1),
            "rejected": len(rep["rejected_edges"]), **state_mb(result, cache)}


def slope(x, y) -> float:
    """Exponent b of y ~ x^b, least squares in log-log."""
    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 agents x 6, 12, 24 keyframes")
    ap.add_argument("--sizes", nargs="+", type=int, default=None, help="keyframes per agent (default 50 100 200)")
    ap.add_argument("--edge-workers", type=int, default=os.cpu_count() or 1,
                    help="processes of the parallel edge run (default: one per core)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    sizes = args.sizes or ([6, 12, 24] if args.quick else [50, 100, 200])
    print_machine()
    print(f"config overrides: {' '.join(OVERRIDES)}")
    cfg = load_config(overrides=OVERRIDES)
    prior = make_prior("simulated", device="cpu")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for K in sizes:
            rows.append(run_size(K, Path(tmp), prior, cfg, args.edge_workers))
            r = rows[-1]
            print(f"K={AGENTS}x{K}: {r['keyframes']} kfs, {r['decoded']} pairs decoded, {r['graph_edges']} graph edges, "
                  f"{r['lm_iterations']} LM its in {r['solves']} solve(s) | edges {r['edges_s']:.1f} s "
                  f"({r['edges_ms_per_pair']:.0f} ms/pair; {args.edge_workers} workers {r['edges_parallel_s']:.1f} s, "
                  f"{r['edges_speedup']:.2f}x), graph {r['graph_s']:.1f} s "
                  f"({r['graph_ms_per_edge_iter']:.2f} ms/edge/it), retrieval {r['retrieval_s']:.2f} s, "
                  f"align {r['align_s']:.2f} s, total {r['wall_s']:.1f} s | state {r['keyframes_mb']:.1f} MB "
                  f"keyframes + {r['cache_mb']:.1f} MB matches", flush=True)
    growth = {}
    if len(rows) > 1:
        growth = {"edges_s_vs_pairs": slope([r["decoded"] for r in rows], [r["edges_s"] for r in rows]),
                  "graph_s_vs_edge_iters": slope([r["graph_edges"] * max(r["lm_iterations"], 1) for r in rows],
                                                 [r["graph_s"] for r in rows]),
                  "graph_s_vs_edges": slope([r["graph_edges"] for r in rows], [r["graph_s"] for r in rows]),
                  "state_mb_vs_keyframes": slope([r["keyframes"] for r in rows],
                                                 [r["keyframes_mb"] + r["cache_mb"] for r in rows])}
        print("growth exponents (1 = linear): " + ", ".join(f"{k} {v:.2f}" for k, v in growth.items()))
    print(json.dumps({"bench": "fuse", "sizes": sizes, "keyframes": [r["keyframes"] for r in rows],
                      "edges_s": [round(r["edges_s"], 2) for r in rows], "edge_workers": args.edge_workers,
                      "edges_parallel_s": [round(r["edges_parallel_s"], 2) for r in rows],
                      "edges_speedup": [round(r["edges_speedup"], 2) for r in rows], "graph_s": [round(r["graph_s"], 2) for r in rows],
                      "graph_edges": [r["graph_edges"] for r in rows],
                      "graph_ms_per_edge_iter": [round(r["graph_ms_per_edge_iter"], 3) for r in rows],
                      **{k: round(v, 3) for k, v in growth.items()}}))


if __name__ == "__main__":
    main()
