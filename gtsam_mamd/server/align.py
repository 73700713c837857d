"""Initial alignment: each agent's Sim(3) into the global frame, from its inter-agent edges.

Every agent's submap lives in its own frame (its first camera) with its own scale. For each pair
of agents, the matched canonical points of all their accepted inter-agent edges are moved into
the two agents' world frames and one Sim(3) is fitted by Umeyama inside RANSAC
(:func:`factors.align.ransac_umeyama`). The fit is a consistency check across edges as well: an
edge whose points mostly disagree with its pair's consensus is rejected, and the pair is refitted
on the edges that remain. The transforms are then chained along a maximum spanning tree of the
agent graph (weighted by inlier points) from the reference agent, the first one. Agents that no
chain of inter-agent edges reaches form their own components, each in the frame of its own
first agent: they are reported, never placed by guesswork.

With a metric prior (``with_scale=False``: the agents' keyframes have unit scale) every fit is SE(3),
so the transforms keep the agents' metric scale.

With ``shared_origin`` every transform is the identity (agents that started in one known frame,
e.g. run with ``--init-from-gt``); the estimated transforms are still computed and reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Optional

import numpy as np
import torch

from factors import sim3
from factors.align import ransac_umeyama, umeyama
from gtsam_mamd.config import ServerConfig
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.server.buffer import GlobalBuffer

#: Fewest RANSAC inlier points for an agent pair's alignment.
MIN_PAIR_INLIERS = 30


def matched_points(edge: Edge, kf_i: Keyframe, kf_j: Keyframe, n: int, seed: int = 0,
                   C_conf: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Corresponding canonical points of an edge, both directions pooled, up to ``n`` of them.

    Returns:
        (M, 3) float64 points in camera i and the matched (M, 3) points in camera j, M <= n.
    """
    X_i = kf_i.pointmap.X.reshape(-1, 3)
    X_j = kf_j.pointmap.X.reshape(-1, 3)
    C_i = kf_i.pointmap.C_mean.reshape(-1)
    C_j = kf_j.pointmap.C_mean.reshape(-1)
    k_j = torch.nonzero(edge.valid_j, as_tuple=True)[0]
    m_i = edge.idx_i2j.long()[k_j]
    k_i = torch.nonzero(edge.valid_i, as_tuple=True)[0]
    m_j = edge.idx_j2i.long()[k_i]
    rows_i = torch.cat([m_i, k_i])
    rows_j = torch.cat([k_j, m_j])
    ok = (C_i[rows_i] > C_conf) & (C_j[rows_j] > C_conf)
    rows_i, rows_j = rows_i[ok], rows_j[ok]
    if len(rows_i) > n:
        pick = np.sort(np.random.default_rng([seed, edge.i, edge.j]).choice(len(rows_i), n, replace=False))
        pick = torch.as_tensor(pick, device=rows_i.device)
        rows_i, rows_j = rows_i[pick], rows_j[pick]
    P_i = X_i[rows_i].double().cpu().numpy()
    P_j = X_j[rows_j].double().cpu().numpy()
    finite = np.isfinite(P_i).all(1) & np.isfinite(P_j).all(1)
    return P_i[finite], P_j[finite]


@dataclass
class PairFit:
    """The alignment of agent ``b``'s frame into agent ``a``'s (agent indices, ``a < b``).

    Attributes:
        T_ab: (4, 4) Sim(3) mapping b's world points into a's world, or None (no consensus).
        inliers: RANSAC inlier points of the final fit.
        rmse: their RMSE, in a's units.
        edge_fracs: (i, j) -> fraction of that edge's points that fit the consensus.
        rejected: edges whose fraction is below ``align_min_inliers``.
    """

    a: int
    b: int
    T_ab: Optional[np.ndarray]
    inliers: int = 0
    rmse: float = float("nan")
    edge_fracs: dict[tuple[int, int], float] = field(default_factory=dict)
    rejected: list[tuple[int, int]] = field(default_factory=list)


@dataclass
class Alignment:
    """Per-agent transforms into the global frame and the agent components.

    Attributes:
        transforms: agent index -> (4, 4) Sim(3) from the agent's frame into the global frame
            (into its component root's frame when not in the reference component).
        estimated: the same from the fits alone (equal to ``transforms`` unless ``shared_origin``).
        component: agent index -> component id (0 holds the reference agent).
        components: agent indices per component; each component's first entry is its root.
        tree: (parent, child) agent pairs of the spanning tree.
        pairs: the per-pair fits.
        shared_origin: whether ``transforms`` are identities by assumption.
    """

    transforms: dict[int, np.ndarray]
    estimated: dict[int, np.ndarray]
    component: dict[int, int]
    components: list[list[int]]
    tree: list[tuple[int, int]]
    pairs: list[PairFit]
    shared_origin: bool = False

    @property
    def rejected(self) -> list[tuple[int, int]]:
        """Inter-agent edges rejected by the consensus check."""
        return [key for p in self.pairs for key in p.rejected]


def fit_pair(buf: GlobalBuffer, a: int, b: int, edges: list[Edge], cfg: ServerConfig, seed: int = 0,
             with_scale: bool = True) -> PairFit:
    """One agent pair's Sim(3) (SE(3) without ``with_scale``; b's frame into a's) by RANSAC over all
    its edges' matched points."""
    src, dst, owner, depth = [], [], [], []
    for e in edges:
        P_ei, P_ej = matched_points(e, buf.keyframes[e.i], buf.keyframes[e.j], cfg.align_points, seed)
        if buf.agent_of[e.i] == a:
            k_a, P_a, k_b, P_b = e.i, P_ei, e.j, P_ej
        else:
            k_a, P_a, k_b, P_b = e.j, P_ej, e.i, P_ei
        T_a, T_b = buf.pose(k_a), buf.pose(k_b)
        dst.append(sim3.act(T_a, P_a))
        src.append(sim3.act(T_b, P_b))
        depth.append(np.linalg.norm(P_a, axis=1) * float(sim3.scale(T_a)))
        owner.append(np.full(len(P_a), len(owner)))
    fit = PairFit(a, b, None)
    if not edges or sum(len(s) for s in src) < MIN_PAIR_INLIERS:
        return fit
    src_all, dst_all, own = np.concatenate(src), np.concatenate(dst), np.concatenate(owner)
    threshold = cfg.align_inlier_rel * float(np.median(np.concatenate(depth)))
    res = ransac_umeyama(src_all, dst_all, threshold, with_scale=with_scale, iterations=cfg.align_iterations,
                         min_inliers=MIN_PAIR_INLIERS, seed=seed)
    if res is None:
        fit.rejected = [(e.i, e.j) for e in edges]
        fit.edge_fracs = {(e.i, e.j): 0.0 for e in edges}
        return fit
    keep = np.zeros(len(own), bool)
    for n, e in enumerate(edges):
        mine = own == n
        frac = float(res.inliers[mine].mean()) if mine.any() else 0.0
        fit.edge_fracs[(e.i, e.j)] = frac
        if frac < cfg.align_min_inliers:
            fit.rejected.append((e.i, e.j))
        else:
            keep |= mine
    inl = res.inliers & keep
    if inl.sum() < MIN_PAIR_INLIERS:
        fit.rejected = [(e.i, e.j) for e in edges]
        return fit
    fit.T_ab = umeyama(src_all[inl], dst_all[inl], with_scale=with_scale)
    err = np.linalg.norm(sim3.act(fit.T_ab, src_all[inl]) - dst_all[inl], axis=1)
    fit.inliers, fit.rmse = int(inl.sum()), float(np.sqrt(np.mean(err ** 2)))
    return fit


def _spanning_tree(n_agents: int, fits: Iterable[PairFit]):
    """Maximum spanning forest (Prim, weights = inlier points), roots at the lowest agent index."""
    adj: dict[int, list[tuple[int, int, np.ndarray]]] = {a: [] for a in range(n_agents)}
    for f in fits:
        if f.T_ab is not None:
            adj[f.a].append((f.inliers, f.b, f.T_ab))
            adj[f.b].append((f.inliers, f.a, sim3.inverse(f.T_ab)))
    transforms: dict[int, np.ndarray] = {}
    component: dict[int, int] = {}
    components: list[list[int]] = []
    tree: list[tuple[int, int]] = []
    for root in range(n_agents):
        if root in transforms:
            continue
        comp = len(components)
        transforms[root], component[root] = np.eye(4), comp
        members = [root]
        while True:
            # the heaviest edge from the tree to an agent outside it (ties: lowest agent index)
            best = None
            for a in members:
                for w, b, T_ab in adj[a]:
                    if b not in transforms and (best is None or (w, -b) > (best[0], -best[2])):
                        best = (w, a, b, T_ab)
            if best is None:
                break
            _, a, b, T_ab = best
            transforms[b] = transforms[a] @ T_ab
            component[b] = comp
            members.append(b)
            tree.append((a, b))
        components.append(members)
    return transforms, component, components, tree


def estimate_alignment(buf: GlobalBuffer, inter_edges: Iterable[Edge], cfg: ServerConfig,
                       shared_origin: bool = False, with_scale: bool = True) -> Alignment:
    """Per-agent Sim(3) transforms into the global frame (SE(3) without ``with_scale``).

    Args:
        buf: the keyframe buffer (poses in each agent's own frame).
        inter_edges: the accepted inter-agent edges.
        cfg: ``align_points``, ``align_inlier_rel``, ``align_iterations``, ``align_min_inliers``.
        shared_origin: use identity transforms (agents share one known start frame).
        with_scale: fit Sim(3); False for metric priors (unit-scale keyframes): SE(3) fits.
    """
    by_pair: dict[tuple[int, int], list[Edge]] = {}
    for e in inter_edges:
        a, b = sorted((buf.agent_of[e.i], buf.agent_of[e.j]))
        by_pair.setdefault((a, b), []).append(e)
    fits = [fit_pair(buf, a, b, edges, cfg, with_scale=with_scale) for (a, b), edges in sorted(by_pair.items())]
    estimated, component, components, tree = _spanning_tree(len(buf.agents), fits)
    transforms = {a: np.eye(4) for a in estimated} if shared_origin else estimated
    return Alignment(transforms, estimated, component, components, tree, fits, shared_origin)
