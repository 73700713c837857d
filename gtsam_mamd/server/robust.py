"""Defence against false loops: graduated down-weighting of inconsistent edges around GTSAM's LM.

GTSAM's ``GncOptimizer`` cannot clone our Python dense factors, so graduated non-convexity runs
here, one level up: each round solves the whole graph with per-edge weights
(:func:`gtsam_mamd.graph.builder.optimize_keyframes`), then scores every loop and inter-agent
edge by its *consistency* with the solution: the fraction of its matched canonical points that
land within ``server.align_inlier_rel`` of their depth of each other under the solved poses.
(The builder's per-edge inlier fraction, also reported, is not used to decide: for ray factors
its distance components stay inliers whatever the poses, so it never falls below 1/4.) An edge
scoring below the round's threshold, the larger of ``server.min_inlier_frac`` and a robust outlier
bound ``median - mad_k * 1.4826 MAD`` (capped at half the median), gets the weight
``(r / threshold)^(2 round)``, so the penalty sharpens from round to round while consistent edges
keep weight 1. An edge whose weight falls below :data:`REJECT_WEIGHT` leaves the graph for the next
round, but is still scored against every later solution and comes back when it agrees again, so a
true edge distorted by a false one in an early round is not lost; the edges left out when the
rounds settle (or run out) are the rejected ones. Sequential (odometry) edges are never judged.
Every round starts from the same initial poses, so a false loop's pull in an early round cannot
trap later ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping, Optional

import numpy as np

from factors import sim3
from gtsam_mamd.config import LocalOptConfig, ServerConfig
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.graph.builder import GraphSolution, optimize_keyframes
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.kinds import EdgeKind
from gtsam_mamd.server.align import matched_points

#: Edges whose weight falls below this are rejected (removed from the graph).
REJECT_WEIGHT = 0.05


@dataclass
class RobustRound:
    """One solve of the robust stage: its costs, threshold and the edges it acted on."""

    round: int
    error_before: float
    error_after: float
    iterations: int
    threshold: float
    downweighted: int
    rejected: list[tuple[int, int]] = field(default_factory=list)
    reinstated: list[tuple[int, int]] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"round": self.round, "error_before": self.error_before, "error_after": self.error_after,
                "iterations": self.iterations, "threshold": round(self.threshold, 4),
                "downweighted": self.downweighted, "rejected": [list(k) for k in self.rejected],
                "reinstated": [list(k) for k in self.reinstated]}


@dataclass
class RobustResult:
    """The final solution and what the robust stage did.

    Attributes:
        solution: the last solve (rejected edges removed, remaining weights applied).
        weights: (i, j) -> final weight of down-weighted, kept edges (absent: 1).
        rejected: (i, j) -> (consistency, threshold) of the rejected edges when rejected.
        consistency: (i, j) -> consistency of every judged, kept edge after the final solve.
        inliers: (i, j) -> the builder's residual inlier fraction of every edge after the final solve.
        rounds: one entry per solve.
    """

    solution: GraphSolution
    weights: dict[tuple[int, int], float]
    rejected: dict[tuple[int, int], tuple[float, float]]
    consistency: dict[tuple[int, int], float]
    inliers: dict[tuple[int, int], float]
    rounds: list[RobustRound]


def outlier_threshold(fractions: Iterable[float], cfg: ServerConfig) -> float:
    """The inlier fraction below which an edge counts as an outlier this round."""
    r = np.asarray(list(fractions), dtype=np.float64)
    if r.size == 0:
        return float(cfg.min_inlier_frac)
    med = float(np.median(r))
    mad = 1.4826 * float(np.median(np.abs(r - med)))
    return max(float(cfg.min_inlier_frac), min(med - cfg.mad_k * mad, 0.5 * med))


def consistency(edge: Edge, kf_i: Keyframe, kf_j: Keyframe, T_i: np.ndarray, T_j: np.ndarray, n: int,
                rel: float) -> float:
    """Fraction of (up to ``n``) matched points of an edge that agree in the world under poses T_i, T_j.

    A pair agrees when ``|T_i P_i - T_j P_j| < rel * depth``, with the depth of ``P_i`` in world units.
    """
    P_i, P_j = matched_points(edge, kf_i, kf_j, n)
    if len(P_i) == 0:
        return 0.0
    gap = np.linalg.norm(sim3.act(T_i, P_i) - sim3.act(T_j, P_j), axis=1)
    depth = np.linalg.norm(P_i, axis=1) * float(sim3.scale(T_i))
    return float(np.mean(gap < rel * depth))


def _scores(keyframes: Mapping[int, Keyframe], edges: Iterable[Edge], sol: GraphSolution,
            cfg: ServerConfig) -> dict[tuple[int, int], float]:
    """Consistency of each edge with the solved poses (edges of nodes outside the solution are skipped)."""
    out = {}
    for e in edges:
        if e.i in sol.poses and e.j in sol.poses:
            out[(e.i, e.j)] = consistency(e, keyframes[e.i], keyframes[e.j], sol.poses[e.i], sol.poses[e.j],
                                          cfg.align_points, cfg.align_inlier_rel)
    return out


def robust_optimize(keyframes: Mapping[int, Keyframe], edges: list[Edge], fixed: Iterable[int],
                    opt: LocalOptConfig, cfg: ServerConfig, model: ResidualModel,
                    initial: Optional[Mapping[int, np.ndarray]] = None) -> RobustResult:
    """Solve the global graph with graduated down-weighting and rejection of inconsistent edges.

    Args:
        keyframes: node id -> keyframe.
        edges: the accepted edges; those of kind ``loop`` and ``inter`` are judged.
        fixed: the gauge nodes.
        opt: the graph's sigmas, robust threshold and LM iterations.
        cfg: ``robust_iters``, ``min_inlier_frac``, ``mad_k``, ``align_points``, ``align_inlier_rel``.
        model: the run's residual model.
        initial: node id -> initial pose in the global frame.
    """
    fixed = list(fixed)
    judged = [e for e in edges if e.kind != EdgeKind.SEQUENTIAL]
    weights: dict[tuple[int, int], float] = {}
    excluded: dict[tuple[int, int], tuple[float, float]] = {}
    rounds: list[RobustRound] = []
    n_rounds = max(1, int(cfg.robust_iters))
    for rnd in range(1, n_rounds + 2):
        active = [e for e in edges if (e.i, e.j) not in excluded]
        sol = optimize_keyframes(keyframes, active, fixed, opt, model, weights=weights, initial=initial,
                                 edge_stats=True)
        scores = _scores(keyframes, judged, sol, cfg)
        thr = outlier_threshold([r for k, r in scores.items() if k not in excluded], cfg)
        record = RobustRound(rnd, sol.error_before, sol.error_after, sol.iterations, thr, 0)
        rounds.append(record)
        if rnd > n_rounds:
            break
        new = {k: (1.0 if r >= thr else (r / thr) ** (2 * rnd)) for k, r in scores.items()}
        now_excluded = {k: (scores[k], thr) for k, w in new.items() if w < REJECT_WEIGHT}
        kept = {k: w for k, w in new.items() if k not in now_excluded and w < 1.0}
        record.rejected = sorted(set(now_excluded) - set(excluded))
        record.reinstated = sorted(set(excluded) - set(now_excluded))
        record.downweighted = len(kept)
        settled = (now_excluded.keys() == excluded.keys() and kept.keys() == weights.keys()
                   and all(abs(w - weights[k]) < 1e-3 for k, w in kept.items()))
        if settled:
            break
        weights, excluded = kept, now_excluded
    consistency = {k: r for k, r in scores.items() if k not in excluded}
    return RobustResult(sol, weights, excluded, consistency, dict(sol.edge_inliers), rounds)
