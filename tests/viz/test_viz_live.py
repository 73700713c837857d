"""The live agent logger on a scripted SLAM state (real keyframes, pointmaps and frame records; no
tracking): what is logged when, read back with rerun's API."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

pytest.importorskip("rerun", reason="the viz extra (rerun-sdk) is not installed: pip install 'gtsam-mamd[viz]'")

from factors import sim3  # noqa: E402
from gtsam_mamd.agent.slam import AgentSLAM, FrameRecord  # noqa: E402
from gtsam_mamd.data.frame import Frame  # noqa: E402
from gtsam_mamd.frontend.fusion import CanonicalPointmap  # noqa: E402
from gtsam_mamd.frontend.keyframes import Keyframe  # noqa: E402
from gtsam_mamd.viz import entities as E  # noqa: E402
from gtsam_mamd.viz.hooks import VizOptions, open_viz  # noqa: E402
from tests.viz import fabricate as F  # noqa: E402
from tests.viz.rrd import count, latest, read_rows, rgb  # noqa: E402

FRAMES, KF_EVERY, SOLVE_AT, LOOP_AT = 30, 6, 18, 24


class ScriptedSLAM:
    """The state the logger reads from :class:`AgentSLAM`, advanced by a script instead of tracking."""

    frame_poses = AgentSLAM.frame_poses

    def __init__(self):
        self.agent_id = 1
        self.keyframes: list[Keyframe] = []
        self.edges: list = []
        self.frames: list[FrameRecord] = []

    def step(self, f: int) -> tuple[Frame, FrameRecord]:
        T = sim3.make(np.eye(3), np.array([0.1 * f, 0.0, 0.0]))
        u, v = np.meshgrid(np.arange(F.W), np.arange(F.H))
        X = torch.tensor(np.stack([u * 0.1, v * 0.1, np.full(u.shape, 2.0)], -1), dtype=torch.float32)
        C = torch.where(torch.tensor(u) < F.DIM_COLUMNS, 1.0, 3.0)
        frame = Frame(f, 0.1 * f, np.full((F.H, F.W, 3), 60, np.uint8), F.CAMERA)
        if f % KF_EVERY == 0:
            kf = Keyframe(len(self.keyframes), frame, T, CanonicalPointmap.first(X, C))
            self.keyframes.append(kf)
            if kf.id:
                self.edges.append(SimpleNamespace(i=kf.id - 1, j=kf.id, kind="sequential", match_frac=0.7))
            record = FrameRecord(f, 0.1 * f, kf.id, np.eye(4), "keyframe")
        else:
            kf = self.keyframes[-1]
            kf.pointmap.update(X, C)
            record = FrameRecord(f, 0.1 * f, kf.id, sim3.relative(kf.T_wc, T), "tracked")
        if f == SOLVE_AT:  # a solve moves every keyframe
            for k in self.keyframes:
                k.T_wc = k.T_wc @ sim3.make(np.eye(3), np.array([0.0, 0.05, 0.0]))
        if f == LOOP_AT:
            self.edges.append(SimpleNamespace(i=0, j=self.keyframes[-1].id, kind="loop", match_frac=0.4))
        self.frames.append(record)
        return frame, record


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    opts = VizOptions(out=str(tmp_path_factory.mktemp("live") / "agent.rrd"), recording_id="live", point_stride=1,
                      points_every=10, image_every=2, agents=("walker",))
    slam = ScriptedSLAM()
    with open_viz(opts) as viz:
        for f in range(FRAMES):
            frame, record = slam.step(f)
            viz.agent_frame("walker", slam, frame, record)
        viz.agent_done("walker", slam, None)
    return slam, read_rows(opts.out)


def test_keyframe_poses_logged_on_change(live):
    slam, rows = live
    before = [k.id for k in slam.keyframes if k.frame.index < SOLVE_AT]
    for kf in slam.keyframes:
        n = count(rows, f"/agents/walker/keyframes/{kf.id}", "Transform3D:translation")
        expected = 2 if kf.id in before else 1  # created, then moved by the solve
        assert n == expected, f"keyframe {kf.id}: pose logged {n} times, expected {expected}"
        got = latest(rows, f"/agents/walker/keyframes/{kf.id}", "Transform3D:translation")[0]
        assert np.allclose(got, kf.T_wc[:3, 3], atol=1e-6)


def test_points_decimated(live):
    slam, rows = live
    confident = F.H * (F.W - F.DIM_COLUMNS)
    for kf in slam.keyframes:
        entity = f"/agents/walker/keyframes/{kf.id}/points"
        n = count(rows, entity, "Points3D:positions")
        # at creation and once more when the fused map stopped changing; never every frame
        assert n == 2, f"{entity}: points logged {n} times over {KF_EVERY} frames, expected 2"
        assert len(latest(rows, entity, "Points3D:positions")) == confident


def test_camera_trajectory_edges_and_plots(live):
    slam, rows = live
    assert count(rows, "/agents/walker/camera", "EncodedImage:blob") == FRAMES // 2
    assert count(rows, "/agents/walker/camera", "Transform3D:translation") == FRAMES
    strip = np.asarray(latest(rows, "/agents/walker/trajectory", "LineStrips3D:strips")[0])
    _, _, poses = slam.frame_poses()
    assert strip.shape == (FRAMES, 3) and np.allclose(strip, poses[:, :3, 3], atol=1e-5), "final trajectory"
    assert rgb(latest(rows, "/agents/walker/trajectory", "LineStrips3D:colors")[0]) == tuple(E.agent_colour(1))
    assert len(latest(rows, "/agents/walker/edges/sequential", "LineStrips3D:strips")) == len(slam.keyframes) - 1
    assert [rgb(c) for c in latest(rows, "/agents/walker/edges/loop", "LineStrips3D:colors")] == \
        [E.EDGE_KIND_COLOURS["loop"]]
    assert count(rows, "/plots/fps/walker", "Scalars:scalars") == FRAMES - 1
    assert count(rows, "/plots/match_frac/walker", "Scalars:scalars") == len(slam.edges)
    frames = sorted({r["frame"] for r in rows["/agents/walker/camera"] if r.get("frame") is not None})
    assert frames == list(range(FRAMES))
