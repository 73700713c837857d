"""The shared graph builder on constructed graphs: the gauge, the unit-scale prior, per-edge statistics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.graph.builder import optimize_keyframes
from gtsam_mamd.kinds import EdgeKind
from tests.graph.constructed import OPT, edge, keyframe, pose, pose_error, world_points

P = world_points()
TRUTH = {0: pose((0, 0, 0), (0, 0, 0)), 1: pose((1, -2, 0.5), (0.2, 0.0, 0.05)),
         2: pose((-1.5, 3, 1), (0.4, 0.1, -0.05))}
#: Initial guesses a few centimetres and degrees off.
NUDGE = pose((0.8, -0.5, 0.6), (0.03, -0.02, 0.04))
EDGES = [edge(0, 1, EdgeKind.SEQUENTIAL), edge(1, 2, EdgeKind.SEQUENTIAL), edge(0, 2)]
SIM3 = ResidualModel()


def _graph(scales=None):
    scales = scales or {}
    return {k: keyframe(k, TRUTH[k] @ sim3.make(np.eye(3), np.zeros(3), scales.get(k, 1.0)), P,
                        T_init=TRUTH[k] if k == 0 else TRUTH[k] @ NUDGE) for k in TRUTH}


def test_gauge_keyframe_stays_put_and_the_others_reach_the_truth():
    kfs = _graph()
    sol = optimize_keyframes(kfs, EDGES, [0], OPT, SIM3)
    assert np.allclose(sol.poses[0], kfs[0].T_wc, rtol=0, atol=1e-12), "the gauge keyframe moved"
    errors = [pose_error(sol.poses[k], TRUTH[k]) for k in (1, 2)]
    assert max(errors) < 1e-4, f"pose errors {errors} after the solve (started at {pose_error(NUDGE, np.eye(4)):.3f})"
    assert sol.error_after < 1e-6 * sol.error_before, (sol.error_before, sol.error_after)
    assert sol.iterations > 0 and all(np.array_equal(kfs[k].T_wc, TRUTH[k] @ NUDGE) for k in (1, 2)), \
        "optimize_keyframes must not modify its keyframes"


def test_fixing_every_node_leaves_nothing_to_solve():
    kfs = _graph()
    sol = optimize_keyframes(kfs, EDGES, [0, 1, 2], OPT, SIM3)
    assert sol.iterations == 0
    assert all(np.allclose(sol.poses[k], kfs[k].T_wc, rtol=0, atol=1e-12) for k in kfs)


@pytest.mark.parametrize("fix_scale", [False, True])
def test_unit_scale_prior_holds_the_scale_that_the_points_disagree_with(fix_scale):
    """Keyframe 2's points are in units 1.25 times smaller: Sim(3) follows them, the SE(3) model holds scale 1."""
    kfs = _graph(scales={2: 1.25})
    sol = optimize_keyframes(kfs, EDGES, [0], OPT, ResidualModel(fix_scale=fix_scale))
    s = float(sim3.scale(sol.poses[2]))
    if fix_scale:
        assert abs(s - 1.0) < 1e-4, f"scale {s} with the unit-scale prior"
        assert abs(float(sim3.scale(sol.poses[1])) - 1.0) < 1e-4
    else:
        assert abs(s - 1.25) < 1e-3, f"scale {s}, the points say 1.25"


def test_edge_stats_single_out_a_false_edge():
    kfs = _graph()
    false = edge(0, 2, shuffle_seed=3)
    edges = EDGES[:2] + [false, dataclasses.replace(EDGES[2], i=1, j=0)]
    sol = optimize_keyframes(kfs, edges, [0], OPT, SIM3, edge_stats=True)
    assert set(sol.edge_costs) == set(sol.edge_inliers) == {(e.i, e.j) for e in edges}
    good = [sol.edge_inliers[(e.i, e.j)] for e in edges if e is not false]
    bad = sol.edge_inliers[(false.i, false.j)]
    assert min(good) > 2 * bad, f"inlier fractions: true edges {good}, false edge {bad}"
    assert sol.edge_costs[(false.i, false.j)] > 10 * max(sol.edge_costs[(e.i, e.j)] for e in edges if e is not false)
    assert optimize_keyframes(kfs, edges, [0], OPT, SIM3).edge_costs == {}


def test_edges_to_unknown_keyframes_are_ignored():
    kfs = _graph()
    sol = optimize_keyframes({k: kfs[k] for k in (0, 1)}, EDGES, [0], OPT, SIM3)
    assert set(sol.poses) == {0, 1} and pose_error(sol.poses[1], TRUTH[1]) < 1e-4
