"""The one keyframe-graph builder and solver, shared by the agent's local graph and the server.

Each stored edge gives two directed sets of dense residuals on the keyframes' *current* fused
canonical pointmaps (MASt3R-SLAM's ``global_opt.py``, see docs/fidelity.md): (i <- j) for every
pixel k of j with ``m = idx_i2j[k]``, and (j <- i) symmetrically. Each set becomes one compressed :class:`factors.RayFactor` (or
:class:`factors.PixelDepthFactor` when the :class:`~gtsam_mamd.frontend.residual.ResidualModel` is
calibrated) in an ordinary ``gtsam.NonlinearFactorGraph``, next to
``gtsam.NonlinearEqualitySimilarity3`` constraints that fix the gauge keyframes in all seven degrees
of freedom. With the model's ``fix_scale`` (metric priors) every other keyframe also gets a
``gtsam.PriorFactorSimilarity3`` that holds its log-scale at 0 (sigma :data:`SCALE_SIGMA`) and leaves
rotation and translation free (sigma :data:`FREE_SIGMA`), and the solved scales are set to exactly 1.
The graph is rebuilt for every solve, because the canonical pointmaps keep changing as frames are
fused; the solver then runs from the current poses: Levenberg-Marquardt with GTSAM's rules
(``solver: lm``), or undamped Gauss-Newton (``solver: gn``) as MASt3R-SLAM's CUDA backend runs it
(``mast3r_slam/backend/src/gn_kernels.cu``), both from :mod:`factors.optimizers`, which take GTSAM's
steps without copying the ``Values`` for every Python factor (linear, not quadratic, in the graph).
Both stop after ``max_iters`` steps or once a step's norm (all free poses' tangent vectors stacked)
falls below ``delta_norm``; LM also stops when the error decreases by less than
:data:`LM_RELATIVE_TOL` of itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping, Optional, Sequence

import gtsam
import numpy as np
import torch

from factors import PixelDepthFactor, RayFactor, sim3
from factors.dense_factor import DenseMatchFactor
from factors.optimizers import GaussNewton, LevenbergMarquardt, LevenbergMarquardtParams
from gtsam_mamd.config import LocalOptConfig
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.graph.edges import Edge

#: Fewest valid matches for a directed residual set to become a factor.
MIN_FACTOR_MATCHES = 16
#: Log-scale sigma of the unit-scale prior of ``fix_scale`` (a 1e-5 relative scale change costs 0.5).
SCALE_SIGMA = 1e-5
#: Rotation (rad) and translation (m) sigma of that prior: so loose that it constrains nothing.
FREE_SIGMA = 1e4


#: ``local_opt.solver`` values: Levenberg-Marquardt (GTSAM's rules), or undamped Gauss-Newton (MASt3R-SLAM).
SOLVERS = ("lm", "gn")
#: LM's relative-error stopping tolerance.
LM_RELATIVE_TOL = 1e-6

_UNIT_SCALE = gtsam.noiseModel.Diagonal.Sigmas(np.array([FREE_SIGMA] * 6 + [SCALE_SIGMA]))


def factor_dtype(device: torch.device) -> torch.dtype:
    """float64 on the CPU (exact Gram compression); float32 on accelerators, as MASt3R-SLAM."""
    return torch.float64 if device.type == "cpu" else torch.float32


def _directed_factor(key_t: int, key_s: int, kf_t: Keyframe, kf_s: Keyframe, idx_t2s: torch.Tensor,
                     valid_s: torch.Tensor, Q_s: torch.Tensor, cfg: LocalOptConfig, model: ResidualModel,
                     weight: float) -> Optional[DenseMatchFactor]:
    """Residuals of the source keyframe's pixels against the target keyframe (target <- source)."""
    stride = max(1, int(cfg.pixel_stride))
    H_s, W_s = kf_s.frame.shape
    k = torch.arange(H_s * W_s, device=idx_t2s.device).reshape(H_s, W_s)[::stride, ::stride].reshape(-1)
    m = idx_t2s.long()[k]
    X_t = model.points(kf_t.pointmap.X, kf_t.frame.camera.K).reshape(-1, 3)[m]
    X_s = model.points(kf_s.pointmap.X, kf_s.frame.camera.K).reshape(-1, 3)[k]
    ok = (valid_s[k] & (kf_t.pointmap.C_mean.reshape(-1)[m] > cfg.C_conf)
          & (kf_s.pointmap.C_mean.reshape(-1)[k] > cfg.C_conf)
          & torch.isfinite(X_t).all(-1) & torch.isfinite(X_s).all(-1) & torch.isfinite(Q_s[k]) & (Q_s[k] > 0))
    if model.calibrated:
        ok &= (X_t[:, 2] > cfg.depth_eps) & (X_s[:, 2] > cfg.depth_eps)
    if int(ok.sum()) < MIN_FACTOR_MATCHES:
        return None
    device = X_t.device
    dtype = factor_dtype(device)
    q = Q_s[k][ok].to(dtype)
    X_t, X_s = X_t[ok].to(dtype), X_s[ok].to(dtype)
    if not model.calibrated:
        return RayFactor(key_t, key_s, X_t, X_s, q, cfg.sigma_ray, model.depth_sigma(X_t, X_s, q, cfg.sigma_dist),
                         cfg.huber, weight=weight, dtype=dtype, device=device)
    H_t, W_t = kf_t.frame.shape
    m_ok = m[ok]
    uv = torch.stack([m_ok % W_t, m_ok // W_t], dim=-1).to(dtype)
    return PixelDepthFactor(key_t, key_s, X_s, uv, torch.log(X_t[:, 2]), q, kf_t.frame.camera.K, cfg.sigma_pixel,
                            model.depth_sigma(X_t, X_s, q, cfg.sigma_depth), cfg.huber, cfg.pixel_border,
                            size=(W_t, H_t), depth_eps=cfg.depth_eps, weight=weight, dtype=dtype, device=device)


def edge_factors(edge: Edge, kf_i: Keyframe, kf_j: Keyframe, key_i: int, key_j: int, cfg: LocalOptConfig,
                 model: ResidualModel, weight: float = 1.0) -> list[DenseMatchFactor]:
    """The (up to) two directed factors of an edge: (i <- j) and (j <- i)."""
    out = [_directed_factor(key_i, key_j, kf_i, kf_j, edge.idx_i2j, edge.valid_j, edge.Q_j, cfg, model, weight),
           _directed_factor(key_j, key_i, kf_j, kf_i, edge.idx_j2i, edge.valid_i, edge.Q_i, cfg, model, weight)]
    return [f for f in out if f is not None]


def _optimizer(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, solver: str
               ) -> GaussNewton | LevenbergMarquardt:
    """The optimiser of ``local_opt.solver``; the loop of :func:`solve_graph` decides when it stops."""
    if solver == "gn":
        return GaussNewton(graph, values)
    if solver == "lm":
        return LevenbergMarquardt(graph, values, LevenbergMarquardtParams(relative_error_tol=LM_RELATIVE_TOL))
    raise ConfigError(f"local_opt.solver: unknown solver '{solver}'; choose one of {', '.join(SOLVERS)}")


def solve_graph(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, solver: str, max_iters: int,
                delta_norm: float) -> tuple[gtsam.Values, int]:
    """Run ``solver`` (one of :data:`SOLVERS`) from ``values``; returns the result and the steps taken.

    Stops after ``max_iters`` steps, when a step's norm ``|dx|`` (GTSAM tangent vectors of all
    variables stacked) is below ``delta_norm`` (MASt3R-SLAM's rule), or, for LM, when the error
    decreases by less than :data:`LM_RELATIVE_TOL` of itself.
    """
    opt = _optimizer(graph, values, solver)
    for _ in range(int(max_iters)):
        before, error = opt.values(), opt.error()  # iterate() replaces the values, never changes them
        opt.iterate()
        step = float(np.linalg.norm(before.localCoordinates(opt.values()).vector()))
        if step < delta_norm:
            break
        if solver == "lm" and (error - opt.error()) < LM_RELATIVE_TOL * error:
            break
    return opt.values(), int(opt.iterations())


@dataclass
class GraphSolution:
    """Result of :func:`optimize_keyframes`.

    Attributes:
        poses: node id -> (4, 4) optimised camera-to-world pose (fixed nodes included).
        error_before, error_after: total robust cost of the graph.
        iterations: solver steps taken.
        edge_costs: (i, j) -> robust cost of that edge's factors after the solve.
        edge_inliers: (i, j) -> fraction of the edge's weighted residual components within the
            robust threshold after the solve.
    """

    poses: dict[int, np.ndarray]
    error_before: float
    error_after: float
    iterations: int
    edge_costs: dict[tuple[int, int], float] = field(default_factory=dict)
    edge_inliers: dict[tuple[int, int], float] = field(default_factory=dict)


def optimize_keyframes(keyframes: Mapping[int, Keyframe], edges: Iterable[Edge], fixed: Iterable[int],
                       cfg: LocalOptConfig, model: ResidualModel,
                       weights: Optional[Mapping[tuple[int, int], float]] = None,
                       initial: Optional[Mapping[int, np.ndarray]] = None,
                       edge_stats: bool = False) -> GraphSolution:
    """Optimise the poses of keyframes connected by edges.

    Args:
        keyframes: node id -> keyframe (its ``T_wc`` is the initial value unless ``initial`` gives one).
        edges: the graph's edges; only edges between nodes of ``keyframes`` are used.
        fixed: node ids held fixed in all 7 DOF (the gauge).
        cfg: sigmas, robust threshold, validity thresholds, ``pixel_stride``, ``solver``, ``max_iters``
            and ``delta_norm``.
        model: the run's residual model; with ``fix_scale`` every free keyframe is held at unit scale,
            and the returned free poses have scale exactly 1.
        weights: optional per-edge factor weights (for graduated non-convexity); default 1.
        initial: optional node id -> initial pose overriding ``keyframes[id].T_wc``.
        edge_stats: also compute each edge's final cost and inlier fraction.

    Returns:
        a :class:`GraphSolution`; keyframes are not modified.
    """
    weights = weights or {}
    initial = initial or {}
    fixed = set(fixed)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    per_edge: dict[tuple[int, int], list[DenseMatchFactor]] = {}
    used: set[int] = set(fixed)
    for e in edges:
        if e.i not in keyframes or e.j not in keyframes:
            continue
        w = float(weights.get((e.i, e.j), 1.0))
        fs = edge_factors(e, keyframes[e.i], keyframes[e.j], e.i, e.j, cfg, model, weight=w)
        per_edge[(e.i, e.j)] = fs
        for f in fs:
            graph.add(f)
        used.update((e.i, e.j))
    for node in sorted(used):
        T = initial.get(node, keyframes[node].T_wc)
        values.insert(node, sim3.to_gtsam(T))
        if node in fixed:
            graph.add(gtsam.NonlinearEqualitySimilarity3(node, sim3.to_gtsam(T)))
        elif model.fix_scale:
            R, t, _ = sim3.decompose(T)
            graph.add(gtsam.PriorFactorSimilarity3(node, sim3.to_gtsam(sim3.make(R, t)), _UNIT_SCALE))
    error_before = graph.error(values)
    iterations = 0
    result = values
    if len(used - fixed) and graph.size() > len(fixed):
        result, iterations = solve_graph(graph, values, cfg.solver, cfg.max_iters, cfg.delta_norm)
    poses = {node: sim3.from_gtsam(result.atSimilarity3(node)) for node in sorted(used)}
    if model.fix_scale:
        poses = {node: (T if node in fixed else sim3.make(*sim3.decompose(T)[:2])) for node, T in poses.items()}
    costs, inliers = {}, {}
    for key, fs in (per_edge.items() if edge_stats else ()):
        costs[key] = sum(f.cost(result) for f in fs)
        comps = [f.whitened(result) for f in fs]
        active = [(c != 0) for c in comps]
        n_active = sum(int(a.sum()) for a in active)
        n_in = sum(int(((c.abs() <= f.k) & a).sum()) for c, a, f in zip(comps, active, fs))
        inliers[key] = n_in / n_active if n_active else 0.0
    return GraphSolution(poses, error_before, graph.error(result), iterations, costs, inliers)


def local_window(edges: Iterable[Edge], newest: Iterable[int], pinned: Iterable[int] = (), free_loops: bool = True
                 ) -> tuple[set[int], set[int], list[Edge]]:
    """The windowed sub-problem of a keyframe graph.

    Args:
        edges: every edge of the graph.
        newest: the window's keyframes (the last W).
        pinned: gauge keyframes, never free.
        free_loops: the keyframes joined to the window by a loop edge (kind other than
            ``sequential``) are free too (``local_opt.window_loops: free``); else they stay fixed.

    Returns:
        (free, fixed, edges): free = the window (and with ``free_loops`` its loop neighbours), minus
        ``pinned``; edges = those with a free end; fixed = their other ends (the window's boundary,
        held where they are). Without ``free_loops`` the problem holds only the window's own edges,
        so its size does not grow with the loops that old keyframes collect.
    """
    edges = list(edges)
    window = set(newest)
    pinned = set(pinned)
    free = set(window)
    for e in edges if free_loops else ():
        if e.kind != "sequential" and (e.i in window or e.j in window):
            free.update((e.i, e.j))
    free -= pinned
    used = [e for e in edges if e.i in free or e.j in free]
    fixed = {n for e in used for n in (e.i, e.j)} - free
    return free, fixed, used


def excess_loops(edges: Sequence[Edge], strength: Callable[[Edge], float], nodes: Iterable[int], K: int
                 ) -> list[Edge]:
    """The loop edges to drop so that each of ``nodes`` keeps its ``K`` strongest.

    Args:
        edges: every edge of the graph.
        strength: an edge's strength (e.g. its match fraction); larger is kept.
        nodes: the keyframes to check (those that just got new loop edges).
        K: most loop edges (kind other than ``sequential``) a keyframe keeps; 0 keeps all.

    Returns:
        the edges to drop, weakest first per node (ties by (i, j)); an edge that is the last one of
        either of its keyframes is kept, so that no keyframe leaves the graph.
    """
    if K <= 0:
        return []
    degree: dict[int, int] = {}
    for e in edges:
        for n in (e.i, e.j):
            degree[n] = degree.get(n, 0) + 1
    drop: list[Edge] = []
    gone: set[int] = set()
    for node in sorted(set(nodes)):
        mine = sorted((e for e in edges if e.kind != "sequential" and node in (e.i, e.j) and id(e) not in gone),
                      key=lambda e: (-strength(e), e.i, e.j))
        for e in mine[K:]:
            if degree[e.i] > 1 and degree[e.j] > 1:
                drop.append(e)
                gone.add(id(e))
                degree[e.i] -= 1
                degree[e.j] -= 1
    return drop
