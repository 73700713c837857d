"""Multi-hypothesis agent alignment scored by pairwise consistency (PCM-style).

The per-pair RANSAC of :mod:`.align` keeps one consensus per agent pair. Perceptual aliasing
(two similar rooms) breaks it: a *consistent* group of false inter-agent loops, all agreeing on
one wrong agent transform, can outnumber the true edges of one pair, win that pair's RANSAC and
get the true edges rejected. What such a group cannot do is agree with the *other* agents: the
true transforms close every cycle of agents, a wrong one does not.

So this stage keeps several hypotheses and decides jointly, as pairwise consistency maximisation
(PCM, Mangelson et al. 2018; used by Kimera-Multi and Swarm-SLAM) does:

1. **Hypotheses per pair.** RANSAC (:func:`.align.fit_pair`) on the pair's edges gives the first
   hypothesis and its supporting edges; RANSAC again on the edges it rejected gives the next,
   up to ``server.align_hypotheses``.
2. **Candidate placements per agent.** From the reference agent (identity), each agent's
   candidate Sim(3)s into the reference frame are the chains of hypotheses that reach it
   (``T_a H_ab`` for every candidate of a placed agent ``a``), breadth first, at most
   :data:`MAX_CANDIDATES` per agent, the best supported first.
3. **Joint choice.** One candidate per agent is chosen to maximise the number of inter-agent
   edges that *all* the chosen transforms explain (an edge is explained when at least
   ``server.align_min_inliers`` of its matched points land within ``server.align_inlier_rel`` of
   their depth of each other), ties broken by explained points: exhaustively when there are at most
   :data:`MAX_COMBINATIONS` combinations, else by coordinate ascent from the best-supported
   candidates. The edge counts per agent pair and candidate pair are computed once.
4. **Result.** Edges that the chosen transforms do not explain are rejected (status
   ``rejected_alignment`` in the report, with their ``consensus_frac``); each agent's transform is
   refitted on its explained edges' points. Agents no hypothesis chain reaches form their own
   components, handled the same way from their lowest index, as in :mod:`.align`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from factors import sim3
from factors.align import umeyama
from gtsam_mamd.config import ServerConfig
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.server.align import Alignment, PairFit, fit_pair, matched_points
from gtsam_mamd.server.buffer import GlobalBuffer

#: Candidate transforms kept per agent.
MAX_CANDIDATES = 6
#: Above this many joint combinations, coordinate ascent replaces the exhaustive search.
MAX_COMBINATIONS = 4096


@dataclass
class _EdgePoints:
    """An inter-agent edge's matched points in its two agents' world frames (agent a < agent b)."""

    key: tuple[int, int]
    a: int
    b: int
    P_a: np.ndarray
    P_b: np.ndarray
    depth: np.ndarray


def _edge_points(buf: GlobalBuffer, e: Edge, cfg: ServerConfig) -> _EdgePoints:
    P_i, P_j = matched_points(e, buf.keyframes[e.i], buf.keyframes[e.j], cfg.align_points)
    ai, aj = buf.agent_of[e.i], buf.agent_of[e.j]
    T_i, T_j = buf.pose(e.i), buf.pose(e.j)
    W_i, W_j = sim3.act(T_i, P_i), sim3.act(T_j, P_j)
    d_i = np.linalg.norm(P_i, axis=1) * float(sim3.scale(T_i))
    d_j = np.linalg.norm(P_j, axis=1) * float(sim3.scale(T_j))
    if ai < aj:
        return _EdgePoints((e.i, e.j), ai, aj, W_i, W_j, d_i)
    return _EdgePoints((e.i, e.j), aj, ai, W_j, W_i, d_j)


def _fraction(p: _EdgePoints, T_a: np.ndarray, T_b: np.ndarray, rel: float) -> np.ndarray:
    """Per point: does it agree under the placements T_a, T_b (into one frame)?"""
    if len(p.P_a) == 0:
        return np.zeros(0, bool)
    gap = np.linalg.norm(sim3.act(T_a, p.P_a) - sim3.act(T_b, p.P_b), axis=1)
    return gap < rel * p.depth * float(sim3.scale(T_a))


def _hypotheses(buf: GlobalBuffer, a: int, b: int, edges: list[Edge], cfg: ServerConfig,
                with_scale: bool) -> list[tuple[np.ndarray, int]]:
    """(T_ab, supporting edges) hypotheses of one pair (b's frame into a's), by repeated RANSAC."""
    out = []
    remaining = list(edges)
    while remaining and len(out) < max(1, int(cfg.align_hypotheses)):
        fit = fit_pair(buf, a, b, remaining, cfg, with_scale=with_scale)
        if fit.T_ab is None:
            break
        rejected = set(fit.rejected)
        support = len(remaining) - len(rejected)
        if support <= 0:
            break
        out.append((fit.T_ab, support))
        remaining = [e for e in remaining if (e.i, e.j) in rejected]
    return out


def _same(T: np.ndarray, others: Iterable[np.ndarray], tol: float = 1e-3) -> bool:
    return any(np.abs(T - U).max() < tol * max(1.0, np.abs(U).max()) for U in others)


def consistent_alignment(buf: GlobalBuffer, inter_edges: Iterable[Edge], cfg: ServerConfig,
                         shared_origin: bool = False, with_scale: bool = True) -> Alignment:
    """Per-agent Sim(3) transforms chosen jointly among several hypotheses per pair (module docstring).

    Args:
        buf: the keyframe buffer (poses in each agent's own frame).
        inter_edges: the accepted inter-agent edges.
        cfg: ``align_hypotheses``, ``align_points``, ``align_inlier_rel``, ``align_iterations``,
            ``align_min_inliers``.
        shared_origin: use identity transforms (the estimates are still computed and reported).
        with_scale: Sim(3) hypotheses and refits; False for metric priors: SE(3).
    """
    inter_edges = list(inter_edges)
    by_pair: dict[tuple[int, int], list[Edge]] = {}
    for e in inter_edges:
        a, b = sorted((buf.agent_of[e.i], buf.agent_of[e.j]))
        by_pair.setdefault((a, b), []).append(e)
    hyps = {p: _hypotheses(buf, p[0], p[1], es, cfg, with_scale) for p, es in sorted(by_pair.items())}
    points = {(e.i, e.j): _edge_points(buf, e, cfg) for e in inter_edges}
    n_agents = len(buf.agents)
    estimated: dict[int, np.ndarray] = {}
    component: dict[int, int] = {}
    components: list[list[int]] = []
    for root in range(n_agents):
        if root in estimated:
            continue
        cands = _candidates(root, n_agents, hyps, set(estimated))
        chosen = _choose(cands, by_pair, points, cfg)
        members = sorted(chosen, key=lambda x: (x != root, x))
        for x in members:
            estimated[x] = _refit(x, chosen, by_pair, points, cfg, with_scale) if x != root else np.eye(4)
            component[x] = len(components)
        components.append(members)
    pairs, tree = _pair_fits(buf, by_pair, points, estimated, component, components, cfg)
    transforms = {a: np.eye(4) for a in estimated} if shared_origin else estimated
    return Alignment(transforms, estimated, component, components, tree, pairs, shared_origin)


def _candidates(root: int, n_agents: int, hyps: dict, taken: set[int]) -> dict[int, list[tuple[np.ndarray, int]]]:
    """Agent -> candidate (transform into root's frame, support) reached from ``root`` by hypothesis chains."""
    cands: dict[int, list[tuple[np.ndarray, int]]] = {root: [(np.eye(4), 0)]}
    frontier = [root]
    while frontier:
        grown: dict[int, list[tuple[np.ndarray, int]]] = {}
        for a in frontier:
            for (p, q), hs in hyps.items():
                if a not in (p, q):
                    continue
                b = q if a == p else p
                if b in taken or b == root:
                    continue
                for T_a, s_a in cands[a]:
                    for H, support in hs:
                        T_b = T_a @ (H if a == p else sim3.inverse(H))
                        grown.setdefault(b, []).append((T_b, support + s_a))
        frontier = []
        for b, new in grown.items():
            old = cands.setdefault(b, [])
            for T, s in sorted(new, key=lambda ts: -ts[1]):
                if len(old) < MAX_CANDIDATES and not _same(T, [U for U, _ in old]):
                    old.append((T, s))
                    if b not in frontier:
                        frontier.append(b)
    return cands


def _choose(cands: dict[int, list[tuple[np.ndarray, int]]], by_pair: dict, points: dict,
            cfg: ServerConfig) -> dict[int, np.ndarray]:
    """One candidate per agent maximising (explained edges, explained points) over the pairs among them."""
    agents = sorted(cands)
    score: dict[tuple[int, int, int, int], tuple[int, int]] = {}
    for (a, b), edges in by_pair.items():
        if a not in cands or b not in cands:
            continue
        for ca, (T_a, _) in enumerate(cands[a]):
            for cb, (T_b, _) in enumerate(cands[b]):
                n_e = n_p = 0
                for e in edges:
                    ok = _fraction(points[(e.i, e.j)], T_a, T_b, cfg.align_inlier_rel)
                    if ok.size and ok.mean() >= cfg.align_min_inliers:
                        n_e, n_p = n_e + 1, n_p + int(ok.sum())
                score[(a, ca, b, cb)] = (n_e, n_p)

    def total(pick: dict[int, int]) -> tuple[int, int]:
        s = [score.get((a, pick[a], b, pick[b]), (0, 0)) for a, b in by_pair if a in pick and b in pick]
        return (sum(x[0] for x in s), sum(x[1] for x in s))

    sizes = [len(cands[a]) for a in agents]
    if int(np.prod(sizes)) <= MAX_COMBINATIONS:
        best = max((dict(zip(agents, combo)) for combo in itertools.product(*[range(n) for n in sizes])),
                   key=lambda pick: (total(pick), [-pick[a] for a in agents]))
    else:
        best = {a: 0 for a in agents}
        improved = True
        while improved:
            improved = False
            for a in agents:
                for c in range(len(cands[a])):
                    trial = {**best, a: c}
                    if total(trial) > total(best):
                        best, improved = trial, True
    return {a: cands[a][best[a]][0] for a in agents}


def _refit(x: int, chosen: dict[int, np.ndarray], by_pair: dict, points: dict, cfg: ServerConfig,
           with_scale: bool) -> np.ndarray:
    """Agent x's transform refitted on the agreeing points of its explained edges to the other chosen agents."""
    src, dst = [], []
    for (a, b), edges in by_pair.items():
        if x not in (a, b) or a not in chosen or b not in chosen:
            continue
        for e in edges:
            p = points[(e.i, e.j)]
            ok = _fraction(p, chosen[a], chosen[b], cfg.align_inlier_rel)
            if not ok.size or ok.mean() < cfg.align_min_inliers:
                continue
            if x == b:
                src.append(p.P_b[ok]), dst.append(sim3.act(chosen[a], p.P_a[ok]))
            else:
                src.append(p.P_a[ok]), dst.append(sim3.act(chosen[b], p.P_b[ok]))
    if not src or sum(len(s) for s in src) < 3:
        return chosen[x]
    return umeyama(np.concatenate(src), np.concatenate(dst), with_scale=with_scale)


def _pair_fits(buf: GlobalBuffer, by_pair: dict, points: dict, placed: dict[int, np.ndarray],
               component: dict[int, int], components: list[list[int]], cfg: ServerConfig):
    """Per pair, the fit implied by the chosen placements (edge fractions, rejections), and a tree for reports."""
    fits: list[PairFit] = []
    weight: dict[tuple[int, int], int] = {}
    for (a, b), edges in sorted(by_pair.items()):
        fit = PairFit(a, b, None)
        same = component[a] == component[b]
        inl, err = 0, []
        for e in edges:
            p = points[(e.i, e.j)]
            ok = _fraction(p, placed[a], placed[b], cfg.align_inlier_rel) if same else np.zeros(0, bool)
            frac = float(ok.mean()) if ok.size else 0.0
            fit.edge_fracs[(e.i, e.j)] = frac
            if frac < cfg.align_min_inliers:
                fit.rejected.append((e.i, e.j))
            else:
                inl += int(ok.sum())
                err.append(np.linalg.norm(sim3.act(placed[a], p.P_a[ok]) - sim3.act(placed[b], p.P_b[ok]), axis=1))
        if same and inl:
            fit.T_ab = sim3.inverse(placed[a]) @ placed[b]
            fit.inliers = inl
            e_all = np.concatenate(err) / float(sim3.scale(placed[a]))
            fit.rmse = float(np.sqrt(np.mean(e_all ** 2)))
            weight[(a, b)] = inl
        fits.append(fit)
    tree: list[tuple[int, int]] = []
    for members in components:
        for x in members[1:]:
            links = [(w, -min(p), p[0] if p[1] == x else p[1]) for p, w in weight.items() if x in p]
            before = [link for link in links if link[2] in members[:members.index(x)] or link[2] == members[0]]
            parent = max(before or links)[2] if (before or links) else members[0]
            tree.append((parent, x))
    return fits, tree
