"""The agent's windowed local solve and the offloading of inactive keyframes' payloads."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gtsam_mamd.agent.payloads import EDGE_ARRAYS, KeyframePayloads
from gtsam_mamd.agent.slam import AgentSLAM
from gtsam_mamd.config import load_config
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.data.preprocess import network_frames
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.eval.ate import Trajectory, ate
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.graph.builder import local_window
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.prior import make_prior
from gtsam_mamd.prior.base import Encoding


def _edge(i: int, j: int, kind: str) -> Edge:
    z = torch.zeros(4, dtype=torch.int32)
    b = torch.zeros(4, dtype=torch.bool)
    q = torch.zeros(4, dtype=torch.float32)
    return Edge(i, j, z, b, q, z, b, q, kind)


def test_local_window_frees_the_window_and_its_loop_neighbours():
    edges = [_edge(k - 1, k, "sequential") for k in range(1, 10)] + [_edge(2, 8, "loop"), _edge(0, 5, "loop")]
    free, fixed, used = local_window(edges, range(7, 10), pinned={0})
    assert free == {2, 7, 8, 9}  # the window and keyframe 2, joined to it by a loop
    assert fixed == {1, 3, 6}  # where the free keyframes' other edges lead
    assert {(e.i, e.j) for e in used} == {(1, 2), (2, 3), (6, 7), (7, 8), (8, 9), (2, 8)}
    free, fixed, _ = local_window(edges, range(4, 10), pinned={0})
    assert 0 not in free and 0 in fixed  # a pinned loop neighbour stays fixed


def _keyframe(k: int, rng) -> Keyframe:
    frame = Frame(k, 0.1 * k, rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), Camera(8, 6, 5.0, 5.0, 4.0, 3.0),
                  encoding=Encoding(arrays={"depth": rng.random((6, 8)).astype(np.float32)},
                                    retrieval=rng.random((2, 4)).astype(np.float32)))
    return Keyframe(k, frame, np.eye(4), CanonicalPointmap(torch.rand(6, 8, 3, dtype=torch.float32),
                                                           torch.rand(6, 8, dtype=torch.float32), 3))


def test_offloaded_payloads_come_back_exactly():
    rng = np.random.default_rng(0)
    kfs = [_keyframe(k, rng) for k in range(4)]
    before = [(kf.pointmap.X.clone(), kf.pointmap.C_sum.clone(), kf.frame.rgb.copy(),
               dict(kf.frame.encoding.arrays)) for kf in kfs]
    payloads = KeyframePayloads(kfs, torch.device("cpu"))
    payloads.release([0, 1, 2])
    payloads.release([1])  # already out: nothing happens
    assert payloads.resident == 1 and payloads.offloads == 3
    assert kfs[0].pointmap.X is None and kfs[0].frame.rgb is None and not kfs[0].frame.encoding.arrays
    assert kfs[0].frame.encoding.retrieval is not None and kfs[3].pointmap.X is not None
    payloads.require([2, 0])
    payloads.require_all()
    assert payloads.resident == 4 and payloads.loads == 3
    for kf, (X, C, rgb, arrays) in zip(kfs, before):
        assert torch.equal(kf.pointmap.X, X) and torch.equal(kf.pointmap.C_sum, C)
        assert np.array_equal(kf.frame.rgb, rgb)
        assert all(np.array_equal(kf.frame.encoding.arrays[k], v) for k, v in arrays.items())


def test_offloaded_edges_go_with_both_keyframes_and_come_back_exactly():
    rng = np.random.default_rng(1)
    kfs = [_keyframe(k, rng) for k in range(3)]
    n = 6 * 8

    def edge(i, j):
        idx = torch.from_numpy(rng.integers(0, n, n).astype(np.int32))
        return Edge(i, j, idx, torch.rand(n) > 0.5, torch.rand(n), idx.flip(0), torch.rand(n) > 0.5, torch.rand(n))

    edges = [edge(0, 1), edge(1, 2)]
    before = [{a: getattr(e, a).clone() for a in EDGE_ARRAYS} for e in edges]
    payloads = KeyframePayloads(kfs, torch.device("cpu"), edges=edges)
    payloads.release([0])
    assert payloads.resident_edges == 2, "an edge stays while one of its keyframes is active"
    payloads.release([1])
    assert payloads.resident_edges == 1 and edges[0].idx_i2j is None and edges[1].Q_i is not None
    payloads.require_edges([edges[0]])
    assert payloads.resident_edges == 2
    payloads.release([2])
    assert payloads.resident_edges == 0, "a required edge goes out again with its keyframes"
    payloads.require_all()
    assert payloads.resident_edges == 2 and payloads.edge_offloads == 3
    for e, arrays in zip(edges, before):
        assert all(torch.equal(getattr(e, a), t) and getattr(e, a).dtype == t.dtype for a, t in arrays.items())


def _run(root, window: int, full_every: int) -> tuple[float, AgentSLAM]:
    cfg = load_config(overrides=("dataset.img_size=96", "local_opt.pixel_stride=2", f"local_opt.window={window}",
                                 f"local_opt.full_every={full_every}"))
    seq = open_sequence(resolve_sequence("synth_agent1", data_root=root), cfg.dataset)
    slam = AgentSLAM(make_prior("simulated", device="cpu"), cfg)
    for frame, _ in network_frames(seq, cfg):
        slam.process(frame)
    slam.finish()
    _, ts, poses = slam.frame_poses()
    return ate(Trajectory(*seq.gt_trajectory(), "gt"), Trajectory(ts, poses, "est"), "sim3").stats.rmse, slam


@pytest.fixture(scope="module")
def long_root(tmp_path_factory):
    from gtsam_mamd.data.synth import generate_scene

    root = tmp_path_factory.mktemp("window_data")
    # 96x72: the simulated prior's ATE is 2-3 cm there (25 cm at 64x48, too coarse to compare solves)
    generate_scene(root / "SynthMultiagent", agents=1, frames=120, size=(96, 72), seed=0)
    return root


@pytest.mark.slow
def test_windowed_solve_ate_within_10_percent_of_the_full_solve(long_root):
    full, slam_full = _run(long_root, 0, 0)
    windowed, slam = _run(long_root, 4, 10)
    assert len(slam.keyframes) > 2 * 4, len(slam.keyframes)  # the window was smaller than the graph
    assert slam.stats.full_solves < slam.stats.solves and slam_full.stats.full_solves == slam_full.stats.solves
    assert slam.payloads.offloads > 0 and slam.payloads.resident <= len(slam.keyframes)
    assert slam.payloads.edge_offloads > 0 and slam.payloads.resident_edges <= len(slam.edges)
    assert full < 0.05, f"whole-graph ATE {100 * full:.2f} cm"  # a working run to compare against
    assert windowed <= 1.1 * full, f"windowed ATE {100 * windowed:.2f} cm, full {100 * full:.2f} cm"
