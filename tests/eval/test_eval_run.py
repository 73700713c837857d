"""`gtsam-mamd eval` on the synthetic agents: a single submap, a fused-layout folder, the CLI, errors."""

from __future__ import annotations

import json

import fsspec
import matplotlib.image as mpimg
import numpy as np
import pytest

from factors.sim3 import act
from gtsam_mamd.cli import main
from gtsam_mamd.data.ply import read_ply, write_ply
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.data.tum import write_tum
from gtsam_mamd.errors import DataError
from gtsam_mamd.eval.ate import Trajectory, ate
from gtsam_mamd.eval.plots import agent_color
from gtsam_mamd.eval.results import read_eval, write_eval
from gtsam_mamd.eval.run_eval import FIGURE_SIZE, evaluate_run, open_run
from tests.eval.test_eval_ate import evo_rmse
from tests.eval.test_eval_plots import png_size

AGENTS = ("synth_agent1", "synth_agent2", "synth_agent3")


def _colour_pixels(path, k: int) -> int:
    img = mpimg.imread(path)[..., :3]
    return int((np.abs(img - np.array(agent_color(k))).sum(axis=-1) < 0.1).sum())


@pytest.fixture(scope="module")
def single(synth_root, synth_submaps, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_single")
    return evaluate_run(synth_submaps["synth_agent1"], out=out, data_root=synth_root), out


def test_single_submap_outputs(single):
    res, out = single
    doc = read_eval(out / "eval.json")
    assert doc["sequence"] == "synth_agent1" and doc["dataset"] == "SynthMultiagent"
    assert doc["agents"] == ["synth_agent1"] and doc["run"]["layout"] == "submap"
    for subset in ("keyframes", "frames"):
        rec = doc["ate"][subset]["per_agent"]["synth_agent1"]
        assert rec["sim3"]["rmse"] < 0.03, f"ATE {rec['sim3']['rmse']:.4f} m"  # the path is ~4.5 m long
        assert rec["sim3"]["rmse"] <= rec["se3"]["rmse"] + 1e-12
        assert rec["sim3"]["n"] > 10
    assert doc["ate"]["frames"]["per_agent"]["synth_agent1"]["sim3"]["n"] == 120
    joint = doc["ate"]["keyframes"]["joint"]["sim3"]["rmse"]
    assert joint == pytest.approx(doc["ate"]["keyframes"]["per_agent"]["synth_agent1"]["sim3"]["rmse"])
    m = doc["recon"]["merged"]
    assert m["accuracy"] < 0.08 and m["completion"] < 0.05 and m["fscore"] > 0.8, \
        f"accuracy {m['accuracy']:.4f} m, completion {m['completion']:.4f} m, F-score {m['fscore']:.3f}"
    assert m["chamfer"] == pytest.approx((m["accuracy"] + m["completion"]) / 2)
    assert m["completion_ratio"] == pytest.approx(100 * m["recall"])
    assert m["icp_fitness"] > 0.5 and m["n_gt"] > 1000
    rt = doc["runtime"]["per_agent"]["synth_agent1"]
    assert rt["frames"] == 120 and rt["fps"] > 0 and "matching" in rt["stages"]
    for name in ("trajectories.png", "map.png"):
        assert png_size(out / name) == FIGURE_SIZE
        assert _colour_pixels(out / name, 0) > 500
    table = (out / "table.md").read_text()
    assert "| Agent | synth_agent1 |" in table and "| Agent 1 |" in table and "Acc. [cm]" in table
    assert res.doc["ate"] == doc["ate"]


def test_cli_with_gt_files_agrees_with_evo(synth_root, synth_submaps, single, tmp_path, capsys):
    _, first = single
    submap = synth_submaps["synth_agent1"]
    seq_gt = read_eval(first / "eval.json")["run"]["ground_truth"]["synth_agent1"]
    assert "synth_agent1" in seq_gt
    ts, poses = open_sequence(resolve_sequence("synth_agent1", data_root=synth_root)).gt_trajectory()
    write_tum(tmp_path / "gt.txt", ts, poses)
    rc = main(["eval", "--run", str(submap), "--gt", f"synth_agent1={tmp_path / 'gt.txt'}", "--data-root",
               str(synth_root), "--out", str(tmp_path / "out"), "--no-plots", "--no-icp"])
    assert rc == 0
    assert "ATE RMSE [cm], keyframes" in capsys.readouterr().out
    doc = json.loads((tmp_path / "out" / "eval.json").read_text())
    for subset, name in (("keyframes", "keyframes.txt"), ("frames", "trajectory.txt")):
        for alignment, flags in (("sim3", (True, True)), ("se3", (True, False))):
            ref, n = evo_rmse(tmp_path / "gt.txt", submap / name, *flags)
            rec = doc["ate"][subset]["per_agent"]["synth_agent1"][alignment]
            assert rec["n"] == n and abs(rec["rmse"] - ref) < 1e-6
    assert not (tmp_path / "out" / "map.png").exists()


def _fake_fused(root, synth_root, synth_submaps):
    """A fused folder in the layout of gtsam_mamd.server.fuse: each agent mapped into the GT frame
    by its own Sim(3) (a perfect fusion), one map with agent labels, a submap the server skipped,
    and a listed agent whose files are missing (so the labels of the others must be renumbered)."""
    (root / "keyframes").mkdir(parents=True)
    (root / "trajectories").mkdir()
    order = ["synth_agent1", "ghost", "synth_agent2", "synth_agent3"]
    xyz, rgb, labels = [], [], []
    for name in AGENTS:
        sub = synth_submaps[name]
        ts, poses = open_sequence(resolve_sequence(name, data_root=synth_root)).gt_trajectory()
        kf = Trajectory.read(sub / "keyframes.txt")
        T = ate(Trajectory(ts, poses), kf, "sim3").T_align
        for folder, file in (("keyframes", "keyframes.txt"), ("trajectories", "trajectory.txt")):
            est = Trajectory.read(sub / file)
            write_tum(root / folder / f"{name}.txt", est.timestamps, T @ est.poses)
        ply = read_ply(sub / "map.ply")
        xyz.append(act(T, ply["xyz"]))
        rgb.append(ply["rgb"])
        labels.append(np.full(len(ply["xyz"]), order.index(name), np.uint8))
    write_ply(root / "map.ply", np.concatenate(xyz), np.concatenate(rgb), {"agent": np.concatenate(labels)})
    agents = [{"name": n, "url": str(synth_submaps.get(n, root / "ghost"))} for n in order]
    report = {"agents": agents, "skipped": [{"url": "/runs/bad", "reason": "checksum mismatch"}],
              "components": [order], "timings": {"edges": 1.5, "graph": 0.5}, "wall_seconds": 2.5}
    (root / "report.json").write_text(json.dumps(report))
    return root


@pytest.fixture(scope="module")
def fused(synth_root, synth_submaps, tmp_path_factory):
    root = _fake_fused(tmp_path_factory.mktemp("fused") / "fused", synth_root, synth_submaps)
    return evaluate_run(root, data_root=synth_root), root


def test_fused_layout(fused):
    res, root = fused
    doc = read_eval(root / "eval.json")
    assert doc["agents"] == list(AGENTS) and doc["sequence"] == "synth_room"
    assert doc["run"]["layout"] == "fused"
    assert doc["run"]["skipped"] == {"/runs/bad": "checksum mismatch", "ghost": "no keyframes/ghost.txt in the run"}
    for subset in ("keyframes", "frames"):
        joint = doc["ate"][subset]["joint"]["sim3"]
        assert joint["rmse"] < 0.03 and abs(joint["scale"] - 1) < 0.01, \
            f"joint ATE {joint['rmse']:.4f} m, scale {joint['scale']:.4f}"  # agents already in the GT frame
        assert set(joint["per_agent"]) == set(AGENTS)
    assert set(doc["recon"]) == {"merged", *AGENTS}
    assert doc["recon"]["merged"]["fscore"] > 0.8, f"F-score {doc['recon']['merged']['fscore']:.3f}"
    for name in AGENTS:  # each agent against its own keyframes' cloud
        assert doc["recon"][name]["accuracy"] < 0.08 and doc["recon"][name]["n_est"] > 1000, doc["recon"][name]
    rt = doc["runtime"]
    assert set(rt["per_agent"]) == set(AGENTS) and rt["overall"]["frames"] == 360
    assert rt["server"]["seconds"] == 2.5 and rt["server"]["stages"]["edges"]["seconds"] == 1.5
    assert 0 < rt["overall"]["fps_pipeline"] < rt["overall"]["fps"] * 3
    for k in range(3):
        assert _colour_pixels(root / "map.png", k) > 300
        assert _colour_pixels(root / "trajectories.png", k) > 300
    assert png_size(root / "map.png") == FIGURE_SIZE
    assert "All agents (joint)" in res.table and "| Agent 3 |" in res.table and "Server: 2.50 s" in res.table
    assert "left out /runs/bad: checksum mismatch" in res.table


def test_fused_folder_without_report_needs_gt(fused, tmp_path, synth_root):
    _, root = fused
    bare = tmp_path / "bare"
    (bare / "keyframes").mkdir(parents=True)
    for name in AGENTS[:2]:
        (bare / "keyframes" / f"{name}.txt").write_bytes((root / "keyframes" / f"{name}.txt").read_bytes())
    run = open_run(bare)
    assert list(run.agents) == list(AGENTS[:2]) and run.map_xyz is None
    with pytest.raises(DataError, match="synth_agent1.*--gt synth_agent1=TUM_FILE"):
        evaluate_run(bare)
    with pytest.raises(DataError, match="2 files for 2 agents|1 files for 2 agents"):
        evaluate_run(bare, gt=[str(root / "keyframes" / "synth_agent1.txt")])
    with pytest.raises(DataError, match="no agent nobody"):
        evaluate_run(bare, gt=[f"nobody={root / 'map.ply'}"])
    gt = [str(root / "trajectories" / f"{n}.txt") for n in AGENTS[:2]]  # the estimates as their own "GT"
    res = evaluate_run(bare, gt=gt, out="memory://eval_bare")  # outputs through fsspec
    assert res.doc["ate"]["keyframes"]["joint"]["sim3"]["rmse"] < 1e-3
    assert "frames" not in res.doc["ate"] and res.doc.get("recon") is None and res.doc.get("runtime") is None
    assert any("no manifest" in n for n in res.doc["run"]["notes"])
    fs = fsspec.filesystem("memory")
    assert json.loads(fs.cat("/eval_bare/eval.json"))["agents"] == list(AGENTS[:2])
    assert fs.cat("/eval_bare/trajectories.png")[:8] == b"\x89PNG\r\n\x1a\n" and not fs.exists("/eval_bare/map.png")


def test_cli_errors(tmp_path, capsys):
    assert main(["eval", "--run", str(tmp_path / "nothing")]) == 2
    assert "run folder not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["eval", "--run", str(tmp_path / "empty")]) == 2
    assert "neither a submap" in capsys.readouterr().err
    assert main(["eval", "--table", str(tmp_path / "empty")]) == 2
    assert "evaluation not found" in capsys.readouterr().err


def test_cli_table_merges_runs_with_baselines(single, fused, tmp_path, capsys):
    _, first = single
    _, root = fused
    doc = read_eval(root / "eval.json")
    doc.pop("source")
    write_eval(tmp_path / "apart0" / "eval.json", {**doc, "sequence": "Apart-0", "dataset": "ReplicaMultiagent"})
    assert main(["eval", "--table", str(first / "eval.json"), str(root), str(tmp_path / "apart0"),
                 "--out", str(tmp_path / "table.md")]) == 0
    text = capsys.readouterr().out
    assert text == (tmp_path / "table.md").read_text()
    assert "| Agent | synth_agent1 | synth_room | Apart-0 |" in text
    assert "MAGiC-SLAM (RGB-D) [1]" in text and "ATE RMSE [cm], frames" in text
    row = next(line for line in text.splitlines() if line.startswith("| Agent 3 |"))
    assert row.split("|")[2].strip() == "–"  # the single-agent run has no third agent
    assert main(["eval", "--table", str(root), "--mode", "joint", "--subset", "keyframes", "--no-baselines"]) == 0
    text = capsys.readouterr().out
    assert "All agents (joint)" in text and "MAGiC" not in text and "ATE RMSE [cm], frames" not in text
