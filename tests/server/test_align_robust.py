"""The server's alignment and robust stages on constructed agents: known transforms, known false edges."""

from __future__ import annotations

import numpy as np

from factors import sim3
from gtsam_mamd.config import ServerConfig
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.kinds import EdgeKind
from gtsam_mamd.server.align import estimate_alignment
from gtsam_mamd.server.buffer import AgentMap, GlobalBuffer
from gtsam_mamd.server.robust import consistency, outlier_threshold, robust_optimize
from tests.graph.constructed import OPT, edge, keyframe, pose, pose_error, world_points

P = world_points(seed=1)
CFG = ServerConfig()
#: Agent b's own frame: p_global = G p_b.
G = pose((4, -6, 10), (0.5, -0.2, 0.3), s=0.8)


def _buffer(poses: dict[int, np.ndarray], agents: dict[int, int], frames: dict[int, np.ndarray]) -> GlobalBuffer:
    """Keyframe gid at global pose ``poses[gid]`` owned by ``agents[gid]``, stored in that agent's frame
    (``frames[agent]``: agent frame -> global)."""
    buf = GlobalBuffer()
    for a in sorted(set(agents.values())):
        buf.agents.append(AgentMap(f"agent{a}", f"mem://agent{a}", a, data=None))
    for gid, T in poses.items():
        a = agents[gid]
        kf = keyframe(gid, T, P)
        kf.T_wc = sim3.inverse(frames[a]) @ T
        buf.keyframes[gid], buf.agent_of[gid] = kf, a
        buf.agents[a].gids.append(gid)
    return buf


def test_alignment_recovers_the_agents_sim3_and_rejects_a_false_inter_edge():
    poses = {0: pose((0, 0, 0), (0, 0, 0)), 1: pose((1, 2, 0), (0.2, 0, 0)),
             2: pose((0, -2, 1), (0.1, 0.1, 0)), 3: pose((-1, 1, 0), (0.3, -0.1, 0.1)), 4: pose((0, 0, 0), (5, 5, 5))}
    buf = _buffer(poses, {0: 0, 1: 0, 2: 1, 3: 1, 4: 2}, {0: np.eye(4), 1: G, 2: pose((0, 0, 0), (9, 0, 0))})
    inter = [edge(0, 2, EdgeKind.INTER), edge(1, 3, EdgeKind.INTER), edge(0, 3, EdgeKind.INTER, shuffle_seed=5),
             edge(1, 2, EdgeKind.INTER)]
    al = estimate_alignment(buf, inter, CFG)
    err = pose_error(al.transforms[1], G)
    assert err < 1e-6, f"agent 1's transform is {err:.2e} off the truth"
    assert al.rejected == [(0, 3)], f"rejected {al.rejected}; consensus fractions {al.pairs[0].edge_fracs}"
    assert al.components == [[0, 1], [2]] and np.allclose(al.transforms[2], np.eye(4))
    shared = estimate_alignment(buf, inter, CFG, shared_origin=True)
    assert all(np.allclose(T, np.eye(4)) for T in shared.transforms.values())
    assert pose_error(shared.estimated[1], G) < 1e-6


def test_outlier_threshold_is_the_floor_or_a_robust_bound_below_the_median():
    assert outlier_threshold([], CFG) == CFG.min_inlier_frac
    assert outlier_threshold([0.9] * 8 + [0.1], CFG) == 0.45  # MAD 0: half the median
    assert outlier_threshold([0.2, 0.25, 0.3], CFG) == CFG.min_inlier_frac


def test_consistency_is_one_at_the_true_poses_and_zero_for_a_false_edge():
    T_i, T_j = pose((0, 0, 0), (0, 0, 0)), pose((2, 1, 0), (0.3, 0, 0.1))
    kf_i, kf_j = keyframe(0, T_i, P), keyframe(1, T_j, P)
    true, false = edge(0, 1), edge(0, 1, shuffle_seed=2)
    assert consistency(true, kf_i, kf_j, T_i, T_j, 300, CFG.align_inlier_rel) == 1.0
    c_moved = consistency(true, kf_i, kf_j, T_i, pose((0, 0, 0), (1, 0, 0)) @ T_j, 300, CFG.align_inlier_rel)
    c_false = consistency(false, kf_i, kf_j, T_i, T_j, 300, CFG.align_inlier_rel)
    assert c_moved < 0.05 and c_false < 0.1, (c_moved, c_false)


def test_robust_stage_rejects_a_false_loop_and_keeps_the_true_ones():
    truth = {k: pose((k, -k, 0.5 * k), (0.15 * k, 0.02 * k, 0.0)) for k in range(5)}
    kfs = {k: keyframe(k, T, P) for k, T in truth.items()}
    seq = [edge(k, k + 1, EdgeKind.SEQUENTIAL) for k in range(4)]
    loops = [edge(0, 3), edge(1, 4), edge(0, 4)]
    false = edge(0, 2, shuffle_seed=7)
    start = {k: T @ pose((0.5, 0.3, -0.4), (0.02, -0.01, 0.02)) if k else T for k, T in truth.items()}
    res = robust_optimize(kfs, seq + loops + [false], [0], OPT, CFG, ResidualModel(), start)
    assert set(res.rejected) == {(0, 2)}, f"rejected {res.rejected}; consistency {res.consistency}"
    assert all(res.consistency[(e.i, e.j)] > 0.99 for e in loops), res.consistency
    errors = [pose_error(res.solution.poses[k], truth[k]) for k in truth]
    assert max(errors) < 1e-4, f"pose errors {errors}"
    assert res.rounds[0].error_after > 10 * res.solution.error_after, [r.to_dict() for r in res.rounds]
