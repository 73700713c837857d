"""Graduated non-convexity (GNC) for graphs that hold dense factors, with GTSAM's parameters.

``gtsam.GncLMOptimizer`` cannot run on a graph with ``CustomFactor``s: it re-weights each factor
through ``NoiseModelFactor::cloneWithNewNoiseModel``, which calls the C++ ``clone()`` that
``CustomFactor`` does not implement, so ``gtsam.GncLMOptimizer(graph, initial, gtsam.GncLMParams())``
raises ``RuntimeError: NonlinearFactor::clone(): Attempting to clone factor with no clone()
implemented!``. :class:`GncOptimizer` is the same algorithm (Yang et al., "Graduated
Non-Convexity for Robust Spatial Perception", RA-L 2020, as in GTSAM's ``GncOptimizer.h``) over
the factors' weights: our dense factors are re-weighted through :meth:`DenseMatchFactor.clone` and
their ``weight``, GTSAM's own factors through ``cloneWithNewNoiseModel``.

A dense factor is judged as the relative Sim(3) pose it measures. GNC's residual of a factor
is its error, which for a dense factor sums thousands of per-match costs; a true edge still holds
a few wrong matches (its own robust loss handles them) whose cost alone would exceed any
chi-square threshold. So the residual of a dense factor is its cost above the best its own
matches allow, ``u2 = f.error(x) - f.error(x*)``, where ``x*`` is the relative pose that fits the
factor alone (:func:`best_fit_cost`, solved once from the initial values). Near ``x*`` that is
``0.5 d^T H d`` for the factor's 7x7 information H and the pose difference d, like a
``BetweenFactorSimilarity3`` with H as its noise model, so the threshold is the same,
``0.5 chi2inv(alpha, 7)``. Both use the factor's information, ``weight`` included: that is why a
dense factor at ``weight=1``, whose information counts every ray as independent, outweighs
calibrated odometry and keeps false loops, and why the default ``weight="auto"`` works beside
GTSAM's own factors (docs/factors.md, Weights).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Sequence, Union

import gtsam
import numpy as np

from .dense_factor import DenseMatchFactor, dense_factor_of
from .optimizers import optimize_as_gtsam

BaseParams = Union[gtsam.LevenbergMarquardtParams, gtsam.GaussNewtonParams]
#: Degrees of freedom of a dense factor's GNC residual: the relative Sim(3) pose it measures.
POSE_DOF = 7


def best_fit_cost(f: DenseMatchFactor, values: gtsam.Values) -> float:
    """The cost of ``f`` at the relative pose its own matches fit best: Levenberg-Marquardt on ``f``
    alone from its poses in ``values``, its first key held where it is (a two-key factor)."""
    keys = f.keys()
    v, g = gtsam.Values(), gtsam.NonlinearFactorGraph()
    for k in keys:
        v.insert(k, values.atSimilarity3(k))
    if len(keys) == 2:
        g.add(gtsam.NonlinearEqualitySimilarity3(keys[0], values.atSimilarity3(keys[0])))
    g.add(f)
    return min(f.cost(gtsam.LevenbergMarquardtOptimizer(g, v).optimize()), f.cost(values))


def chi2inv(alpha: float, dof: int) -> float:
    """Quantile of the chi-square distribution (Wilson-Hilferty; within 1 % for dof >= 1)."""
    z = NormalDist().inv_cdf(alpha)
    a = 2.0 / (9.0 * dof)
    return float(dof * (1.0 - a + z * np.sqrt(a)) ** 3)


@dataclass
class GncParams:
    """GTSAM's ``GncParams`` (same names and defaults as the 4.3 wheel's ``GncLMParams``).

    Attributes:
        lossType: ``gtsam.GncLossType.TLS`` (truncated least squares) or ``GM`` (Geman-McClure).
        maxIterations: outer GNC iterations.
        muStep: factor by which the non-convexity parameter mu changes per iteration.
        relativeCostTol, weightsTol: convergence tolerances on the cost and (TLS) on binary weights.
        knownInliers, knownOutliers: factor indices whose weights are fixed at 1 or 0.
        scheduler: ``gtsam.GncScheduler.Linear`` or ``SuperLinear`` (TLS only).
        muMax: upper bound of mu (SuperLinear).
        baseOptimizerParams: parameters of the inner Levenberg-Marquardt (or Gauss-Newton) solves.
    """

    lossType: gtsam.GncLossType = gtsam.GncLossType.TLS
    maxIterations: int = 100
    muStep: float = 1.4
    relativeCostTol: float = 1e-5
    weightsTol: float = 1e-4
    knownInliers: Sequence[int] = ()
    knownOutliers: Sequence[int] = ()
    scheduler: gtsam.GncScheduler = gtsam.GncScheduler.Linear
    muMax: float = 1e16
    baseOptimizerParams: BaseParams = field(default_factory=gtsam.LevenbergMarquardtParams)

    @classmethod
    def from_gtsam(cls, p) -> "GncParams":
        """From a ``gtsam.GncLMParams`` or ``gtsam.GncGaussNewtonParams``."""
        return cls(p.lossType, int(p.maxIterations), float(p.lambdaStep), float(p.relativeCostTol),
                   float(p.weightsTol), list(p.knownInliers), list(p.knownOutliers), p.scheduler,
                   float(p.lambdaMax), p.baseOptimizerParams)


class GncOptimizer:
    """GTSAM's GNC loop on a graph that may hold dense factors (see the module docstring).

    Args:
        graph: a ``gtsam.NonlinearFactorGraph`` or a sequence of factors. Dense factors are found
            whether or not Python still references them (:func:`factors.dense_factor_of`); other
            ``CustomFactor``s can only be known inliers.
        initial: initial values; every inner solve starts from them, as in GTSAM.
        params: :class:`GncParams`, or a ``gtsam.GncLMParams`` / ``gtsam.GncGaussNewtonParams``.
    """

    def __init__(self, graph, initial: gtsam.Values, params=None):
        if params is None:
            params = GncParams()
        elif not isinstance(params, GncParams):
            params = GncParams.from_gtsam(params)
        self.params = params
        self.initial = gtsam.Values(initial)
        factors = [graph.at(i) for i in range(graph.size())] if isinstance(graph, gtsam.NonlinearFactorGraph) \
            else list(graph)
        n = len(factors)
        for i in list(params.knownInliers) + list(params.knownOutliers):
            if not 0 <= int(i) < n:
                raise ValueError(f"GncParams: factor index {i} is not in the graph of {n} factors")
        self._known = {int(i): 1.0 for i in params.knownInliers} | {int(i): 0.0 for i in params.knownOutliers}
        self._factors, dofs, self._floor = [], [], {}
        for i, f in enumerate(factors):
            f = dense_factor_of(f) or f
            if isinstance(f, DenseMatchFactor):
                self._floor[i] = best_fit_cost(f, self.initial)
                dofs.append(POSE_DOF)
            elif type(f) is gtsam.CustomFactor or not hasattr(f, "cloneWithNewNoiseModel"):
                if self._known.get(i) != 1.0:
                    raise ValueError(f"factor {i} ({type(f).__name__}) cannot be re-weighted: it is not a dense "
                                     f"factor of this package and GTSAM cannot clone a CustomFactor; list factor "
                                     f"{i} in knownInliers")
                dofs.append(f.dim())
            else:
                noise = f.noiseModel()
                if isinstance(noise, gtsam.noiseModel.Robust):
                    f = f.cloneWithNewNoiseModel(noise.noise())
                dofs.append(f.dim())
            self._factors.append(f)
        self._dofs = np.asarray(dofs)
        self.weights = np.array([self._known.get(i, 1.0) for i in range(n)])
        self.setInlierCostThresholdsAtProbability(0.99)

    # ---- GTSAM's accessors -----------------------------------------------------------------
    def setInlierCostThresholds(self, th) -> None:
        """Largest cost ``f.error(x)`` of an inlier: one number, or one per factor."""
        self.barcSq = np.broadcast_to(np.asarray(th, dtype=np.float64), (len(self._factors),)).copy()

    def setInlierCostThresholdsAtProbability(self, alpha: float) -> None:
        """Thresholds ``0.5 chi2inv(alpha, dof)`` (dof: 7 for a dense factor, else dim)."""
        self.barcSq = np.array([0.5 * chi2inv(alpha, int(d)) for d in self._dofs])

    def getInlierCostThresholds(self) -> np.ndarray:
        return self.barcSq.copy()

    def setWeights(self, w) -> None:
        w = np.asarray(w, dtype=np.float64)
        if w.shape != self.weights.shape:
            raise ValueError(f"setWeights: {w.shape} weights for {len(self.weights)} factors")
        self.weights = w.copy()

    def getWeights(self) -> np.ndarray:
        return self.weights.copy()

    # ---- the algorithm ---------------------------------------------------------------------
    def weighted_graph(self, weights: np.ndarray) -> gtsam.NonlinearFactorGraph:
        """The graph with factor i's cost and information scaled by ``weights[i]``."""
        g = gtsam.NonlinearFactorGraph()
        for i, (f, w) in enumerate(zip(self._factors, weights)):
            if isinstance(f, DenseMatchFactor):
                c = f.clone()
                c.weight = f.weight * float(w)
                g.add(c)
            elif self._known.get(i) == 1.0 and not hasattr(f, "cloneWithNewNoiseModel"):
                g.add(f)
            else:
                info = float(w) * f.noiseModel().information()
                g.add(f.cloneWithNewNoiseModel(gtsam.noiseModel.Gaussian.Information(info)))
        return g

    def _solve(self, graph: gtsam.NonlinearFactorGraph) -> gtsam.Values:
        return optimize_as_gtsam(graph, self.initial, self.params.baseOptimizerParams)

    def _errors(self, values: gtsam.Values) -> np.ndarray:
        """GNC's residual ``u2`` of each factor: its error, or a dense factor's error above its best fit."""
        out = []
        for i, f in enumerate(self._factors):
            if isinstance(f, DenseMatchFactor):
                out.append(max(f.cost(values) - self._floor[i], 0.0))
            else:
                out.append(f.error(values))
        return np.array(out)

    def _init_mu(self) -> float:
        r, c = self._errors(self.initial), self.barcSq
        free = np.array([i not in self._known for i in range(len(r))], dtype=bool)
        if self.params.lossType == gtsam.GncLossType.GM:
            return float(np.max(2.0 * r[free] / c[free], initial=0.0))
        ex = 2.0 * r - c
        ok = free & (ex > 0)
        if not ok.any():
            return -1.0
        return max(float(np.min(c[ok] / ex[ok])), 1e-6)

    def _update_weights(self, values: gtsam.Values, mu: float) -> np.ndarray:
        w = self.weights.copy()
        u2 = self._errors(values)
        for i in range(len(w)):
            if i in self._known:
                w[i] = self._known[i]
                continue
            c = self.barcSq[i]
            if self.params.lossType == gtsam.GncLossType.GM:
                w[i] = (mu * c / (u2[i] + mu * c)) ** 2
            elif self.params.scheduler == gtsam.GncScheduler.SuperLinear:
                hi = (mu + 1.0) ** 2 / mu ** 2 * c
                w[i] = 1.0 if u2[i] <= c else 0.0 if u2[i] >= hi else \
                    np.clip(np.sqrt(c / u2[i]) * (mu + 1.0) - mu, 0.0, 1.0)
            else:
                lo, hi = mu / (mu + 1.0) * c, (mu + 1.0) / mu * c
                w[i] = 1.0 if u2[i] <= lo else 0.0 if u2[i] >= hi else \
                    np.clip(np.sqrt(c * mu * (mu + 1.0) / u2[i]) - mu, 0.0, 1.0)
        return w

    def _next_mu(self, mu: float) -> float:
        p = self.params
        if p.lossType == gtsam.GncLossType.GM:
            return max(1.0, mu / p.muStep)
        if p.scheduler == gtsam.GncScheduler.SuperLinear:
            return min((np.sqrt(mu) if mu < 1 else mu) * p.muStep, p.muMax)
        return mu * p.muStep

    def _converged(self, mu: float, cost: float, prev: float) -> bool:
        p = self.params
        if abs(cost - prev) / max(prev, 1e-7) < p.relativeCostTol:
            return True
        if p.lossType == gtsam.GncLossType.GM:
            return abs(mu - 1.0) < 1e-9
        return bool(np.all(np.abs(self.weights - np.round(self.weights)) <= p.weightsTol))

    def optimize(self) -> gtsam.Values:
        """Run GNC; the final weights are in :meth:`getWeights` (about 0 for outliers)."""
        p = self.params
        if p.lossType == gtsam.GncLossType.GM and p.scheduler != gtsam.GncScheduler.Linear:
            raise ValueError("GncParams: the scheduler must be Linear for GM")
        graph = self.weighted_graph(self.weights)
        result = self._solve(graph)
        mu = self._init_mu()
        prev = graph.error(result)
        self.iterations = 0
        if mu <= 0 or len(self._known) == len(self._factors):
            return result
        for self.iterations in range(1, p.maxIterations + 1):
            self.weights = self._update_weights(result, mu)
            graph = self.weighted_graph(self.weights)
            result = self._solve(graph)
            cost = graph.error(result)
            if self._converged(mu, cost, prev):
                break
            mu = self._next_mu(mu)
            prev = cost
        return result
