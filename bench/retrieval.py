"""Retrieval side by side: the ``asmk`` and ``trainingfree-fallback`` methods, and the candidate rule.

Three parts, in one run:

1. **Precision and recall** at k = 3 against ground-truth overlap, for a sweep of ``min_score``, per
   method (below).
2. **Timing and memory per keyframe on the full path** with random weights: an image through a
   random-weight MASt3R encoder of full width (1024-d tokens, ``--enc-depth`` blocks) at 512x384,
   then either the 300 largest-norm tokens into :class:`retrieval.KeyframeIndex` (fallback) or a
   random-weight retrieval head of the official shape (1024-d pre-whitening, 300 tokens) and
   :class:`retrieval.AsmkIndex` over a random ``--words``-word codebook (64k as released). Each
   keyframe queries, then is added, as the agents do. Random weights say nothing of quality.
3. **Candidate rule** (spec §7.2): the agents on the synthetic scene with the predecessor taking one
   of the k slots (MASt3R-SLAM, the default) and kept out of them (``retrieval.exclude_predecessor``):
   loop candidates, loop edges, edges, ATE and time.

Part 1:
A synthetic scene (3 agents) is generated with :func:`gtsam_mamd.data.synth.generate_scene` and
read back through the registry; every ``--stride``-th frame of each agent is a keyframe. For each
prior's retrieval descriptors (``simulated`` tokens; ``rgbd`` RootSIFT, when that prior runs) and
two use cases, the index of each method is queried as the system queries it (ASMK on the simulated
tokens, with a codebook learnt by k-means on the tokens of a second scene of another seed):

- **intra-agent** (the agent's loop closure): keyframe t of an agent queries that agent's
  keyframes 0 .. t-1, excluding its predecessor t-1 (which always gets an edge anyway);
- **cross-agent** (the server): every keyframe queries the keyframes of all other agents.

A retrieved keyframe is a true overlap when the ground-truth overlap (fraction of one view's
surface points visible in the other, from depth and poses) is at least ``--overlap`` in both
directions, as a kept loop edge needs a match fraction of 0.1 both ways. Precision = true hits /
hits; recall = true hits / sum over queries of min(k, number of true overlaps). The index returns
its top k and drops those scoring at or below ``min_score``, so one query per keyframe with
``min_score = -1`` gives every threshold of the sweep exactly.

    python bench/retrieval.py [--quick] [--data-root DIR] [--words 65536] [--enc-depth 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Optional

import faiss
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402
from gtsam_mamd.config import load_config  # noqa: E402
from gtsam_mamd.data.frame import Frame  # noqa: E402
from gtsam_mamd.data.preprocess import network_frames  # noqa: E402
from gtsam_mamd.data.registry import open_sequence, resolve_sequence  # noqa: E402
from gtsam_mamd.data.synth import DATASET_DIR, generate_scene  # noqa: E402
from gtsam_mamd.eval.overlap import depth_overlap  # noqa: E402
from gtsam_mamd.prior import make_prior  # noqa: E402
from gtsam_mamd.prior.retrieval_method import ASMK, ASMK_MIN_SCORE, FALLBACK  # noqa: E402
from retrieval import AsmkIndex, Codebook, KeyframeIndex  # noqa: E402

K = 3
#: min_score sweeps on each method's scale, and the value whose precision/recall the summary reports.
THRESHOLDS = {FALLBACK: (0.0, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.12, 0.15, 0.2, 0.25, 0.3, 0.4),
              ASMK: (0.0, 1e-3, 2e-3, 5e-3, 0.01, 0.02, 0.03, 0.05, 0.08, 0.1, 0.15, 0.2, 0.3)}
REPORTED = {FALLBACK: 0.05, ASMK: ASMK_MIN_SCORE}


def overlap(f_i: Frame, f_j: Frame) -> float:
    """Ground-truth overlap of f_j seen from f_i."""
    return depth_overlap(f_i.depth, f_i.T_wc_gt, f_i.camera, f_j.depth, f_j.T_wc_gt, f_j.camera)


def load_keyframes(root: Path, agents: int, stride: int, img_size: int) -> list[list[Frame]]:
    """Every ``stride``-th network frame of each agent, through the registry and preprocessing."""
    cfg = load_config(overrides=(f"dataset.img_size={img_size}",))
    out = []
    for a in range(1, agents + 1):
        seq = open_sequence(resolve_sequence(f"synth_agent{a}", data_root=root), cfg.dataset)
        out.append([f for k, (f, _) in enumerate(network_frames(seq, cfg)) if k % stride == 0])
    return out


def evaluate(descs: dict[tuple[int, int], np.ndarray], relevant: dict[tuple[tuple[int, int], tuple[int, int]], bool],
             keyframes: list[list[Frame]], cross: bool, codebook: Optional[Codebook] = None
             ) -> tuple[dict, list[float], list[float]]:
    """Precision/recall per threshold, and the scores of true and false candidate pairs (ASMK with a codebook)."""
    dim = next(iter(descs.values())).shape[1]
    if codebook is None:
        index, full, thresholds = KeyframeIndex(dim), KeyframeIndex(dim, shortlist=10_000), THRESHOLDS[FALLBACK]
    else:
        index, full, thresholds = AsmkIndex(codebook), AsmkIndex(codebook), THRESHOLDS[ASMK]
    keys = list(descs)
    results, true_scores, false_scores = [], [], []
    order = keys if cross else sorted(keys, key=lambda key: (key[0], key[1]))
    if cross:
        for key in keys:
            index.add(key[1], key[0], descs[key])
            full.add(key[1], key[0], descs[key])
    for a, t in order:
        if cross:
            allowed = [b for b in range(len(keyframes)) if b != a]
            hits = index.query(descs[(a, t)], k=K, min_score=-1.0, agents=allowed)
            every = full.query(descs[(a, t)], k=10_000, min_score=-1.0, agents=allowed)
            candidates = [(b, s) for b in allowed for s in range(len(keyframes[b]))]
        else:
            exclude = [(a, t - 1)]
            hits = index.query(descs[(a, t)], k=K, min_score=-1.0, exclude=exclude, agents=[a]) if t > 0 else []
            every = full.query(descs[(a, t)], k=10_000, min_score=-1.0, exclude=exclude, agents=[a]) if t > 0 else []
            candidates = [(a, s) for s in range(t - 1)]
            index.add(t, a, descs[(a, t)])
            full.add(t, a, descs[(a, t)])
        n_true = sum(relevant[((a, t), c)] for c in candidates)
        results.append(([(h.score, relevant[((a, t), (h.agent_id, h.keyframe_id))]) for h in hits], n_true))
        for h in every:
            (true_scores if relevant[((a, t), (h.agent_id, h.keyframe_id))] else false_scores).append(h.score)
    sweep = {}
    for thr in thresholds:
        tp = sum(ok for hits, _ in results for s, ok in hits if s > thr)
        n_hits = sum(1 for hits, _ in results for s, _ in hits if s > thr)
        wanted = sum(min(K, n) for _, n in results)
        false_alarm = sum(1 for hits, n in results if n == 0 and any(s > thr for s, _ in hits))
        sweep[thr] = {"precision": tp / n_hits if n_hits else float("nan"), "recall": tp / wanted if wanted else
                      float("nan"), "hits": n_hits, "queries_without_overlap_with_hits": false_alarm}
    return sweep, true_scores, false_scores


def recommend(sweep: dict, min_precision: float = 0.9) -> Optional[float]:
    """The lowest threshold whose precision reaches ``min_precision`` (best recall at that precision)."""
    ok = [t for t in sweep if sweep[t]["hits"] and sweep[t]["precision"] >= min_precision]
    return min(ok) if ok else None


def kmeans_codebook(descs: list[np.ndarray], words: int, seed: int = 0) -> Codebook:
    """A codebook of ``words`` k-means centroids (FAISS) of the stacked (T, d) descriptors."""
    x = np.ascontiguousarray(np.concatenate(descs), dtype=np.float32)
    km = faiss.Kmeans(x.shape[1], min(words, len(x) // 4), niter=20, seed=seed, verbose=False)
    km.train(x)
    return Codebook(km.centroids)


def full_path(n_keyframes: int, words: int, enc_depth: int, seed: int = 0) -> dict:
    """Per-keyframe time and memory of both methods on random-weight networks at 512x384 (part 2)."""
    import time

    import torch

    from gtsam_mamd.prior.mast3r import Mast3r, Mast3rConfig
    from gtsam_mamd.prior.mast3r.retrieval import RetrievalHead, RetrievalHeadConfig

    torch.manual_seed(seed)
    # full-width encoder (the retrieval head reads 1024-d tokens); a small decoder, which retrieval never runs
    config = Mast3rConfig(enc_depth=enc_depth, dec_embed_dim=48, dec_depth=10, dec_num_heads=2)
    model = Mast3r(config).eval()
    head = RetrievalHead(RetrievalHeadConfig(dim=config.enc_embed_dim))
    rng = np.random.default_rng(seed)
    with torch.no_grad():
        q, _ = torch.linalg.qr(torch.randn(config.enc_embed_dim, config.enc_embed_dim, dtype=torch.float64))
        head.prewhiten.p.copy_(q * 0.5)
    centroids = rng.standard_normal((words, head.config.out_dim), dtype=np.float32)
    t0 = time.perf_counter()
    codebook = Codebook(centroids)
    t_codebook = time.perf_counter() - t0
    images = torch.rand(n_keyframes, 3, 384, 512, generator=torch.Generator().manual_seed(seed)) * 2 - 1
    indexes = {FALLBACK: KeyframeIndex(config.enc_embed_dim), ASMK: AsmkIndex(codebook)}
    times = {FALLBACK: [0.0, 0.0, 0.0], ASMK: [0.0, 0.0, 0.0]}  # descriptors, query, add
    t_encoder = 0.0
    for n in range(n_keyframes):
        t0 = time.perf_counter()
        feat = model.encode(images[n:n + 1])[0]
        t_encoder += time.perf_counter() - t0
        for method, index in indexes.items():
            t0 = time.perf_counter()
            if method == ASMK:
                desc = head(feat)[0].numpy()
            else:
                desc = feat[feat.norm(dim=-1).topk(300).indices].numpy()
            t1 = time.perf_counter()
            index.query(desc, k=K, agents=[0])
            t2 = time.perf_counter()
            index.add(n, 0, desc)
            t3 = time.perf_counter()
            for i, dt in enumerate((t1 - t0, t2 - t1, t3 - t2)):
                times[method][i] += dt
    out = {"keyframes": n_keyframes, "tokens": feat.shape[0], "codebook_words": words,
           "codebook_mb": round(codebook.centroids.nbytes / 1e6, 1), "codebook_index_s": round(t_codebook, 3),
           "encoder_ms_per_keyframe": round(1e3 * t_encoder / n_keyframes, 1)}
    for method, index in indexes.items():
        d, qt, a = (1e3 * t / n_keyframes for t in times[method])
        out[method] = {"descriptors_ms": round(d, 2), "query_ms": round(qt, 2), "add_ms": round(a, 2),
                       "total_ms": round(d + qt + a, 2), "kb_per_keyframe": round(index.nbytes / 1e3 / len(index), 1)}
    return out


def candidate_rule(root: Path, frames: int, img_size: int) -> dict:
    """The three synthetic agents under both candidate rules: loops, edges, ATE, time (part 3)."""
    import time

    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.eval.ate import Trajectory, ate

    out = {}
    for name, exclude in (("predecessor_takes_a_slot", False), ("predecessor_excluded", True)):
        cfg = load_config(overrides=(f"dataset.img_size={img_size}", "local_opt.pixel_stride=2",
                                     f"retrieval.exclude_predecessor={str(exclude).lower()}"))
        rows = []
        for a in (1, 2, 3):
            spec = resolve_sequence(f"synth_agent{a}", data_root=root)
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                run = run_agent(spec, tmp, make_prior("simulated", device="cpu"), cfg, progress=False)
                wall = time.perf_counter() - t0
                est = Trajectory.read(Path(tmp) / "trajectory.txt")
            gt = Trajectory(*open_sequence(spec, cfg.dataset).gt_trajectory(), "gt")
            c = run.manifest["counts"]
            rows.append({"keyframes": c["keyframes"], "loop_candidates": c["loop_candidates"],
                         "loop_edges": c["loop_edges"], "edges": c["edges"], "ate_sim3_m": ate(gt, est, "sim3").stats.rmse,
                         "seconds": wall, "graph_s": run.manifest["timings"].get("graph", 0.0),
                         "edges_s": run.manifest["timings"].get("edges", 0.0)})
        out[name] = {key: (round(float(np.mean([r[key] for r in rows])), 4) if key == "ate_sim3_m"
                           else round(float(sum(r[key] for r in rows)), 3)) for key in rows[0]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="128x96, 60 frames per agent")
    ap.add_argument("--data-root", default=None, help="keep the generated scene here (default: a temp dir)")
    ap.add_argument("--size", default="256x192", help="WxH of the generated scene")
    ap.add_argument("--frames", type=int, default=120, help="frames per agent (the loop is the same length)")
    ap.add_argument("--stride", type=int, default=6, help="every n-th frame is a keyframe")
    ap.add_argument("--overlap", type=float, default=0.1, help="ground-truth overlap of a true retrieval")
    ap.add_argument("--sim-words", type=int, default=256, help="k-means codebook size for ASMK on the simulated tokens")
    ap.add_argument("--words", type=int, default=65536, help="random codebook size of the full-path timing (64k as released)")
    ap.add_argument("--enc-depth", type=int, default=2, help="encoder blocks of the random-weight network (24 released)")
    ap.add_argument("--full-keyframes", type=int, default=12, help="keyframes of the full-path timing")
    args = ap.parse_args()
    print_machine()
    W, H = (128, 96) if args.quick else tuple(int(x) for x in args.size.lower().split("x"))
    frames = 60 if args.quick else args.frames
    stride = 3 if args.quick else args.stride
    tmp = None if args.data_root else tempfile.TemporaryDirectory(prefix="bench_retrieval_")
    root = Path(args.data_root or tmp.name)
    generate_scene(root / DATASET_DIR, agents=3, frames=frames, size=(W, H), seed=0)
    keyframes = load_keyframes(root, 3, stride, max(W, H))
    keys = [(a, t) for a, kfs in enumerate(keyframes) for t in range(len(kfs))]
    frame_of = {(a, t): keyframes[a][t] for a, t in keys}
    ov = {(p, q): overlap(frame_of[p], frame_of[q]) for p in keys for q in keys}
    relevant = {(p, q): min(ov[p, q], ov[q, p]) >= args.overlap for p in keys for q in keys}
    print(f"\nscene: 3 agents x {frames} frames at {W}x{H}, keyframe every {stride} frames "
          f"({len(keys)} keyframes); true overlap: >= {args.overlap} both ways; k = {K}")
    priors = {}
    for name in ("simulated", "rgbd"):
        try:
            prior = make_prior(name, device="cpu")
            for f in frame_of.values():
                f.encoding = None  # each prior computes its own encoding (cached on the frame)
            priors[name] = {key: prior.encode(frame_of[key]).retrieval for key in keys}
        except Exception as e:  # the rgbd prior is optional here: report why it was skipped
            print(f"prior {name}: skipped ({type(e).__name__}: {e})")
    # ASMK on the simulated tokens needs a codebook: k-means on the tokens of a scene of another seed
    generate_scene(root / "codebook" / DATASET_DIR, agents=1, frames=frames, size=(W, H), seed=1)
    train = load_keyframes(root / "codebook", 1, 1, max(W, H))[0]
    sim = make_prior("simulated", device="cpu")
    codebook = kmeans_codebook([sim.encode(f).retrieval for f in train], args.sim_words)
    print(f"ASMK on the simulated tokens: {codebook.size}-word k-means codebook from {len(train)} frames of a "
          "scene of another seed")
    summary = {}
    runs = [(name, FALLBACK, descs, None) for name, descs in priors.items()]
    if "simulated" in priors:
        runs.append(("simulated", ASMK, priors["simulated"], codebook))
    for name, method, descs, book in runs:
        for case, cross in (("intra", False), ("cross", True)):
            sweep, ts, fs = evaluate(descs, relevant, keyframes, cross, book)
            rec = recommend(sweep)
            tq = np.percentile(ts, [5, 50]) if ts else [np.nan] * 2
            fq = np.percentile(fs, [50, 95, 99]) if fs else [np.nan] * 3
            print(f"\n{method} on {name} descriptors ({next(iter(descs.values())).shape[1]}-d, "
                  f"{np.mean([len(d) for d in descs.values()]):.0f} per keyframe), {case}-agent:")
            print(f"  scores: true overlaps p5 {tq[0]:.4f} median {tq[1]:.4f} ({len(ts)} pairs); "
                  f"non-overlapping median {fq[0]:.4f} p95 {fq[1]:.4f} p99 {fq[2]:.4f} ({len(fs)} pairs)")
            print(f"  {'min_score':>9s}{'precision':>11s}{'recall':>8s}{'hits':>6s}{'false alarms':>14s}")
            for thr, row in sweep.items():
                print(f"  {thr:9.3f}{row['precision']:11.3f}{row['recall']:8.3f}{row['hits']:6d}"
                      f"{row['queries_without_overlap_with_hits']:14d}")
            at = REPORTED[method]
            cur = sweep[at]
            print(f"  lowest threshold with precision >= 0.9: {rec}; at {at:g}: precision "
                  f"{cur['precision']:.3f}, recall {cur['recall']:.3f}")
            label = f"{name}_{case}" if method == FALLBACK else f"{name}_asmk_{case}"
            summary[label] = {"recommended_min_score": rec, f"precision_at_{at:g}": round(cur["precision"], 3),
                              f"recall_at_{at:g}": round(cur["recall"], 3),
                              "true_score_p5": round(float(tq[0]), 4), "false_score_p99": round(float(fq[2]), 4)}
    n_full = 4 if args.quick else args.full_keyframes
    print(f"\nfull path, random weights, 512x384, {n_full} keyframes (query then add), {args.words}-word codebook, "
          f"{args.enc_depth}-block 1024-d encoder:")
    path = full_path(n_full, args.words, args.enc_depth)
    print(f"  encoder {path['encoder_ms_per_keyframe']} ms/keyframe (shared by both); codebook "
          f"{path['codebook_mb']} MB, FAISS index built in {path['codebook_index_s']} s")
    print(f"  {'method':>22s}{'descriptors ms':>16s}{'query ms':>10s}{'add ms':>8s}{'total ms':>10s}{'kB/keyframe':>13s}")
    for method in (ASMK, FALLBACK):
        r = path[method]
        print(f"  {method:>22s}{r['descriptors_ms']:16.2f}{r['query_ms']:10.2f}{r['add_ms']:8.2f}"
              f"{r['total_ms']:10.2f}{r['kb_per_keyframe']:13.1f}")
    ratio = path[ASMK]["total_ms"] / max(path[FALLBACK]["total_ms"], 1e-9)
    print(f"  asmk / fallback time per keyframe: {ratio:.1f}x")
    print(f"\ncandidate rule on the 3 synthetic agents ({frames} frames, img_size {max(W, H)}; sums over agents, "
          "ATE the mean):")
    rule = candidate_rule(root, frames, max(W, H))
    for name, r in rule.items():
        print(f"  {name:>26s}: " + ", ".join(f"{k} {v}" for k, v in r.items()))
    print(json.dumps({"bench": "retrieval", "size": f"{W}x{H}", "keyframes": len(keys), "k": K, **summary,
                      "full_path": path, "asmk_over_fallback_time": round(ratio, 2), "candidate_rule": rule}))
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
