"""Server-side fusion of the agents' submaps into one globally consistent map (``gtsam-mamd fuse``).

Stages (each timed in the report):

1. ``read``: every submap into the global keyframe buffer (:mod:`.buffer`); bad ones are skipped.
   The keyframes' payloads stay in the store and are decoded when a stage needs them, through a
   cache of at most ``server.memory_budget`` MB (:mod:`.payload_cache`; ``payload_cache`` in the report).
2. ``retrieval``: candidate edges, predecessor, the agents' own, intra- and inter-agent retrieval
   (:mod:`.loops`).
3. ``edges``: decode, match and verify each candidate (cached per keyframe pair).
4. ``align``: per-agent Sim(3) into the global frame from the inter-agent edges, chosen among
   several hypotheses per agent pair by the edges they explain jointly (:mod:`.consistency`;
   one RANSAC consensus per pair, :mod:`.align`, with ``server.align_hypotheses: 1``).
5. ``graph``: one global graph of the shared builder's factors, gauge = the reference agent's first
   keyframe fixed in 7 DOF (and each further component's root), solved with graduated
   down-weighting of inconsistent edges (:mod:`.robust`).
6. ``output``: the fused folder (:mod:`.format`), written atomically through
   :class:`gtsam_mamd.submap.store.Store` (any fsspec URL); ``report.json`` last, with the loops per
   agent pair, rejected edges, residuals, timings, skipped agents and components, and ``outputs``:
   the sha256 of every other file written.

   Crash safety: the output stage first removes an earlier ``report.json``, then writes each file
   atomically and ``report.json`` last. A fusion killed at any point therefore leaves either the
   earlier complete folder (killed before the output stage) or a folder without ``report.json``;
   :func:`read_published` accepts a folder only when its report is there and every output it
   lists matches its checksum.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from factors import sim3
from factors.align import umeyama
from gtsam_mamd.config import Config
from gtsam_mamd.data.ply import ply_bytes
from gtsam_mamd.data.tum import format_tum
from gtsam_mamd.errors import MapError, SubmapError
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.kinds import EdgeKind, LoopStatus
from gtsam_mamd.palette import AGENT_COLOURS, agent_colour  # noqa: F401 (AGENT_COLOURS was defined here)
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.prior.retrieval_method import choose
from gtsam_mamd.server.align import Alignment, estimate_alignment
from gtsam_mamd.server.buffer import GlobalBuffer, KeyframeKey, load_buffer
from gtsam_mamd.server.consistency import consistent_alignment
from gtsam_mamd.server.format import (COMPONENT_PREFIX, KEYFRAME_SCALES, REPORT, TRANSFORMS, component_map,
                                      keyframes_file, trajectory_file)
from gtsam_mamd.server.loops import PairCache, Verified, build_index, propose, verify
from gtsam_mamd.server.payload_cache import PayloadCache, budget_bytes
from gtsam_mamd.server.map_state import check_outputs, state_of, write_state
from gtsam_mamd.server.robust import RobustResult, robust_optimize
from gtsam_mamd.submap.format import sha256
from gtsam_mamd.submap.limits import ReaderLimits
from gtsam_mamd.submap.store import Store
from gtsam_mamd.timing import StageTimer

if TYPE_CHECKING:
    from gtsam_mamd.server.join import Join


@dataclass
class FuseResult:
    """What a fusion produced.

    Attributes:
        out: the output folder.
        report: the content of ``report.json``.
        transforms: the content of ``transforms.json``.
        poses: global id -> fused (4, 4) keyframe pose.
        buffer: the keyframe buffer (agents, ids, skipped submaps).
        alignment: the initial alignment.
        robust: the robust stage's outcome.
        verified: every decoded candidate.
        summary: the one-screen text summary.
    """

    out: str
    report: dict
    transforms: dict
    poses: dict[int, np.ndarray]
    buffer: GlobalBuffer
    alignment: Alignment
    robust: RobustResult
    verified: list[Verified]
    summary: str

    def trajectory(self, agent: str) -> tuple[np.ndarray, np.ndarray]:
        """(F,) timestamps and (F, 4, 4) fused poses of every frame of ``agent`` that has a pose."""
        return frame_poses(self.buffer, self.poses, agent)


def frame_poses(buf: GlobalBuffer, poses: dict[int, np.ndarray], agent: str) -> tuple[np.ndarray, np.ndarray]:
    """Every posed frame of ``agent``: timestamps (F,) and ``T_wk T_kf`` (F, 4, 4) with fused keyframes."""
    a = next(a for a in buf.agents if a.name == agent)
    return a.data.frame_poses(np.array([poses[g] for g in a.gids]).reshape(-1, 4, 4))


def _fit_or(src: np.ndarray, dst: np.ndarray, fallback: Optional[np.ndarray],
            with_scale: bool = True) -> Optional[np.ndarray]:
    """Sim(3) (SE(3) without ``with_scale``) fit of positions src -> dst, or ``fallback`` when they
    are too few or collinear."""
    if len(src) < 3:
        return fallback
    d = np.linalg.svd(src - src.mean(0), compute_uv=False)
    if not d[1] > 1e-9 * max(d[0], 1e-300):
        return fallback
    return umeyama(src, dst, with_scale=with_scale)


def _key(buf: GlobalBuffer, gid: int) -> list:
    name, kf = buf.key_of[gid]
    return [name, kf]


def _pair_name(buf: GlobalBuffer, i: int, j: int) -> str:
    a, b = sorted((buf.agent_of[i], buf.agent_of[j]))
    return f"{buf.agents[a].name}|{buf.agents[b].name}"


def _loop_report(buf: GlobalBuffer, verified: list[Verified], align_rejected: dict, robust: RobustResult,
                 weights: dict) -> tuple[dict, list[dict]]:
    """Per agent pair candidate/verified/accepted/rejected counts, and one record per loop candidate."""
    pairs: dict[str, dict[str, int]] = {}
    records = []
    for v in verified:
        c = v.candidate
        if c.kind == EdgeKind.SEQUENTIAL:
            continue
        key = c.key
        if not v.accepted:
            status = LoopStatus.UNVERIFIED
        elif key in align_rejected:
            status = LoopStatus.REJECTED_ALIGNMENT
        elif key in robust.rejected:
            status = LoopStatus.REJECTED_ROBUST
        else:
            status = LoopStatus.ACCEPTED
        row = pairs.setdefault(_pair_name(buf, c.i, c.j),
                               {"candidates": 0, "verified": 0, "accepted": 0, "rejected": 0})
        row["candidates"] += 1
        row["verified"] += int(v.accepted)
        row["accepted"] += int(status is LoopStatus.ACCEPTED)
        row["rejected"] += int(status.rejected)
        rec = {"i": _key(buf, c.i), "j": _key(buf, c.j), "kind": c.kind, "source": c.source,
               "match_frac": round(v.edge.match_frac, 4), "status": status}
        if key in align_rejected:
            rec["consensus_frac"] = round(align_rejected[key], 4)
        if key in robust.rejected:
            rec["consistency"], rec["threshold"] = (round(x, 4) for x in robust.rejected[key])
        elif key in robust.consistency:
            rec["consistency"] = round(robust.consistency[key], 4)
        if key in robust.inliers:
            rec["inlier_frac"] = round(robust.inliers[key], 4)
        if key in weights:
            rec["weight"] = round(weights[key], 4)
        records.append(rec)
    return dict(sorted(pairs.items())), records


def _map_points(buf: GlobalBuffer, poses: dict[int, np.ndarray], agents: Sequence[int], cfg: Config) -> bytes:
    """PLY bytes of the confident keyframe points of ``agents`` in the global frame."""
    xyz, rgb, who = [], [], []
    stride = max(1, int(cfg.server.map_stride))
    for a in agents:
        for gid in buf.agents[a].gids:
            kf = buf.keyframes[gid]  # through the payload cache
            X = kf.pointmap.X[::stride, ::stride].double().cpu().numpy()
            C = kf.pointmap.C_mean[::stride, ::stride].cpu().numpy()
            keep = (C > cfg.server.map_conf) & np.isfinite(X).all(-1)
            xyz.append(sim3.act(poses[gid], X[keep]))
            colours = np.asarray(kf.frame.rgb)[::stride, ::stride][keep]
            if cfg.server.color_by_agent:
                colours = np.broadcast_to(agent_colour(a), colours.shape)
            rgb.append(colours)
            who.append(np.full(int(keep.sum()), a, dtype=np.uint8))
    if not xyz:
        return ply_bytes(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), {"agent": np.zeros(0, np.uint8)})
    return ply_bytes(np.concatenate(xyz), np.concatenate(rgb), {"agent": np.concatenate(who)})


def _summary(report: dict, out: str) -> str:
    lines = [f"fused {len(report['agents'])} agent(s), {report['counts']['keyframes']} keyframes, "
             f"{report['counts']['frames']} frames -> {out}"
             + (" (shared origin)" if report["shared_origin"] else "")]
    lines.append(f"  {'agent':<22}{'kfs':>5}{'frames':>8}{'comp':>6}{'scale':>8}  placed by")
    for a in report["agents"]:
        lines.append(f"  {a['name']:<22}{a['keyframes']:>5}{a['frames']:>8}{a['component']:>6}"
                     f"{a['scale']:>8.3f}  {a['placed_by']}"
                     + ("" if a["complete"] else " (partial submap: the agent did not finish)"))
    lines.append("  loops per pair (candidates/verified/accepted/rejected):")
    for pair, c in report["loops"].items():
        lines.append(f"    {pair:<40}{c['candidates']:>4}/{c['verified']}/{c['accepted']}/{c['rejected']}")
    rej = report["rejected_edges"]
    lines.append(f"  rejected as outliers: {len(rej)} (alignment "
                 f"{sum(r['status'] == LoopStatus.REJECTED_ALIGNMENT for r in rej)}, "
                 f"robust {sum(r['status'] == LoopStatus.REJECTED_ROBUST for r in rej)})")
    if len(report["components"]) > 1:
        lines.append(f"  components: {len(report['components'])} -- "
                     + "; ".join(", ".join(c) for c in report["components"])
                     + " (agents outside the first are in their own frame, not in map.ply)")
    for s in report["skipped"]:
        lines.append(f"  skipped: {s['reason']}")
    join = report["map"]["join"]
    if join is not None:
        lines.append(f"  joined map {join['parent']}: {len(join['old_agents'])} old agent(s) "
                     f"{'held fixed' if join['map_fixed'] else 'refined'}, {join['carried_edges']} old edges "
                     f"from its stored pairs")
        if join["started_in_map"]:
            lines.append(f"  started in the map (placed at the identity): {', '.join(join['started_in_map'])}")
    res = report["residuals"]
    lines.append(f"  graph cost {res['before']:.4g} -> {res['after']:.4g} ({res['rounds']} robust round(s))")
    t = report["timings"]
    lines.append(f"  time {report['wall_seconds']:.1f} s: edges {t.get('edges', 0):.1f} s "
                 f"({report['cache']['decoded']} decoded, {report['cache']['hits']} cached), "
                 f"graph {t.get('graph', 0):.1f} s")
    return "\n".join(lines)


def initial_poses(buf: GlobalBuffer, alignment: Alignment, warm: Optional[Mapping[KeyframeKey, np.ndarray]] = None,
                  tol_rel: float = 0.05, with_scale: bool = True) -> dict[int, np.ndarray]:
    """Initial global poses: each agent's keyframes moved by its alignment transform.

    With ``warm`` (poses of an earlier fusion, by (agent, keyframe id)), an agent's keyframes that
    have one start from there instead, when those poses are in the current frame (their positions
    within ``tol_rel`` of the agent's extent of the aligned ones, RMS); otherwise (e.g. the agent
    was its own component before) they are first moved by the Sim(3) fit of the warm positions onto
    the aligned ones. Keyframes without a warm pose follow their predecessor by the agent's own
    relative pose. Without ``with_scale`` (metric priors) that fit is SE(3).
    """
    out: dict[int, np.ndarray] = {}
    warm = warm or {}
    for agent in buf.agents:
        T_a = alignment.transforms[agent.index]
        aligned = {g: T_a @ buf.pose(g) for g in agent.gids}
        known = [g for g in agent.gids if buf.key_of[g] in warm]
        if not known:
            out.update(aligned)
            continue
        W = {g: np.asarray(warm[buf.key_of[g]], dtype=np.float64) for g in known}
        p_warm = np.array([W[g][:3, 3] for g in known])
        p_aligned = np.array([aligned[g][:3, 3] for g in agent.gids])
        extent = float(np.linalg.norm(p_aligned.max(0) - p_aligned.min(0)))
        gap = np.sqrt(np.mean(np.sum((p_warm - np.array([aligned[g][:3, 3] for g in known])) ** 2, axis=1)))
        T_fix: Optional[np.ndarray] = np.eye(4)
        if gap > tol_rel * extent:
            T_fix = _fit_or(p_warm, np.array([aligned[g][:3, 3] for g in known]), None, with_scale)
            if T_fix is None:  # too few or collinear: the first warm keyframe's pose relates the frames
                T_fix = aligned[known[0]] @ sim3.inverse(W[known[0]])
        prev: Optional[int] = None
        for g in agent.gids:
            if g in W:
                out[g] = T_fix @ W[g]
            elif prev is None:
                out[g] = aligned[g]
            else:
                out[g] = out[prev] @ sim3.relative(buf.pose(prev), buf.pose(g))
            prev = g
    return out


def fuse(submap_urls: Iterable[Union[str, os.PathLike]], out_url: Union[str, os.PathLike], prior: PointmapPrior,
         cfg: Config, shared_origin: bool = False, cache: Optional[PairCache] = None,
         extra_candidates: Iterable[tuple[KeyframeKey, KeyframeKey]] = (),
         initial: Optional[Mapping[KeyframeKey, np.ndarray]] = None, join: Optional["Join"] = None,
         final: bool = False) -> FuseResult:
    """Fuse agents' submaps into one map and write the outputs (see the module docstring).

    Args:
        submap_urls: submap folders (paths or fsspec URLs); the first usable one is the reference.
        out_url: output folder (path or fsspec URL).
        prior: decodes keyframe pairs; must be the prior the submaps were made with.
        cfg: the run configuration (``server``, ``local_opt``, ``matching``, ``retrieval``, and
            ``use_calib`` with ``fix_scale`` for the residual model; submaps made otherwise are skipped).
        shared_origin: all agents started in one known frame: identity initial transforms.
        cache: decoded pairs to reuse and extend (e.g. across repeated fusions).
        extra_candidates: (agent, keyframe id) pairs added to the candidates (``injected``).
        initial: (agent, keyframe id) -> global pose from an earlier fusion, to warm-start the solve
            (see :func:`initial_poses`).
        join: the map these submaps join (:mod:`.join`): its submaps are fused first, from its state.
        final: mark the output map final (a later join keeps its keyframes fixed by default).

    Raises:
        SubmapError: when no submap is usable (the message lists each one's reason).
    """
    t0 = time.perf_counter()
    timer = StageTimer()
    out = os.fspath(out_url)
    cache = PairCache() if cache is None else cache
    decoded0, hits0 = cache.decoded, cache.hits
    model = ResidualModel.resolve(cfg, prior)
    with timer.stage("read"):
        setup = choose(prior, cfg.retrieval.method, cfg.server.min_score, encodes=False)
        payloads = PayloadCache(budget_bytes(cfg.server.memory_budget))
        made_with = {"prior": prior.name, "use_calib": model.calibrated, "fix_scale": model.fix_scale,
                     "retrieval_method": setup.method}
        if join is not None:
            join.check_output(out)
            join.check_made_with(made_with)
            submap_urls = join.submap_urls(list(submap_urls))
        buf = load_buffer(submap_urls, prior, model, setup.method,
                          ReaderLimits(cfg.server.max_submap_keyframes, cfg.server.max_payload_bytes), payloads)
        if join is not None:
            join.bind(buf)
            join.load_pairs(cache)
    if not buf.agents:
        reasons = "; ".join(f"{s.url}: {s.reason}" for s in buf.skipped) or "no submap given"
        raise SubmapError(f"nothing to fuse: {reasons}")
    made_with["image_size"] = list(buf.agents[0].data.manifest.camera.size)
    with timer.stage("retrieval"):
        candidates = propose(buf, cfg.server, setup.min_score, build_index(buf, cfg.retrieval.index, setup),
                             extra_candidates, None if join is None else join.new)
        if join is not None:
            candidates = join.candidates(buf, candidates)
    with timer.stage("edges"):
        verified = verify(buf, candidates, prior, cfg, cache)
    accepted = [v.edge for v in verified if v.accepted]
    metric = model.fix_scale
    with timer.stage("align"):
        align = consistent_alignment if cfg.server.align_hypotheses > 1 else estimate_alignment
        alignment = align(buf, [e for e in accepted if e.kind == EdgeKind.INTER], cfg.server, shared_origin,
                          with_scale=not metric)
        if join is not None:
            alignment = join.anchor(buf, alignment)
    align_rejected = {k: f for p in alignment.pairs for k, f in p.edge_fracs.items() if k in p.rejected}
    graph_edges = [e for e in accepted if (e.i, e.j) not in align_rejected]
    start = initial_poses(buf, alignment, initial, cfg.server.align_inlier_rel, with_scale=not metric)
    fixed = [buf.agents[comp[0]].gids[0] for comp in alignment.components]
    solved = graph_edges
    if join is not None:
        start = join.start(buf, alignment, start)
        fixed = join.fixed(buf, alignment, fixed)
        solved = join.graph_edges(fixed, graph_edges)
    opt = dataclasses.replace(cfg.local_opt, max_iters=cfg.server.max_iters)
    with timer.stage("graph"):
        robust = robust_optimize(buf.keyframes, solved, fixed, opt, cfg.server, model, start)
    poses = {g: robust.solution.poses.get(g, start[g]) for g in buf.keyframes}
    if join is not None:
        poses = join.poses(buf, alignment, poses, start)
    with timer.stage("output"):
        transforms = _transforms(buf, alignment, poses, with_scale=not metric)
        store = Store(out)
        store.remove(REPORT)  # from here until the new report, the folder does not look complete
        outputs: dict[str, str] = {}

        def put(rel: str, blob: bytes) -> None:
            store.write_bytes(rel, blob)
            outputs[rel] = sha256(blob)

        for agent in buf.agents:
            ts, P = frame_poses(buf, poses, agent.name)
            put(trajectory_file(agent.name), format_tum(ts, P).encode())
            put(keyframes_file(agent.name), format_tum(agent.data.timestamp, [poses[g] for g in agent.gids]).encode())
        for k, comp in enumerate(alignment.components):
            put(component_map(k), _map_points(buf, poses, comp, cfg))
        current = {component_map(k) for k in range(1, len(alignment.components))}
        for name in store.listdir():  # components of an earlier fusion into this folder
            if name.startswith(COMPONENT_PREFIX) and name not in current:
                store.remove(name)
        put(TRANSFORMS, json.dumps(transforms, indent=2).encode())
        components = [[buf.agents[a].name for a in comp] for comp in alignment.components]
        write_state(put, state_of(buf, poses, transforms, components, verified, made_with, final,
                                  None if join is None else join.parent), verified, buf)
    loops, records = _loop_report(buf, verified, align_rejected, robust, robust.weights)
    sol = robust.solution
    report = {
        "reference": buf.agents[0].name,
        "shared_origin": bool(shared_origin),
        "residual": {"kind": model.kind, "fix_scale": model.fix_scale},
        "agents": [{"name": a.name, "url": a.url, "keyframes": len(a.gids),
                    "frames": int((a.data.frames["kf"] >= 0).sum()),
                    "component": alignment.component[a.index],
                    "scale": transforms["agents"][a.name]["scale"],
                    "placed_by": _placed_by(buf, alignment, a.index),
                    "complete": a.data.manifest.complete} for a in buf.agents],
        "skipped": [{"url": s.url, "reason": s.reason} for s in buf.skipped],
        "components": components,
        "map": {"final": bool(final), "join": None if join is None else join.record(buf)},
        "counts": {"keyframes": len(buf), "frames": sum(int((a.data.frames["kf"] >= 0).sum()) for a in buf.agents),
                   "candidates": len(candidates), "verified": sum(v.accepted for v in verified),
                   "graph_edges": len(graph_edges) - len(robust.rejected),
                   "sequential": sum(e.kind == EdgeKind.SEQUENTIAL for e in graph_edges)},
        "loops": loops,
        "rejected_edges": [r for r in records if r["status"].rejected],
        "edges": records,
        "alignment": [{"agents": [buf.agents[p.a].name, buf.agents[p.b].name], "edges": len(p.edge_fracs),
                       "rejected": len(p.rejected), "inlier_points": p.inliers,
                       "rmse": None if p.T_ab is None else p.rmse} for p in alignment.pairs],
        "residuals": {"initial": robust.rounds[0].error_before, "before": sol.error_before, "after": sol.error_after,
                      "rounds": len(robust.rounds), "per_round": [r.to_dict() for r in robust.rounds],
                      "median_consistency": float(np.median(list(robust.consistency.values())))
                      if robust.consistency else None},
        "cache": {"decoded": cache.decoded - decoded0, "hits": cache.hits - hits0},
        "payload_cache": payloads.stats(),
        "timings": timer.as_dict(),
        "outputs": outputs,
    }
    report["wall_seconds"] = round(time.perf_counter() - t0, 3)
    summary = _summary(report, out)
    report["summary"] = summary
    store.write_bytes(REPORT, json.dumps(report, indent=2).encode())
    return FuseResult(out, report, transforms, poses, buf, alignment, robust, verified, summary)


def read_published(out_url: Union[str, os.PathLike]) -> Optional[dict]:
    """The report of a complete fused folder, or None when the folder is absent or incomplete.

    Complete: ``report.json`` is there, parses, and every file in its ``outputs`` exists with
    that sha256 (a fusion killed during its output stage leaves no report; see the module docstring).
    """
    store = Store(out_url)
    if not store.exists(REPORT):
        return None
    try:
        report = json.loads(store.read_bytes(REPORT))
        if not isinstance(report, dict):
            return None
        check_outputs(store, report)
    except (json.JSONDecodeError, UnicodeDecodeError, MapError):
        return None
    return report


def _placed_by(buf: GlobalBuffer, alignment: Alignment, a: int) -> str:
    if a == 0:
        return "reference"
    if alignment.shared_origin:
        return "shared origin"
    if alignment.components[alignment.component[a]][0] == a:
        return "own frame (no inter-agent edge to the reference)"
    parent = next(p for p, c in alignment.tree if c == a)
    return f"inter-agent edges with {buf.agents[parent].name}"


def _transforms(buf: GlobalBuffer, alignment: Alignment, poses: dict[int, np.ndarray], with_scale: bool = True) -> dict:
    """transforms.json: per agent the initial, estimated and fused Sim(3) into the global frame.

    ``T_fused`` is the Sim(3) fit (SE(3) without ``with_scale``, metric priors) of the agent's own
    keyframe positions onto its fused ones; ``keyframe_scales`` the scale of each fused keyframe
    pose, which its TUM line drops.
    """
    agents = {}
    for a in buf.agents:
        local = np.array([buf.pose(g)[:3, 3] for g in a.gids])
        fused = np.array([poses[g][:3, 3] for g in a.gids])
        T0 = alignment.transforms[a.index]
        T_fused = _fit_or(local, fused, T0, with_scale)
        comp = alignment.component[a.index]
        agents[a.name] = {"component": comp, "frame_of": buf.agents[alignment.components[comp][0]].name,
                          "T_initial": T0.tolist(), "T_estimated": alignment.estimated[a.index].tolist(),
                          "T_fused": T_fused.tolist(), "scale": float(sim3.scale(T_fused)),
                          KEYFRAME_SCALES: [float(sim3.scale(poses[g])) for g in a.gids]}
    return {"convention": "p_global = T p_agent (4x4 Sim(3), p = s R p + t)",
            "reference": buf.agents[0].name, "shared_origin": alignment.shared_origin, "agents": agents}
