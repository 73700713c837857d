"""Recordings built from saved outputs, read back with rerun's own API: entity paths, pose and point
counts per agent, edge colours by status, merging the parts of a run."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rerun", reason="the viz extra (rerun-sdk) is not installed: pip install 'gtsam-mamd[viz]'")

from gtsam_mamd.cli import main  # noqa: E402
from gtsam_mamd.viz import entities as E  # noqa: E402
from gtsam_mamd.viz.hooks import VizOptions, merge_parts, open_viz  # noqa: E402
from gtsam_mamd.viz.recording import build_recording  # noqa: E402
from tests.viz import fabricate as F  # noqa: E402
from tests.viz.rrd import count, latest, read_rows, rgb, strip_points  # noqa: E402

ONE = VizOptions(point_stride=1)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return F.fabricate_run(tmp_path_factory.mktemp("viz_run"))


@pytest.fixture(scope="module")
def fused_rows(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("viz_rrd") / "fused.rrd"
    path, notes = build_recording(run["fused"], out, ONE)
    assert any("ground truth" in n for n in notes), notes  # the made-up sequences cannot be found
    return read_rows(path)


def test_fused_recording_entity_tree(run, fused_rows):
    K = F.FRAMES // F.KF_EVERY
    for n in run["names"]:
        for entity in ("camera", "trajectory", "edges/sequential", "edges/loop",
                       *[f"keyframes/{k}" for k in range(K)], *[f"keyframes/{k}/points" for k in range(K)]):
            assert f"/agents/{n}/{entity}" in fused_rows, f"/agents/{n}/{entity} missing"
        assert f"/server/trajectories/{n}" in fused_rows and f"/server/keyframes/{n}" in fused_rows
    for status in E.EDGE_STATUS_COLOURS:
        assert f"/server/inter_agent_edges/{status}" in fused_rows
    assert "/server/fused_map" in fused_rows and "/plots/graph_cost" in fused_rows
    assert latest(fused_rows, "/plots/graph_cost", "Scalars:scalars") == [12.5]
    assert latest(fused_rows, "/agents/agent1/camera", "Pinhole:resolution") == [[F.W, F.H]]
    assert latest(fused_rows, "/", "ViewCoordinates:xyz") is not None


def test_fused_recording_counts(run, fused_rows):
    posed = F.FRAMES - 1  # frame LOST has no pose
    confident = F.H * (F.W - F.DIM_COLUMNS)
    for k, n in enumerate(run["names"]):
        strip = latest(fused_rows, f"/agents/{n}/trajectory", "LineStrips3D:strips")
        assert len(strip) == 1 and len(strip[0]) == posed, f"{n}: {len(strip[0])} poses, expected {posed}"
        assert len(latest(fused_rows, f"/server/trajectories/{n}", "LineStrips3D:strips")[0]) == posed
        assert len(latest(fused_rows, f"/server/keyframes/{n}", "Points3D:positions")) == F.FRAMES // F.KF_EVERY
        for kf in range(F.FRAMES // F.KF_EVERY):
            pts = latest(fused_rows, f"/agents/{n}/keyframes/{kf}/points", "Points3D:positions")
            assert len(pts) == confident, f"{n} keyframe {kf}: {len(pts)} points, expected {confident}"
        # keyframes appear at the frame that made them; their pose is logged once (a replay of final poses)
        assert count(fused_rows, f"/agents/{n}/keyframes/1", "Transform3D:translation") == 1
        assert fused_rows[f"/agents/{n}/keyframes/1"][0]["frame"] == F.KF_EVERY
        T = np.array(F.agent_transform(k))
        got = latest(fused_rows, f"/agents/{n}", "Transform3D:translation")[0]
        assert np.allclose(got, T[:3, 3], atol=1e-5), f"{n}: agent frame at {got}, expected {T[:3, 3]}"
        assert count(fused_rows, f"/agents/{n}/camera", "EncodedImage:blob") == F.FRAMES // F.KF_EVERY
    assert len(latest(fused_rows, "/server/fused_map", "Points3D:positions")) == run["map_points"]


def test_fused_map_and_edges_coloured(run, fused_rows):
    colours = {tuple(rgb(c)) for c in latest(fused_rows, "/server/fused_map", "Points3D:colors")}
    assert colours == {tuple(int(x) for x in E.agent_colour(k)) for k in range(3)}, colours
    expected = {}
    for a, _, b, _, kind, status in F.REPORT_EDGES:
        where = "inter_agent_edges" if a != b else "intra_agent_edges"
        expected[(where, E.REPORT_STATUS[status])] = expected.get((where, E.REPORT_STATUS[status]), 0) + 1
    for where in ("inter_agent_edges", "intra_agent_edges"):
        for status, colour in E.EDGE_STATUS_COLOURS.items():
            entity = f"/server/{where}/{status}"
            strips = latest(fused_rows, entity, "LineStrips3D:strips")
            n = expected.get((where, status), 0)
            assert len(strips) == n, f"{entity}: {len(strips)} edges, expected {n}"
            cols = latest(fused_rows, entity, "LineStrips3D:colors") or []
            assert all(rgb(c) == colour for c in cols), f"{entity}: colours {[rgb(c) for c in cols]} != {colour}"
    # an accepted edge joins the fused centres of agent1's keyframe 1 and agent2's keyframe 2
    a = strip_points(latest(fused_rows, "/server/inter_agent_edges/accepted", "LineStrips3D:strips")[0])
    T0, T1 = F.agent_transform(0), F.agent_transform(1)
    assert np.allclose(a[0], (T0 @ run["submaps"]["agent1"].T_wc[1])[:3, 3], atol=1e-5)
    assert np.allclose(a[1], (T1 @ run["submaps"]["agent2"].T_wc[2])[:3, 3], atol=1e-5)


def test_submap_recording_and_view_save(run, tmp_path, capsys):
    out = tmp_path / "one.rrd"
    assert main(["view", str(run["fused"].parent / "agents" / "agent2"), "--save", str(out)]) == 0
    rows = read_rows(out)
    assert {e for e in rows if e.startswith("/agents/")} >= {"/agents/agent2/trajectory", "/agents/agent2/camera"}
    assert not any(e.startswith("/server") or e.startswith("/agents/agent1") for e in rows)
    loop = latest(rows, "/agents/agent2/edges/loop", "LineStrips3D:colors")
    assert [rgb(c) for c in loop] == [E.EDGE_KIND_COLOURS["loop"]]
    assert latest(rows, "/plots/match_frac/agent2", "Scalars:scalars") is not None
    assert str(out) in capsys.readouterr().out


def test_view_rejects_other_folders(tmp_path, capsys):
    assert main(["view", str(tmp_path), "--save", str(tmp_path / "x.rrd")]) == 2
    assert "not a recording (.rrd), a submap folder" in capsys.readouterr().err


def test_parts_merge_into_one_recording(run, tmp_path):
    """Two processes' parts (an agent's submap replay and the server) become one recording."""
    from gtsam_mamd.viz.recording import log_submap

    opts = VizOptions(out=str(tmp_path / "run.rrd"), recording_id="merge-test", agents=("agent1",))
    with open_viz(opts.part("agent-0")) as viz:
        log_submap(viz.rec, "agent1", 0, run["submaps"]["agent1"], opts)
    with open_viz(opts.part("server")) as viz:
        viz.fused(str(run["fused"]))
    assert merge_parts(opts, ["agent-0", "server", "agent-9"]) == opts.out
    assert not (tmp_path / "run.rrd.parts").exists()
    from rerun.chunk import RrdReader

    stores = RrdReader(opts.out).recordings()
    assert len(stores) == 1, stores
    rows = read_rows(opts.out)
    assert "/agents/agent1/trajectory" in rows and "/server/fused_map" in rows
