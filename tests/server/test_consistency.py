"""The multi-hypothesis (PCM-style) alignment on a fabricated 3-agent buffer: a consistent group of
false inter-agent loops that outnumbers one pair's true edges wins that pair's RANSAC, but not the
joint choice, because it disagrees with the third agent."""

from __future__ import annotations

import numpy as np
import torch

from factors import sim3
from gtsam_mamd.config import ServerConfig, load_config
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.server.align import estimate_alignment
from gtsam_mamd.server.buffer import AgentMap, GlobalBuffer
from gtsam_mamd.server.consistency import MAX_CANDIDATES, MAX_COMBINATIONS, _choose, consistent_alignment

H = W = 16
BLOCK = 32  # pixels per edge in each keyframe
KFS = 4


def _rot(axis: int, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    R = np.eye(3)
    a, b = [k for k in range(3) if k != axis]
    R[a, a], R[a, b], R[b, a], R[b, b] = c, -s, s, c
    return R


class _Scene:
    """Three agents in frames G_a (agent frame -> global), keyframes with block-wise pointmaps."""

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)
        self.G = [np.eye(4), sim3.make(_rot(2, 40), np.array([1.0, 0.5, 0.0]), 1.3),
                  sim3.make(_rot(2, -70), np.array([-0.5, 2.0, 0.2]), 0.8)]
        self.buf = GlobalBuffer()
        self.used: dict[int, int] = {}
        camera = Camera(W, H, 10.0, 10.0, W / 2, H / 2)
        for a in range(3):
            self.buf.agents.append(AgentMap(f"agent{a}", f"memory://agent{a}", a, data=None))
            for k in range(KFS):
                gid = len(self.buf.keyframes)
                T = sim3.make(_rot(1, 20 * k), np.array([0.3 * k, 0.0, 0.1 * a]))
                frame = Frame(k, 0.1 * k, np.zeros((H, W, 3), np.uint8), camera)
                X = torch.zeros(H, W, 3, dtype=torch.float32)
                self.buf.keyframes[gid] = Keyframe(gid, frame, T, CanonicalPointmap(X, torch.ones(H, W), 1))
                self.buf.agent_of[gid] = a
                self.buf.key_of[gid] = (f"agent{a}", k)
                self.used[gid] = 0
                self.buf.agents[a].gids.append(gid)

    def gids(self, a: int) -> list[int]:
        return [g for g, x in self.buf.agent_of.items() if x == a]

    def edge(self, i: int, j: int, E: np.ndarray = np.eye(4)) -> Edge:
        """Matches of BLOCK points, true (E = I) or as if agent(j) were at E G_agent(j)."""
        q = self.rng.uniform([-2, -2, 2], [2, 2, 5], (BLOCK, 3))  # global points
        rows = {}
        for g, G in ((i, self.G[self.buf.agent_of[i]]), (j, E @ self.G[self.buf.agent_of[j]])):
            kf = self.buf.keyframes[g]
            pts = sim3.act(sim3.inverse(G @ kf.T_wc), q)
            r = np.arange(self.used[g], self.used[g] + BLOCK)
            self.used[g] += BLOCK
            kf.pointmap.X.reshape(-1, 3)[r] = torch.as_tensor(pts, dtype=torch.float32)
            rows[g] = r
        idx_i2j = torch.zeros(H * W, dtype=torch.int32)
        idx_j2i = torch.zeros(H * W, dtype=torch.int32)
        valid_i = torch.zeros(H * W, dtype=torch.bool)
        valid_j = torch.zeros(H * W, dtype=torch.bool)
        idx_i2j[rows[j]] = torch.as_tensor(rows[i], dtype=torch.int32)
        idx_j2i[rows[i]] = torch.as_tensor(rows[j], dtype=torch.int32)
        valid_j[rows[j]] = True
        valid_i[rows[i]] = True
        Q = torch.ones(H * W, dtype=torch.float32)
        return Edge(i, j, idx_i2j, valid_j, Q, idx_j2i, valid_i, Q, "inter")


def _rotation_error_deg(T: np.ndarray, G: np.ndarray) -> float:
    return float(np.degrees(sim3.rotation_angle(T, G)))


def test_a_consistent_false_group_loses_the_joint_choice():
    s = _Scene()
    a0, a1, a2 = s.gids(0), s.gids(1), s.gids(2)
    E = sim3.make(_rot(2, 60), np.array([1.0, 0.0, 0.0]))  # the wrong placement of agent 2: E G_2
    true = [s.edge(a0[k], a1[k]) for k in range(4)] + [s.edge(a1[k], a2[k]) for k in range(4)] \
        + [s.edge(a0[k], a2[k]) for k in range(2)]
    forged = [s.edge(a0[k], a2[(k + 1) % 4], E) for k in range(4)]  # 4 consistent false vs 2 true for (0, 2)
    cfg = load_config().server
    edges = true + forged
    old = estimate_alignment(s.buf, edges, cfg)
    new = consistent_alignment(s.buf, edges, cfg)
    forged_keys = {(e.i, e.j) for e in forged}
    true_keys = {(e.i, e.j) for e in true}
    # one RANSAC per pair: pair (0, 2) goes to the false group and its true edges are rejected
    assert set(old.rejected) & true_keys, old.rejected
    # jointly: agent 2 is placed where its true edges with both agents put it, and only the forged go
    assert set(new.rejected) == forged_keys, (new.rejected, forged_keys)
    for a in (1, 2):
        assert _rotation_error_deg(new.transforms[a], s.G[a]) < 0.1, a
        assert np.allclose(new.transforms[a][:3, 3], s.G[a][:3, 3], atol=1e-3), a
    assert new.components == [[0, 1, 2]] and {c for _, c in new.tree} == {1, 2}


def test_agents_without_a_chain_of_edges_are_their_own_component():
    s = _Scene(1)
    a0, a1 = s.gids(0), s.gids(1)
    edges = [s.edge(a0[k], a1[k]) for k in range(3)]
    new = consistent_alignment(s.buf, edges, load_config().server)
    assert new.components == [[0, 1], [2]] and new.component[2] == 1
    assert np.allclose(new.transforms[2], np.eye(4)) and new.rejected == []
    assert _rotation_error_deg(new.transforms[1], s.G[1]) < 0.1
    shared = consistent_alignment(s.buf, edges, load_config().server, shared_origin=True)
    assert np.allclose(shared.transforms[1], np.eye(4))
    assert _rotation_error_deg(shared.estimated[1], s.G[1]) < 0.1


def test_joint_choice_by_coordinate_ascent_over_many_combinations():
    """Beyond MAX_COMBINATIONS the choice runs by coordinate ascent (agent indices as keys)."""
    agents = 6
    assert MAX_CANDIDATES ** agents > MAX_COMBINATIONS
    cands = {a: [(np.eye(4) + np.eye(4, k=3) * k, MAX_CANDIDATES - k) for k in range(MAX_CANDIDATES)]
             for a in range(agents)}
    chosen = _choose(cands, {}, {}, ServerConfig())
    assert sorted(chosen) == list(range(agents))
    assert all(np.array_equal(chosen[a], cands[a][0][0]) for a in range(agents))  # nothing explained: the first
