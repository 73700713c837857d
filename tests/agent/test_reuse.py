"""Bounded by the place: keyframe reuse on revisits, the capped loop edges and the bounded window."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from factors import sim3
from gtsam_mamd.agent.slam import AgentSLAM
from gtsam_mamd.config import load_config
from gtsam_mamd.data.preprocess import network_frames
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.frontend.keyframes import choose_reference, near_keyframes
from gtsam_mamd.graph.builder import excess_loops, local_window
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.kinds import EdgeKind
from gtsam_mamd.prior import make_prior

#: Frames of the synthetic path that the revisiting runs play forwards, backwards and forwards again.
PATH_FRAMES = 40
PASSES = 3


def _pose(x: float, yaw_deg: float = 0.0) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    return sim3.make(np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]), np.array([x, 0.0, 0.0]))


def test_near_keyframes_keeps_close_poses_that_look_the_same_way_nearest_first():
    proposals = {1: _pose(0.3), 2: _pose(0.1), 3: _pose(0.1, yaw_deg=90.0), 4: _pose(2.0), 5: _pose(-0.2, 20.0)}
    assert near_keyframes(_pose(0.0), proposals, radius=0.5, max_angle_deg=45.0, limit=5) == [2, 5, 1]
    assert near_keyframes(_pose(0.0), proposals, radius=0.5, max_angle_deg=45.0, limit=2) == [2, 5]
    assert near_keyframes(_pose(0.0), proposals, radius=0.05, max_angle_deg=45.0, limit=5) == []


def test_choose_reference_takes_the_largest_overlap_that_passes_the_keyframe_rule():
    assert choose_reference({3: 0.5, 7: 0.8, 9: 0.2}, threshold=0.333) == 7
    assert choose_reference({3: 0.5, 1: 0.5}, threshold=0.333) == 1  # ties: the smaller id
    assert choose_reference({3: 0.2, 9: 0.332}, threshold=0.333) is None  # none passes: a new keyframe
    assert choose_reference({}, threshold=0.333) is None


def _edge(i: int, j: int, kind: str) -> Edge:
    z = torch.zeros(4, dtype=torch.int32)
    b = torch.zeros(4, dtype=torch.bool)
    q = torch.zeros(4, dtype=torch.float32)
    return Edge(i, j, z, b, q, z, b, q, kind)


def _revisit_graph(places: int, passes: int, K: int) -> list[Edge]:
    """The graph of MASt3R-SLAM's keyframe rule on a path of ``places`` played ``passes`` times:
    a new keyframe at every place on every pass, a sequential edge to the previous keyframe and a
    loop edge to every earlier keyframe of the same place, each keyframe keeping its K strongest
    (strength: the newer the stronger)."""
    edges: list[Edge] = []
    strength = {}
    for n in range(places * passes):
        if n:
            edges.append(_edge(n - 1, n, "sequential"))
        loops = [_edge(m, n, "loop") for m in range(n % places, n, places)]
        for e in loops:
            strength[(e.i, e.j)] = float(e.i)
        edges += loops
        drop = excess_loops(edges, lambda e: strength[(e.i, e.j)], {k for e in loops for k in (e.i, e.j)}, K)
        edges = [e for e in edges if all(e is not d for d in drop)]
    return edges


def _window_size(edges: list[Edge], W: int, free_loops: bool) -> tuple[int, int]:
    n = 1 + max(max(e.i, e.j) for e in edges)
    free, fixed, used = local_window(edges, range(n - W, n), {0}, free_loops=free_loops)
    return len(free | fixed), len(used)


def test_excess_loops_keeps_the_k_strongest_and_never_strands_a_keyframe():
    edges = [_edge(0, 1, "sequential"), _edge(0, 2, "loop"), _edge(0, 3, "loop"), _edge(0, 4, "loop"),
             _edge(3, 4, "sequential")]
    strength = {(0, 2): 0.5, (0, 3): 0.2, (0, 4): 0.9}
    drop = excess_loops(edges, lambda e: strength[(e.i, e.j)], [0], K=1)
    assert [(e.i, e.j) for e in drop] == [(0, 3)]  # (0, 2) is keyframe 2's only edge: kept
    assert excess_loops(edges, lambda e: strength[(e.i, e.j)], [0], K=0) == []


def test_windowed_problem_stays_bounded_as_passes_grow():
    W, K = 4, 2
    for passes in (2, 4, 8):
        edges = _revisit_graph(places=6, passes=passes, K=K)
        assert all(sum(e.kind == "loop" and k in (e.i, e.j) for e in edges) <= K
                   for k in {n for e in edges for n in (e.i, e.j)})
        nodes, n_edges = _window_size(edges, W, free_loops=False)
        # the window, its boundary through W x K loops and two sequential ends; at most K loops each
        assert nodes <= W + W * K + 2 and n_edges <= W * (K + 2), (passes, nodes, n_edges)
    # today's rule (loop neighbours free with all their edges, every loop kept) grows with the passes
    grown = [_window_size(_revisit_graph(6, p, K=0), W, free_loops=True) for p in (2, 8)]
    assert grown[1][1] > 2 * grown[0][1], grown


def _revisit(root, rule: str) -> tuple[AgentSLAM, list[int], list[tuple[int, int]]]:
    """The path played forwards, backwards, forwards; returns the agent, its keyframe count after each
    pass and its (switches of reference, solves) after each pass."""
    cfg = load_config(overrides=("dataset.img_size=64", "local_opt.pixel_stride=2", f"tracking.keyframe_rule={rule}",
                                 "local_opt.window=4", "local_opt.full_every=0", "local_opt.max_loop_edges=3"))
    seq = open_sequence(resolve_sequence("synth_agent1", data_root=root), cfg.dataset)
    path = [f for f, _ in network_frames(seq, cfg)]
    slam = AgentSLAM(make_prior("simulated", device="cpu"), cfg)
    counts, solves, n = [], [], 0
    for p in range(PASSES):
        for k in (range(len(path)) if p % 2 == 0 else range(len(path) - 1, -1, -1)):
            slam.process(dataclasses.replace(path[k], index=n, timestamp=0.1 * n, encoding=None))
            n += 1
        counts.append(len(slam.keyframes))
        solves.append((slam.stats.reuses, slam.stats.solves))
    slam.finish()
    return slam, counts, solves


@pytest.fixture(scope="module")
def revisit_root(tmp_path_factory):
    from gtsam_mamd.data.synth import generate_scene

    root = tmp_path_factory.mktemp("revisit_data")
    generate_scene(root / "SynthMultiagent", agents=1, frames=PATH_FRAMES, size=(64, 48), seed=0)
    return root


@pytest.mark.slow
def test_a_revisiting_run_reuses_keyframes_and_the_reference_rule_does_not(revisit_root):
    slam, counts, solves = _revisit(revisit_root, "reuse")
    assert slam.stats.lost == 0 and slam.stats.reuses > 0
    assert counts[-1] <= 1.5 * counts[0], counts
    # the revisits reach the graph: every 10th switch solves the whole graph, unless its loop edge solved
    every = load_config().tracking.reuse_solve_every
    assert slam.stats.reuses >= every, f"too few switches to test the periodic solve: {slam.stats.reuses}"
    assert 1 <= slam.stats.reuse_solves <= slam.stats.reuses // every, slam.stats
    assert solves[-1][1] - solves[0][1] >= slam.stats.reuse_solves - solves[0][0] // every, solves
    loops = [e for e in slam.edges if e.kind == EdgeKind.LOOP]
    assert all(sum(k in (e.i, e.j) for e in loops) <= 3 for k in range(len(slam.keyframes)))
    ref, ref_counts, _ = _revisit(revisit_root, "new")
    assert ref.stats.reuses == 0
    assert ref_counts[1] > ref_counts[0] and ref_counts[2] > ref_counts[1], ref_counts  # new keyframes every pass
