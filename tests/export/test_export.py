"""`gtsam-mamd export`: each format read back by the tool it is for, or checked numerically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.cli import main
from gtsam_mamd.data.io import read_depth
from gtsam_mamd.data.ply import read_ply
from gtsam_mamd.data.tum import format_tum
from gtsam_mamd.eval.run_eval import ground_truths, keyframe_alignment, open_run
from gtsam_mamd.export import EXPORT_JSON, FORMATS
from gtsam_mamd.export.depth import CONF_UNIT, DEPTH_JSON, DEPTH_UNIT
from gtsam_mamd.export.nerfstudio import TRANSFORMS_JSON
from gtsam_mamd.export.run import export_run
from gtsam_mamd.server.format import KEYFRAME_SCALES, TRANSFORMS
from gtsam_mamd.export.scene import sequence_images
from gtsam_mamd.submap.reader import read_submap

STRIDE = 3


@pytest.fixture(scope="module")
def submap(synth_submaps):
    return synth_submaps["synth_agent1"]


@pytest.fixture(scope="module")
def exports(submap, tmp_path_factory):
    """Every format of one submap (and the COLMAP text model), exported once."""
    root = tmp_path_factory.mktemp("exports")
    out = {fmt: export_run(submap, fmt, root / fmt, stride=STRIDE) for fmt in FORMATS}
    out["colmap_text"] = export_run(submap, "colmap", root / "colmap_text", stride=STRIDE, text=True)
    return out


def _world_to_pixel(T_wc: np.ndarray, cam: dict, p: np.ndarray) -> np.ndarray:
    """Our projection: camera-to-world Sim(3), top-left pixel centre at (0, 0)."""
    q = sim3.act(sim3.inverse(T_wc), p)
    return np.stack([cam["fx"] * q[:, 0] / q[:, 2] + cam["cx"], cam["fy"] * q[:, 1] / q[:, 2] + cam["cy"]], 1)


@pytest.mark.parametrize("model", ["colmap", "colmap_text"])
def test_colmap_model_reads_back_and_reprojects(exports, submap, model):
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap is not installed (pip install 'gtsam-mamd[test]')")
    res = exports[model]
    rec = pycolmap.Reconstruction(f"{res.out}/sparse/0")
    data = read_submap(submap)
    assert rec.num_cameras() == 1 and rec.num_reg_images() == data.num_keyframes
    assert rec.num_points3D() > 1000
    worst = 0.0
    for p in rec.points3D.values():
        for el in p.track.elements:
            img = rec.images[el.image_id]
            proj = rec.cameras[img.camera_id].img_from_cam(img.cam_from_world() * p.xyz)
            worst = max(worst, float(np.linalg.norm(proj - img.points2D[el.point2D_idx].xy)))
    assert worst <= 0.25, f"worst reprojection error {worst:.3g} px"
    # the registered poses are the keyframes' (rigid part), and every image file is there
    for img in rec.images.values():
        k = int(np.flatnonzero(data.frame_index == int(img.name.rsplit("/", 1)[1][:-4]))[0])
        R, t, _ = sim3.decompose(data.T_wc[k])
        np.testing.assert_allclose(img.cam_from_world().inverse().matrix(), np.c_[R, t], atol=1e-6)
        assert (res.scene.agents[0].camera.width, res.scene.agents[0].camera.height) == (
            rec.cameras[img.camera_id].width, rec.cameras[img.camera_id].height)
    assert all(Path(f"{res.out}/images/{img.name}").is_file() for img in rec.images.values())


def test_nerfstudio_convention(exports, submap):
    """A known 3D point lands on the same pixel through our pose and through the exported
    transform_matrix under nerfstudio's camera model (OpenGL axes, pixel centres at +0.5)."""
    res = exports["nerfstudio"]
    doc = json.loads(open(f"{res.out}/{TRANSFORMS_JSON}").read())
    data = read_submap(submap)
    assert doc["ply_file_path"] and read_ply(f"{res.out}/{doc['ply_file_path']}")["xyz"].shape[0] > 1000
    cam = res.scene.agents[0].camera.to_dict()
    rng = np.random.default_rng(0)
    worst = 0.0
    for k, frame in enumerate(doc["frames"]):
        assert read_depth(f"{res.out}/{frame['depth_file_path']}", 1.0 / DEPTH_UNIT).shape == (frame["h"], frame["w"])
        p = sim3.act(data.T_wc[k], rng.normal(size=(20, 3)) * 0.3 + [0.0, 0.0, 2.0])  # in front of keyframe k
        ours = _world_to_pixel(data.T_wc[k], cam, p)
        M = np.array(frame["transform_matrix"])
        assert abs(np.linalg.det(M[:3, :3]) - 1) < 1e-9
        q = (p - M[:3, 3]) @ M[:3, :3]  # camera frame, OpenGL axes: x right, y up, looking down -z
        x, y = q[:, 0] / -q[:, 2], q[:, 1] / -q[:, 2]
        u = frame["fl_x"] * x + frame["cx"]  # nerfstudio: pixel (i, j) has its centre at (i + 0.5, j + 0.5)
        v = frame["cy"] - frame["fl_y"] * y
        worst = max(worst, float(np.abs(np.stack([u, v], 1) - 0.5 - ours).max()))
    assert worst < 1e-6, f"nerfstudio and our projection differ by {worst:.3g} px"


def test_depth_round_trip(exports, submap):
    res = exports["depth"]
    doc = json.loads(open(f"{res.out}/{DEPTH_JSON}").read())
    data = read_submap(submap)
    assert len(doc["images"]) == data.num_keyframes
    rel = []
    for k, entry in enumerate(doc["images"]):
        depth = read_depth(f"{res.out}/{entry['depth']}", 1.0 / doc["depth_unit"]).astype(np.float64)
        conf = read_depth(f"{res.out}/{entry['confidence']}", 1.0 / doc["confidence_unit"]).astype(np.float64)
        C = data.C[k].astype(np.float64)
        assert np.abs(conf - C).max() <= CONF_UNIT, "confidence round trip"
        valid = depth > 0
        assert np.array_equal(valid, (C > doc["confidence_threshold"]) & (data.X[k][..., 2] > 0))
        cam = entry["camera"]
        v, u = np.mgrid[0:cam["height"], 0:cam["width"]]
        local = np.stack([(u - cam["cx"]) / cam["fx"], (v - cam["cy"]) / cam["fy"], np.ones_like(depth)], -1)
        back = sim3.act(np.array(entry["T_wc"]), (local * depth[..., None])[valid])
        truth = sim3.act(data.T_wc[k], data.X[k].astype(np.float64)[valid])
        z_truth = entry["sim3_scale"] * data.X[k][..., 2].astype(np.float64)[valid]
        assert np.abs(depth[valid] - z_truth).max() <= DEPTH_UNIT  # 0.5 mm rounding, float32 reading
        rel.append(np.linalg.norm(back - truth, axis=1) / z_truth)
    rel = np.concatenate(rel)
    assert np.median(rel) < 0.005 and np.percentile(rel, 99) < 0.02, \
        f"median {np.median(rel):.2e}, p99 {np.percentile(rel, 99):.2e} of |back-projected - pointmap| / depth"


def test_evo_reads_tum_and_kitti(exports, submap):
    file_interface = pytest.importorskip("evo.tools.file_interface", reason="evo is not installed")
    data = read_submap(submap)
    _, poses = data.frame_poses()
    tum = file_interface.read_tum_trajectory_file(f"{exports['tum'].out}/synth_agent1.txt")
    kitti = file_interface.read_kitti_poses_file(f"{exports['kitti'].out}/synth_agent1.kitti")
    times = np.loadtxt(f"{exports['kitti'].out}/synth_agent1.times")
    assert tum.num_poses == kitti.num_poses == len(poses) == len(times)
    np.testing.assert_allclose(tum.positions_xyz, poses[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(kitti.positions_xyz, poses[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(tum.timestamps, times, atol=1e-6)
    R = sim3.decompose(poses)[0]
    np.testing.assert_allclose(np.array(kitti.poses_se3)[:, :3, :3], R, atol=1e-6)


def test_every_export_says_the_run_is_scale_ambiguous(exports):
    for fmt, res in exports.items():
        meta = json.loads(open(f"{res.out}/{EXPORT_JSON}").read())
        assert meta["scale_ambiguous"] is True and "not metres" in meta["units"], fmt
        assert meta["agents"]["synth_agent1"]["camera_source"] == "fitted to the pointmaps"
        assert sorted(meta["files"]) == sorted(f for f in res.files if f != EXPORT_JSON)
    for fmt, name in (("nerfstudio", TRANSFORMS_JSON), ("depth", DEPTH_JSON)):
        assert json.loads(open(f"{exports[fmt].out}/{name}").read())["gtsam_mamd"]["scale_ambiguous"] is True


def test_fitted_camera_matches_the_sequence(exports, submap):
    """The simulated prior's pointmaps come from the true camera: the fit recovers it."""
    true = read_submap(submap).manifest.camera
    cam = exports["colmap"].scene.agents[0]
    for key in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(cam.camera, key) - getattr(true, key)) < 0.01 * true.fx, (key, cam.camera, true)
    assert cam.ray_deviation["median_px"] < 0.25


def _fake_fused(root, submaps: dict, transforms: dict):
    """A fused folder in the server's layout: each agent's keyframes moved by a known Sim(3)."""
    (root / "keyframes").mkdir(parents=True)
    (root / "trajectories").mkdir()
    agents = {}
    for name, url in submaps.items():
        data = read_submap(url)
        T = transforms[name]
        kf = np.array([T @ P for P in data.T_wc])
        (root / "keyframes" / f"{name}.txt").write_text(format_tum(data.timestamp, kf))
        ts, frames = data.frame_poses(kf)
        (root / "trajectories" / f"{name}.txt").write_text(format_tum(ts, frames))
        agents[name] = {"T_fused": T.tolist(), KEYFRAME_SCALES: [float(sim3.scale(P)) for P in kf]}
    (root / TRANSFORMS).write_text(json.dumps({"agents": agents}))
    names = list(submaps)
    report = {"agents": [{"name": n, "url": str(u)} for n, u in submaps.items()],
              "components": [names[:2], names[2:]], "skipped": []}
    (root / "report.json").write_text(json.dumps(report))
    return root


def test_fused_run_is_exported_in_the_global_frame(synth_submaps, exports, tmp_path, capsys):
    T2 = sim3.make(sim3.exp(np.array([0.1, -0.2, 0.3, 0, 0, 0, 0]))[:3, :3], [0.5, -1.0, 2.0], 1.3)
    transforms = {"synth_agent1": np.eye(4), "synth_agent2": T2, "synth_agent3": np.eye(4)}
    fused = _fake_fused(tmp_path / "fused", synth_submaps, transforms)
    assert main(["export", str(fused), "--format", "ply", "--out", str(tmp_path / "ply"),
                 "--stride", str(STRIDE)]) == 0
    out = capsys.readouterr().out
    assert "scale-ambiguous" in out and "left out synth_agent3" in out
    for name in ("synth_agent1", "synth_agent2"):
        single = export_run(synth_submaps[name], "ply", tmp_path / name, stride=STRIDE)
        own = read_ply(f"{single.out}/{name}.ply")["xyz"]
        got = read_ply(tmp_path / "ply" / f"{name}.ply")["xyz"]
        np.testing.assert_allclose(got, sim3.act(transforms[name], own), atol=2e-3 * np.abs(own).max())
    labels = read_ply(tmp_path / "ply" / "map.ply")["agent"]
    assert set(np.unique(labels)) == {0, 1}
    assert not (tmp_path / "ply" / "synth_agent3.ply").exists()
    res = export_run(fused, "tum", tmp_path / "tum")  # every agent's trajectory, further components too
    assert sorted(p.name for p in (tmp_path / "tum").glob("*.txt")) == [f"{n}.txt" for n in sorted(transforms)]
    assert "synth_agent3" in res.metadata["left_out"]


def test_align_to_gt_applies_the_evaluations_sim3(submap, synth_root, tmp_path):
    res = export_run(submap, "tum", tmp_path / "tum", align_to_gt=True, data_root=synth_root)
    run = open_run(submap)
    T = keyframe_alignment(run, ground_truths(run, synth_root), list(run.agents))
    meta = res.metadata
    np.testing.assert_allclose(np.array(meta["aligned_to_gt"]["T"]), T, atol=1e-9)
    assert meta["scale_ambiguous"] is False and meta["units"] == "metres"
    data = read_submap(submap)
    _, poses = data.frame_poses()
    est = np.loadtxt(tmp_path / "tum" / "synth_agent1.txt")
    np.testing.assert_allclose(est[:, 1:4], sim3.act(T, poses[:, :3, 3]), atol=1e-6)


def test_writes_are_atomic_and_errors_name_the_run(submap, tmp_path, capsys, monkeypatch):
    out = tmp_path / "colmap"
    first = export_run(submap, "colmap", out, stride=STRIDE)
    before = (out / EXPORT_JSON).read_bytes()
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    import gtsam_mamd.export.colmap as colmap

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(colmap, "_binary", broken)
    with pytest.raises(RuntimeError):
        export_run(submap, "colmap", out, stride=STRIDE)
    assert (out / EXPORT_JSON).read_bytes() == before  # the earlier complete export is still described
    assert all((out / f).is_file() for f in first.files)
    assert main(["export", str(tmp_path / "nothing"), "--format", "tum", "--out", str(tmp_path / "x")]) == 2
    assert "run folder not found" in capsys.readouterr().err
    assert main(["export", str(submap), "--format", "ply", "--out", str(tmp_path / "x"), "--stride", "0"]) == 2


def test_frames_registers_every_posed_frame(submap, synth_root, tmp_path):
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap is not installed (pip install 'gtsam-mamd[test]')")
    res = export_run(submap, "colmap", tmp_path / "colmap", stride=8, frames=True, data_root=synth_root)
    agent = res.scene.agents[0]
    indices, _, poses = agent.frame_poses()
    rec = pycolmap.Reconstruction(f"{res.out}/sparse/0")
    assert rec.num_reg_images() == len(indices) > agent.data.num_keyframes
    # a frame's image re-read from the sequence is the agent's own: the keyframes' agree exactly
    again = dict(sequence_images(agent, agent.data.frame_index[:3], synth_root))
    for r in range(3):
        np.testing.assert_array_equal(again[int(agent.data.frame_index[r])], agent.data.rgb[r])
    ns = export_run(submap, "nerfstudio", tmp_path / "ns", stride=8, frames=True, data_root=synth_root)
    frames = json.loads(open(f"{ns.out}/{TRANSFORMS_JSON}").read())["frames"]
    assert len(frames) == len(indices) and not any("depth_file_path" in f for f in frames)
