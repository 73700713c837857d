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

``--false-loops`` measures the false-loop defences instead, on one scene of 3 agents x 30 keyframes
(``--quick``: 3 x 16): after a clean fusion, forged verification-passing inter-agent edges
(:mod:`gtsam_mamd.eval.forged`) numbering 0, 10, 25, 50 and 75 % of the true inter-agent edges are
added, half scattered (true matches pasted onto non-overlapping pairs) and half one consistent
group from one wrong transform of the last agent (60 degrees about the vertical, 1 m off). For
each fraction: the rejection precision and recall against the forged edges, the stage that
rejected them, and the joint keyframe ATE (Sim(3), all agents) against the clean one; with
``--plot PNG`` also a figure of both.

    python bench/fuse.py --false-loops [--quick] [--plot docs/images/false_loops.png]

``--join`` measures a session joining a map (``fuse --map``), on one scene of 4 agents x 30
keyframes (``--quick``: 4 x 12): agents 1 and 2 are fused into map A, then agents 3 and 4 join it
with A's keyframes fixed and again refining everything, side by side with fusing all four from
scratch and with fusing agents 3 and 4 alone (each with a fresh pair cache): wall time, pairs
decoded, the stages' times and the joint keyframe ATE (Sim(3), all agents of the result). The
new agents alone and the two joins run ``--repeat`` times (default 3), alternating, and each keeps
its fastest run. The goal: a join in at most 1.2x the time of fusing the new agents alone.

    python bench/fuse.py --join [--quick] [--repeat N]
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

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


FRACTIONS = (0.0, 0.10, 0.25, 0.50, 0.75)


def keyframe_ate(result) -> float:
    """Joint Sim(3) ATE RMSE (m) of every agent's fused keyframes against their ground truth."""
    from gtsam_mamd.eval.ate import Trajectory, joint_ate

    pairs = {}
    for a in result.buffer.agents:
        kfs = [result.buffer.keyframes[g] for g in a.gids]
        ts = np.array([k.frame.timestamp for k in kfs])
        gt = np.array([k.frame.encoding.arrays["T_wc_gt"] for k in kfs])
        est = np.array([result.poses[g] for g in a.gids])
        pairs[a.name] = (Trajectory(ts, gt, "gt"), Trajectory(ts, est, "fused"))
    return joint_ate(pairs, "sim3").rmse


def scene_submaps(root: Path, name: str, agents: int, K: int, prior, cfg) -> list[str]:
    """A rendered scene of ``agents`` x 2K frames and each agent's submap made from it (:func:`make_submap`)."""
    scene = generate_scene(root / "scene", scene=name, agents=agents, frames=2 * K, size=(128, 96), seed=0)
    rng = np.random.default_rng(K)
    urls = []
    for a in range(agents):
        url = str(root / "submaps" / f"agent{a + 1}")
        write_submap(url, make_submap(scene / f"{name}_part{a + 1}", f"agent{a + 1}", a, prior, cfg, rng))
        urls.append(url)
    return urls


def false_loops(K: int, root: Path, prior, cfg, plot: Optional[str]) -> dict:
    """Rejection precision/recall and joint ATE against the forged fraction (see the docstring)."""
    from gtsam_mamd.eval import forged

    urls = scene_submaps(root, "benchfl", AGENTS, K, prior, cfg)
    cache = PairCache()
    clean = fuse(urls, root / "clean", prior, cfg, cache=cache)
    buf = clean.buffer
    true_inter = [v.edge for v in clean.verified if v.accepted and v.candidate.kind == "inter"]
    proposed = {v.candidate.key for v in clean.verified}
    centre = np.mean([k.frame.encoding.arrays["T_wc_gt"][:3, 3] for k in buf.keyframes.values()], 0) * [1, 1, 0]
    E = forged.vertical_rotation(60.0, [1.0, 0.0, 0.0], centre)
    n_max = int(round(max(FRACTIONS) * len(true_inter)))
    group_all = forged.aliased_group(buf.keyframes, buf.agent_of, AGENTS - 1, E, n_max - n_max // 2, 0.12, proposed)
    scattered_all = forged.wrong_pairs(buf.keyframes, buf.agent_of, n_max, seed=1,
                                       exclude=proposed | {(e.i, e.j) for e in group_all})
    clean_ate = keyframe_ate(clean)
    rows = []
    for frac in FRACTIONS:
        n = int(round(frac * len(true_inter)))
        group = group_all[: n - n // 2]
        scattered = [forged.pasted(i, j, e, "inter")
                     for (i, j), e in zip(scattered_all[: n - len(group)], itertools.cycle(true_inter))]
        run_cache = cache.copy()
        keys = []
        for e in group + scattered:
            keys.append((buf.key_of[e.i], buf.key_of[e.j]))
            run_cache.put(*keys[-1], e)
        t0 = time.perf_counter()
        res = fuse(urls, root / f"forged{int(100 * frac)}", prior, cfg, cache=run_cache, extra_candidates=keys)
        scores = forged.rejection_scores(res.report, keys)
        rows.append({"fraction": frac, "forged": len(keys), "consistent_group": len(group), **scores,
                     "ate_m": keyframe_ate(res), "seconds": time.perf_counter() - t0})
        r = rows[-1]
        print(f"forged {100 * frac:4.0f} % ({r['forged']:>3} edges, {r['consistent_group']} in the consistent group): "
              f"precision {r['precision']:.3f} recall {r['recall']:.3f} (rejected {r['rejected']}: "
              f"{', '.join(f'{k} {v}' for k, v in r['by_stage'].items()) or 'none forged'}) | joint keyframe ATE "
              f"{100 * r['ate_m']:.2f} cm ({r['ate_m'] / clean_ate:.3f} x clean) | {r['seconds']:.1f} s", flush=True)
    if plot:
        plot_false_loops(rows, clean_ate, len(true_inter), plot)
        print(f"plot: {plot}")
    return {"true_inter_edges": len(true_inter), "clean_ate_m": clean_ate, "rows": rows}


def join_bench(K: int, root: Path, prior, cfg, repeat: int = 1) -> dict:
    """Session join against fusing from scratch and the new agents alone (see the docstring); the
    new agents alone and the two joins are run ``repeat`` times, alternating, and each keeps its
    fastest run."""
    from gtsam_mamd.server.join import Join

    urls = scene_submaps(root, "benchjoin", 4, K, prior, cfg)
    old, new = urls[:2], urls[2:]
    rows = {}

    def timed(name: str, submaps, out: str, join=None) -> None:
        cache = PairCache()
        t0 = time.perf_counter()
        res = fuse(submaps, root / out, prior, cfg, cache=cache, join=join)
        row = {"wall_s": time.perf_counter() - t0, "decoded": res.report["cache"]["decoded"],
               "hits": res.report["cache"]["hits"], "keyframes": len(res.poses), "ate_m": keyframe_ate(res),
               "stages_s": {k: round(v, 2) for k, v in res.report["timings"].items()}}
        if name not in rows or row["wall_s"] < rows[name]["wall_s"]:
            rows[name] = row

    timed("scratch", urls, "scratch")
    timed("map_a", old, "map_a")
    for r in range(max(1, repeat)):
        timed("new_alone", new, f"new_alone{r}")
        timed("join_fixed", new, f"join_fixed{r}", Join(str(root / "map_a"), map_fixed=True))
        timed("join_refined", new, f"join_refined{r}", Join(str(root / "map_a"), map_fixed=False))
    return rows


def plot_false_loops(rows: list[dict], clean_ate: float, n_true: int, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [100 * r["fraction"] for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.4))
    ax1.plot(x, [100 * r["ate_m"] for r in rows], "o-", label="with forged edges")
    ax1.axhline(100 * clean_ate, color="grey", ls="--", label="clean")
    ax1.axhline(110 * clean_ate, color="grey", ls=":", label="clean + 10 %")
    ax1.set_xlabel(f"forged edges, % of the {n_true} true inter-agent edges")
    ax1.set_ylabel("joint keyframe ATE [cm]")
    ax1.set_ylim(bottom=0)
    ax1.legend(fontsize=8)
    ax2.plot(x, [r["precision"] for r in rows], "o-", label="precision")
    ax2.plot(x, [r["recall"] for r in rows], "s--", label="recall")
    ax2.set_xlabel("forged edges [%]")
    ax2.set_ylabel("rejection of forged edges")
    ax2.set_ylim(0, 1.05)
    ax2.legend(fontsize=8)
    fig.suptitle("False-loop rejection: half scattered, half one consistent wrong group", fontsize=10)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def slope(x, y) -> float:
    """Exponent b of y ~ x^b, least squares in log-log."""
    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 agents x 6, 12, 24 keyframes")
    ap.add_argument("--sizes", nargs="+", type=int, default=None, help="keyframes per agent (default 50 100 200)")
    ap.add_argument("--edge-workers", type=int, default=os.cpu_count() or 1,
                    help="processes of the parallel edge run (default: one per core)")
    ap.add_argument("--false-loops", action="store_true", help="false-loop rejection against the forged fraction")
    ap.add_argument("--plot", default=None, metavar="PNG", help="--false-loops: write the figure here")
    ap.add_argument("--join", action="store_true", help="a session joining a map, against fusing from scratch")
    ap.add_argument("--repeat", type=int, default=3, help="--join: runs of the timed fusions (the fastest kept)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.join:
        print_machine()
        K = 12 if args.quick else 30
        print(f"config overrides: {' '.join(OVERRIDES)}; 4 agents x {K} keyframes")
        with tempfile.TemporaryDirectory() as tmp:
            rows = join_bench(K, Path(tmp), make_prior("simulated", device="cpu"), load_config(overrides=OVERRIDES),
                              args.repeat)
        alone = rows["new_alone"]["wall_s"]
        print(f"fastest of {args.repeat} alternating runs for new_alone and the joins; stages in s")
        for name, r in rows.items():
            stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stages_s"].items())
            print(f"{name:<13} {r['keyframes']:>4} kfs | {r['wall_s']:6.1f} s ({r['wall_s'] / alone:.2f} x new alone; "
                  f"{stages}) | {r['decoded']:>4} pairs decoded, {r['hits']:>4} from the map | "
                  f"joint keyframe ATE {100 * r['ate_m']:.3f} cm", flush=True)
        print(json.dumps({"bench": "fuse_join", "keyframes_per_agent": K,
                          **{f"{n}_s": round(r["wall_s"], 2) for n, r in rows.items()},
                          **{f"{n}_decoded": r["decoded"] for n, r in rows.items()},
                          **{f"{n}_ate_m": round(r["ate_m"], 5) for n, r in rows.items()},
                          "join_fixed_vs_new_alone": round(rows["join_fixed"]["wall_s"] / alone, 3),
                          "join_refined_vs_new_alone": round(rows["join_refined"]["wall_s"] / alone, 3),
                          "join_fixed_vs_scratch": round(rows["join_fixed"]["wall_s"] / rows["scratch"]["wall_s"], 3)}))
        return
    if args.false_loops:
        print_machine()
        cfg = load_config(overrides=OVERRIDES)
        with tempfile.TemporaryDirectory() as tmp:
            out = false_loops(16 if args.quick else 30, Path(tmp), make_prior("simulated", device="cpu"), cfg, args.plot)
        rows = out["rows"]
        print(json.dumps({"bench": "fuse_false_loops", "true_inter_edges": out["true_inter_edges"],
                          "fractions": [r["fraction"] for r in rows], "precision": [round(r["precision"], 3) for r in rows],
                          "recall": [round(r["recall"], 3) for r in rows], "ate_m": [round(r["ate_m"], 5) for r in rows],
                          "clean_ate_m": round(out["clean_ate_m"], 5),
                          "ate_ratio": [round(r["ate_m"] / out["clean_ate_m"], 3) for r in rows]}))
        return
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
