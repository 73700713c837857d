"""Levenberg-Marquardt and Gauss-Newton for graphs of Python factors, in time linear in the graph.

GTSAM's own optimisers keep their current ``Values`` in C++. Each time one of them evaluates a
Python factor (``gtsam.CustomFactor``, as every factor of this package is), pybind11 finds no
Python object for that ``Values`` and hands the callback a deep copy of all of it. One
linearisation then costs O(factors x variables): a fused map of 1024 keyframes spends 2.2 s of a
3 s Levenberg-Marquardt step copying ``Values``, and the share grows with the map
(docs/factors.md, "Large graphs").

These optimisers take the same steps with the ``Values`` held by Python, which pybind11 passes to
the callbacks by reference, and GTSAM's elimination for the linear systems (multifrontal,
Cholesky where it can, one COLAMD ordering of the whole graph). :class:`LevenbergMarquardt`
follows the rules of ``gtsam.LevenbergMarquardtOptimizer`` with its default parameters
(isotropic damping ``lambda I`` on every variable, a fixed lambda factor, the model-fidelity test),
so a step ends where GTSAM's own step ends, to rounding.

    result = LevenbergMarquardt(graph, initial).optimize()
    result = optimize_as_gtsam(graph, initial, gtsam.LevenbergMarquardtParams())  # GTSAM's params
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from .inputs import number


@dataclass(frozen=True)
class LevenbergMarquardtParams:
    """The damping schedule and stopping rules (GTSAM's defaults).

    Attributes:
        lambda_initial: damping of the first try.
        lambda_factor: damping divided by this after a successful step, multiplied after a failed try.
        lambda_upper_bound: give up on the step once the damping reaches this.
        lambda_lower_bound: the damping never falls below this.
        min_model_fidelity: a step succeeds when the actual cost decrease is more than this fraction
            of the decrease the linear model predicts.
        relative_error_tol: stop trying dampings (and :meth:`LevenbergMarquardt.optimize`) once the
            cost changes by less than this fraction of itself.
    """

    lambda_initial: float = 1e-5
    lambda_factor: float = 10.0
    lambda_upper_bound: float = 1e5
    lambda_lower_bound: float = 0.0
    min_model_fidelity: float = 1e-3
    relative_error_tol: float = 1e-5

    def __post_init__(self) -> None:
        for name in ("lambda_initial", "lambda_factor", "lambda_upper_bound", "min_model_fidelity"):
            number(name, getattr(self, name), positive=True)
        number("lambda_lower_bound", self.lambda_lower_bound, nonnegative=True)
        number("relative_error_tol", self.relative_error_tol, nonnegative=True)


class _Optimizer:
    """What both optimisers share: the graph, its ordering, the current values and cost."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, relative_error_tol: float):
        self.graph = graph
        self.relative_error_tol = number("relative_error_tol", relative_error_tol, nonnegative=True)
        self._values = gtsam.Values(initial)
        self._error = graph.error(self._values)
        self._ordering = gtsam.Ordering.ColamdNonlinearFactorGraph(graph)
        self._iterations = 0

    def values(self) -> gtsam.Values:
        """The current estimate (the optimiser's own object: copy it to keep it across steps)."""
        return self._values

    def error(self) -> float:
        """The graph's cost at :meth:`values`."""
        return self._error

    def iterations(self) -> int:
        """Steps taken so far."""
        return self._iterations

    def _solve(self, linear: gtsam.GaussianFactorGraph) -> gtsam.VectorValues:
        return linear.optimize(self._ordering)

    def optimize(self, max_iterations: int = 100, absolute_error_tol: float = 1e-5, error_tol: float = 0.0
                 ) -> gtsam.Values:
        """Steps until GTSAM's convergence test holds (the cost at most ``error_tol``, or its decrease
        at most ``absolute_error_tol`` or ``relative_error_tol`` of itself, or not finite) or
        ``max_iterations`` steps; returns the estimate."""
        if self._error <= error_tol:
            return self._values
        for _ in range(int(max_iterations)):
            before = self._error
            self.iterate()
            decrease = before - self._error
            if (self._error <= error_tol or decrease <= absolute_error_tol
                    or decrease <= self.relative_error_tol * before or not np.isfinite(self._error)):
                break
        return self._values


class GaussNewton(_Optimizer):
    """Undamped Gauss-Newton steps (``gtsam.GaussNewtonOptimizer``'s)."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, relative_error_tol: float = 1e-5):
        super().__init__(graph, initial, relative_error_tol)

    def iterate(self) -> None:
        """One step: linearise at :meth:`values`, solve, retract."""
        delta = self._solve(self.graph.linearize(self._values))
        self._values = self._values.retract(delta)
        self._error = self.graph.error(self._values)
        self._iterations += 1


class LevenbergMarquardt(_Optimizer):
    """Levenberg-Marquardt steps (``gtsam.LevenbergMarquardtOptimizer``'s rules)."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                 params: LevenbergMarquardtParams = LevenbergMarquardtParams()):
        super().__init__(graph, initial, params.relative_error_tol)
        self.params = params
        self.lambda_ = params.lambda_initial
        self._dims = sorted(self._values.dims().items())

    def _damped(self, linear: gtsam.GaussianFactorGraph) -> gtsam.GaussianFactorGraph:
        """``linear`` with the prior ``sqrt(lambda) I dx = 0`` on every variable."""
        damped = gtsam.GaussianFactorGraph()
        damped.push_back(linear)
        models: dict[int, tuple[np.ndarray, np.ndarray, gtsam.noiseModel.Isotropic]] = {}
        for key, dim in self._dims:
            if dim not in models:
                sigma = 1.0 / np.sqrt(self.lambda_)
                models[dim] = (np.eye(dim), np.zeros(dim), gtsam.noiseModel.Isotropic.Sigma(dim, sigma))
            A, b, model = models[dim]
            damped.push_back(gtsam.JacobianFactor(key, A, b, model))
        return damped

    def _try(self, linear: gtsam.GaussianFactorGraph) -> bool:
        """One damping; True when the step is over (taken, or not worth more tries)."""
        p = self.params
        fidelity, success, stop = 0.0, False, False
        try:
            delta = self._solve(self._damped(linear))
        except RuntimeError:  # GTSAM's indeterminant-system error: damp more
            delta = None
        if delta is not None:
            old_linear = linear.error(gtsam.VectorValues.Zero(delta))
            linear_change = old_linear - linear.error(delta)
            if linear_change >= 0:
                new_values = self._values.retract(delta)
                new_error = self.graph.error(new_values)
                change = self._error - new_error
                if linear_change > np.finfo(float).eps * old_linear:
                    fidelity = change / linear_change
                    success = fidelity > p.min_model_fidelity
                stop = abs(change) < p.relative_error_tol * self._error
        if success:
            self._values, self._error = new_values, new_error
            self.lambda_ = max(p.lambda_lower_bound, self.lambda_ / p.lambda_factor)
            self._iterations += 1
            return True
        if stop:
            return True
        self.lambda_ *= p.lambda_factor
        return self.lambda_ >= p.lambda_upper_bound

    def iterate(self) -> None:
        """One outer step: linearise at :meth:`values`, then damp more until a step succeeds."""
        linear = self.graph.linearize(self._values)
        while not self._try(linear):
            pass


def optimize_as_gtsam(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                      params: gtsam.LevenbergMarquardtParams | gtsam.GaussNewtonParams) -> gtsam.Values:
    """``gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()`` (or Gauss-Newton's for
    ``gtsam.GaussNewtonParams``) with these optimisers: the same damping, tolerances and iteration limit.
    Settings they do not implement (diagonal damping, an adaptive lambda factor, a solver other than
    multifrontal Cholesky, an ordering other than COLAMD) run GTSAM's own optimiser instead."""
    own = (params.getLinearSolverType() == "MULTIFRONTAL_CHOLESKY" and params.getOrderingType() == "COLAMD")
    tols = dict(max_iterations=params.getMaxIterations(), absolute_error_tol=params.getAbsoluteErrorTol(),
                error_tol=params.getErrorTol())
    if isinstance(params, gtsam.LevenbergMarquardtParams):
        if not own or params.getDiagonalDamping() or not params.getUseFixedLambdaFactor():
            return gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
        lm = LevenbergMarquardtParams(params.getlambdaInitial(), params.getlambdaFactor(), params.getlambdaUpperBound(),
                                      params.getlambdaLowerBound(), relative_error_tol=params.getRelativeErrorTol())
        return LevenbergMarquardt(graph, initial, lm).optimize(**tols)
    if not own:
        return gtsam.GaussNewtonOptimizer(graph, initial, params).optimize()
    return GaussNewton(graph, initial, params.getRelativeErrorTol()).optimize(**tols)
