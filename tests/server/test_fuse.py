"""The server end to end on the synthetic 3-agent scene with the simulated prior.

One clean fusion is shared by the module; later fusions reuse its pair cache, so each decodes only
the pairs it adds. Accuracy is judged against the scene's size, taken as the diagonal of the
bounding box of all agents' ground-truth camera positions (smaller than the room, so stricter).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import shutil
from pathlib import Path

import fsspec
import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.cli import main
from gtsam_mamd.config import load_config
from gtsam_mamd.data.ply import read_ply
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.eval.ate import Trajectory, ate, joint_ate
from gtsam_mamd.eval import forged as forged_edges
from gtsam_mamd.export.run import export_run
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.prior import make_prior
from gtsam_mamd.server import PairCache, fuse
from gtsam_mamd.submap.format import AgentInfo
from gtsam_mamd.submap.reader import read_submap
from gtsam_mamd.submap.writer import write_submap
from tests.conftest import SYNTH_OVERRIDES

AGENTS = ("synth_agent1", "synth_agent2", "synth_agent3")


def _gt(synth_root, name: str) -> Trajectory:
    seq = open_sequence(resolve_sequence(name, data_root=synth_root), load_config().dataset)
    ts, poses = seq.gt_trajectory()
    return Trajectory(ts, poses, f"{name} ground truth")


def _scene_size(gts) -> float:
    p = np.concatenate([g.positions for g in gts])
    return float(np.linalg.norm(p.max(0) - p.min(0)))


def _joint(out: Path, gts: dict[str, Trajectory]):
    return joint_ate({k: (g, Trajectory.read(out / "trajectories" / f"{k}.txt")) for k, g in gts.items()}, "sim3")


def _rotation_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(sim3.rotation_angle(A, B)))


@pytest.fixture(scope="module")
def cfg():
    return load_config(overrides=SYNTH_OVERRIDES)


@pytest.fixture(scope="module")
def prior():
    return make_prior("simulated", device="cpu")


@pytest.fixture(scope="module")
def gts(synth_root):
    return {name: _gt(synth_root, name) for name in AGENTS}


@pytest.fixture(scope="module")
def clean(synth_submaps, cfg, prior, tmp_path_factory):
    cache = PairCache()
    out = tmp_path_factory.mktemp("fused")
    result = fuse([synth_submaps[a] for a in AGENTS], out, prior, cfg, cache=cache)
    return result, cache, out


def test_fused_joint_ate_within_2_percent_of_scene(clean, gts):
    result, _, out = clean
    size = _scene_size(gts.values())
    joint = _joint(out, gts)
    assert joint.rmse <= 0.02 * size, f"joint ATE {joint.rmse:.4f} m, scene {size:.2f} m"
    for name, stats in joint.per_agent.items():
        assert stats.rmse <= 0.02 * size, f"{name}: {stats.rmse:.4f} m under the joint alignment"
        assert stats.n == 120  # every frame of every agent is in the fused trajectory
    assert result.report["components"] == [list(AGENTS)]


def test_agent_transforms_match_the_truth(clean, gts, synth_submaps):
    result, _, _ = clean
    # each agent's map is in its first camera's frame, up to the agent's own scale
    own = {a: ate(gts[a], Trajectory.read(synth_submaps[a] / "trajectory.txt"), "sim3").T_align for a in AGENTS}
    ref = AGENTS[0]
    for a in AGENTS[1:]:
        R_true = sim3.inverse(gts[ref].poses[0]) @ gts[a].poses[0]
        s_true = float(sim3.scale(own[a]) / sim3.scale(own[ref]))
        for which in ("T_initial", "T_fused"):
            T = np.array(result.transforms["agents"][a][which])
            rot, scale_err = _rotation_deg(T, R_true), abs(float(sim3.scale(T)) / s_true - 1)
            assert rot < 1.0 and scale_err < 0.02, f"{a} {which}: rotation {rot:.3f} deg, scale error {scale_err:.4f}"


def test_outputs_and_report(clean, synth_submaps):
    result, _, out = clean
    report = json.loads((out / "report.json").read_text())
    assert report["skipped"] == [] and report["reference"] == AGENTS[0]
    pairs = {f"{a}|{b}" for i, a in enumerate(AGENTS) for b in AGENTS[i:]}
    assert set(report["loops"]) == pairs
    for pair, c in report["loops"].items():
        assert c["candidates"] >= c["verified"] >= c["accepted"] >= 1, pair
        assert c["verified"] - c["accepted"] == c["rejected"]
    res = report["residuals"]
    assert res["after"] <= res["before"]
    assert set(report["timings"]) >= {"read", "retrieval", "edges", "align", "graph", "output"}
    assert report["cache"] == {"decoded": report["counts"]["candidates"], "hits": 0}
    for a in AGENTS:
        assert len(np.loadtxt(out / "trajectories" / f"{a}.txt", ndmin=2)) == 120
        assert len(np.loadtxt(out / "keyframes" / f"{a}.txt", ndmin=2)) == len(read_submap(synth_submaps[a]).kf_id)
    cloud = read_ply(out / "map.ply")
    assert set(np.unique(cloud["agent"]).tolist()) == {0, 1, 2} and len(cloud["xyz"]) > 10000
    transforms = json.loads((out / "transforms.json").read_text())
    assert np.allclose(transforms["agents"][AGENTS[0]]["T_initial"], np.eye(4))
    for agent in result.buffer.agents:  # the keyframes' Sim(3) scales, which their TUM lines drop
        assert np.allclose(transforms["agents"][agent.name]["keyframe_scales"],
                           [sim3.scale(result.poses[g]) for g in agent.gids])
    assert "fused 3 agent(s)" in result.summary and len(result.summary.splitlines()) < 40


def test_export_reads_the_fused_folder(clean, tmp_path):
    """The exported trajectories of a fused folder are the server's, rebuilt from its files."""
    _, _, out = clean
    res = export_run(out, "tum", tmp_path / "tum")
    assert [a.name for a in res.scene.agents] == list(AGENTS)
    for a in AGENTS:
        np.testing.assert_allclose(np.loadtxt(tmp_path / "tum" / f"{a}.txt"),
                                   np.loadtxt(out / "trajectories" / f"{a}.txt"), atol=1e-5, err_msg=a)


def test_refusion_reuses_the_cache_and_warm_starts(clean, cfg, prior, gts, synth_submaps, tmp_path):
    result, cache, out = clean
    urls = [synth_submaps[a] for a in AGENTS]
    warm = {result.buffer.key_of[g]: T for g, T in result.poses.items()}
    again = fuse(urls, tmp_path / "again", prior, cfg, cache=cache, initial=warm)
    assert again.report["cache"] == {"decoded": 0, "hits": result.report["counts"]["candidates"]}
    assert again.robust.rounds[0].iterations <= 2 < result.robust.rounds[0].iterations
    # a warm start partly in another frame (agent 3 was its own component) and missing new keyframes
    M = sim3.make(np.eye(3)[[1, 2, 0]], np.array([5.0, 1.0, 2.0]), 2.0)
    moved = {k: (M @ T if k[0] == "synth_agent3" else T) for k, T in warm.items()
             if not (k[0] == "synth_agent2" and k[1] > 8)}
    third = fuse(urls, tmp_path / "third", prior, cfg, cache=cache, initial=moved)
    assert third.report["cache"]["decoded"] == 0
    assert _joint(tmp_path / "third", gts).rmse <= 1.1 * _joint(out, gts).rmse


def test_cache_serves_pairs_in_either_order():
    import torch

    n = 12
    g = torch.Generator().manual_seed(0)
    e = Edge(3, 5, torch.randint(0, n, (n,), generator=g).int(), torch.rand(n, generator=g) > 0.5,
             torch.rand(n, generator=g).half(), torch.randint(0, n, (n,), generator=g).int(),
             torch.rand(n, generator=g) > 0.5, torch.rand(n, generator=g).half(), "inter")
    cache = PairCache()
    cache.put(("a", 0), ("b", 1), e)
    back = cache.get(("b", 1), ("a", 0), 7, 2, "inter")
    assert (back.i, back.j) == (7, 2)
    assert torch.equal(back.idx_i2j, e.idx_j2i) and torch.equal(back.valid_j, e.valid_i)
    assert torch.equal(back.idx_j2i, e.idx_i2j) and torch.equal(back.Q_i, e.Q_j)
    assert cache.get(("a", 0), ("c", 1), 0, 1, "inter") is None


@pytest.mark.parametrize("stage", ["alignment", "robust"])
def test_wrong_inter_agent_loops_are_rejected(clean, cfg, prior, gts, synth_submaps, tmp_path, stage):
    """20 % wrong inter-agent candidates: half decoded honestly, half forged to pass verification
    (a true edge's matches pasted onto the wrong pair, as a network hallucinating overlap would).
    With ``robust`` the alignment's consensus check is off, so the graph stage alone must catch them."""
    result, cache, out = clean
    buf = result.buffer
    true_inter = [v.edge for v in result.verified if v.accepted and v.candidate.kind == "inter"]
    proposed = {v.candidate.key for v in result.verified}
    wrong = forged_edges.wrong_pairs(buf.keyframes, buf.agent_of, int(round(0.2 * len(true_inter))), exclude=proposed)
    forged = wrong[: len(wrong) // 2]
    cache = cache.copy()  # the forged matches must not leak into the other tests
    for (i, j), e in zip(forged, true_inter):
        cache.put(buf.key_of[i], buf.key_of[j], Edge(i, j, e.idx_i2j, e.valid_j, e.Q_j, e.idx_j2i, e.valid_i,
                                                     e.Q_i, "inter"))
    run_cfg = load_config(overrides=SYNTH_OVERRIDES + (("server.align_min_inliers=0.0",) if stage == "robust" else ()))
    bad = fuse([synth_submaps[a] for a in AGENTS], tmp_path, prior, run_cfg, cache=cache,
               extra_candidates=[(buf.key_of[i], buf.key_of[j]) for i, j in wrong])
    records = {(tuple(r["i"]), tuple(r["j"])): r for r in bad.report["edges"]}
    rejected = {(tuple(r["i"]), tuple(r["j"])) for r in bad.report["rejected_edges"]}
    for i, j in wrong:
        rec = records[(buf.key_of[i], buf.key_of[j])]
        assert rec["source"] == "injected" and rec["status"] != "accepted", rec
        if (i, j) in forged:
            assert rec["status"] == f"rejected_{stage}" and (buf.key_of[i], buf.key_of[j]) in rejected, rec
        else:
            assert rec["status"] == "unverified", rec
    assert sum(c["rejected"] for c in bad.report["loops"].values()) >= len(forged)
    clean_ate, bad_ate = _joint(out, gts).rmse, _joint(tmp_path, gts).rmse
    assert bad_ate <= 1.1 * clean_ate, f"ATE {bad_ate:.4f} m with wrong loops, {clean_ate:.4f} m without"


@pytest.mark.slow
@pytest.mark.parametrize("case", ["scattered", "consistent_group", "intra_agent"])
def test_forged_loops_half_as_many_as_true_ones_are_rejected(clean, cfg, prior, gts, synth_submaps, tmp_path, case):
    """Forged, verification-passing loops numbering 50 % of the true ones (eval/forged.py):
    ``scattered`` (true matches pasted onto random non-overlapping inter-agent pairs),
    ``consistent_group`` (all of agent 3's forged edges from one wrong agent transform: 60 deg about
    the vertical and 1 m off), ``intra_agent`` (wrong loop closures inside agent 2's own submap,
    half as many as the true intra-agent loops of all agents). Each is rejected, by the stage the
    report names, and the joint ATE stays within 10 % of the clean fusion's."""
    result, cache, out = clean
    buf = result.buffer
    proposed = {v.candidate.key for v in result.verified}
    true = {k: [v.edge for v in result.verified if v.accepted and v.candidate.kind == k] for k in ("inter", "loop")}
    urls = [synth_submaps[a] for a in AGENTS]
    if case == "scattered":
        n = int(round(0.5 * len(true["inter"])))
        pairs = forged_edges.wrong_pairs(buf.keyframes, buf.agent_of, n, seed=1, exclude=proposed)
        forged = [forged_edges.pasted(i, j, e, "inter") for (i, j), e in zip(pairs, itertools.cycle(true["inter"]))]
    elif case == "consistent_group":
        n = int(round(0.5 * len(true["inter"])))
        centre = np.mean([kf.frame.encoding.arrays["T_wc_gt"][:3, 3] for kf in buf.keyframes.values()], 0) * [1, 1, 0]
        E = forged_edges.vertical_rotation(60.0, [1.0, 0.0, 0.0], centre)
        forged = forged_edges.aliased_group(buf.keyframes, buf.agent_of, 2, E, n, 0.12, proposed)
        assert len(forged) == n and all(2 in (buf.agent_of[e.i], buf.agent_of[e.j]) for e in forged)
    else:
        n = int(round(0.5 * len(true["loop"])))
        pairs = forged_edges.wrong_pairs(buf.keyframes, buf.agent_of, n, seed=1, same_agent=1, exclude=proposed)
        forged = [forged_edges.pasted(i, j, e, "loop") for (i, j), e in zip(pairs, itertools.cycle(true["inter"]))]
        data = read_submap(synth_submaps[AGENTS[1]])
        wrong_loops = [{"i": buf.key_of[e.i][1], "j": buf.key_of[e.j][1], "kind": "loop"} for e in forged]
        urls[1] = tmp_path / "agent2_with_wrong_loops"
        write_submap(urls[1], dataclasses.replace(data, edges=data.edges + wrong_loops))
    cache = cache.copy()  # the forged matches must not leak into the other tests
    keys = [(buf.key_of[e.i], buf.key_of[e.j]) for e in forged]
    for key, e in zip(keys, forged):
        cache.put(*key, e)
    bad = fuse(urls, tmp_path / "out", prior, cfg, cache=cache, extra_candidates=keys if case != "intra_agent" else ())
    records = {(tuple(r["i"]), tuple(r["j"])): r for r in bad.report["edges"]}
    listed = {(tuple(r["i"]), tuple(r["j"])): r["status"] for r in bad.report["rejected_edges"]}
    stage = "rejected_robust" if case == "intra_agent" else "rejected_alignment"
    for key in keys:
        rec = records[key]
        assert rec["match_frac"] >= cfg.server.min_match_frac, rec  # it passed verification
        assert rec["source"] == ("agent" if case == "intra_agent" else "injected"), rec
        assert rec["status"] == stage and listed[key] == stage, rec
    scores = forged_edges.rejection_scores(bad.report, keys)
    assert scores["recall"] == 1.0 and scores["forged"] == n, scores
    clean_ate, bad_ate = _joint(out, gts).rmse, _joint(tmp_path / "out", gts).rmse
    assert bad_ate <= 1.1 * clean_ate, f"{case}: ATE {bad_ate:.4f} m with {n} forged loops, {clean_ate:.4f} m without"


def _moved_submap(src: Path, dst: str, name: str, offset: np.ndarray) -> str:
    """The same recording placed elsewhere: ground truth shifted, so the simulated prior sees no overlap."""
    data = read_submap(src)
    enc = dict(data.encodings)
    enc["T_wc_gt"] = enc["T_wc_gt"].copy()
    enc["T_wc_gt"][:, :3, 3] += offset
    manifest = dataclasses.replace(data.manifest, agent=AgentInfo(7, name))
    write_submap(dst, dataclasses.replace(data, manifest=manifest, encodings=enc))
    return dst


def test_non_overlapping_agent_is_its_own_component(clean, cfg, prior, gts, synth_submaps, tmp_path):
    _, cache, _ = clean
    far = _moved_submap(synth_submaps["synth_agent3"], str(tmp_path / "far"), "far_agent", np.array([100.0, 0, 0]))
    out = tmp_path / "out"
    result = fuse([synth_submaps["synth_agent1"], synth_submaps["synth_agent2"], far], out, prior, cfg, cache=cache)
    rep = result.report
    assert rep["components"] == [["synth_agent1", "synth_agent2"], ["far_agent"]]
    far_row = next(a for a in rep["agents"] if a["name"] == "far_agent")
    assert far_row["component"] == 1 and far_row["placed_by"].startswith("own frame")
    assert rep["loops"]["synth_agent1|far_agent"]["accepted"] == 0
    assert np.allclose(result.transforms["agents"]["far_agent"]["T_initial"], np.eye(4))
    assert (out / "trajectories" / "far_agent.txt").exists() and (out / "map_component1.ply").exists()
    assert set(np.unique(read_ply(out / "map.ply")["agent"]).tolist()) == {0, 1}
    assert "components: 2" in result.summary
    two = {k: gts[k] for k in ("synth_agent1", "synth_agent2")}
    assert _joint(out, two).rmse <= 0.02 * _scene_size(two.values())


def test_corrupted_and_missing_submaps_are_skipped(clean, cfg, prior, gts, synth_submaps, tmp_path):
    _, cache, _ = clean
    bad = tmp_path / "corrupt"
    shutil.copytree(synth_submaps["synth_agent2"], bad)
    target = next(bad.glob("data-*/keyframes.npz"))
    blob = bytearray(target.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    target.write_bytes(bytes(blob))
    missing = tmp_path / "never_published"
    # untrusted: a manifest whose payload is another agent's, by path traversal
    thief = shutil.copytree(synth_submaps["synth_agent2"], tmp_path / "thief")
    manifest = json.loads((thief / "manifest.json").read_text())
    manifest["payload"] = f"../{synth_submaps['synth_agent2'].name}/{manifest['payload']}"
    (thief / "manifest.json").write_text(json.dumps(manifest))
    out = tmp_path / "out"
    result = fuse([synth_submaps["synth_agent1"], bad, missing, thief, synth_submaps["synth_agent3"]], out, prior, cfg,
                  cache=cache)
    skipped = {s["url"]: s["reason"] for s in result.report["skipped"]}
    assert "corrupted (checksum mismatch)" in skipped[str(bad)] and "keyframes.npz" in skipped[str(bad)]
    assert "no such submap directory" in skipped[str(missing)]
    assert "refused file name" in skipped[str(thief)] and str(thief) in skipped[str(thief)]
    assert [a["name"] for a in result.report["agents"]] == ["synth_agent1", "synth_agent3"]
    assert result.summary.count("skipped:") == 3
    two = {k: gts[k] for k in ("synth_agent1", "synth_agent3")}
    assert _joint(out, two).rmse <= 0.02 * _scene_size(two.values())


def test_shared_origin_on_memory_urls(clean, prior, gts, synth_submaps):
    """Agents started in the ground-truth frame (as with --init-from-gt): submaps and outputs on memory://."""
    _, cache, _ = clean
    urls = []
    for a in AGENTS:
        data = read_submap(synth_submaps[a])
        T0 = gts[a].poses[0]
        url = f"memory://shared/{a}"
        write_submap(url, dataclasses.replace(data, T_wc=np.array([T0 @ T for T in data.T_wc])))
        urls.append(url)
    cfg = load_config(overrides=SYNTH_OVERRIDES)
    result = fuse(urls, "memory://shared/fused", prior, cfg, shared_origin=True, cache=cache)
    assert result.report["cache"]["decoded"] == 0  # the matches do not depend on the poses
    fs = fsspec.filesystem("memory")
    report = json.loads(fs.cat_file("/shared/fused/report.json"))
    assert report["shared_origin"] and all(a["placed_by"] in ("reference", "shared origin") for a in report["agents"])
    for a in AGENTS:
        entry = result.transforms["agents"][a]
        assert np.allclose(entry["T_initial"], np.eye(4))
        assert _rotation_deg(np.array(entry["T_estimated"]), np.eye(4)) < 1.0  # the estimate agrees
    est = {a: Trajectory(*result.trajectory(a), a) for a in AGENTS}
    joint = joint_ate({a: (gts[a], est[a]) for a in AGENTS}, "sim3")
    assert joint.rmse <= 0.02 * _scene_size(gts.values())
    assert fs.exists("/shared/fused/map.ply") and fs.exists("/shared/fused/trajectories/synth_agent2.txt")


def test_cli_fuse_reports_a_bad_submap(synth_submaps, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(["fuse", "--agents", str(synth_submaps["synth_agent1"]), str(tmp_path / "nothing"), "--out", str(out),
                 *[x for o in SYNTH_OVERRIDES for x in ("--set", o)], "--set", "server.k_intra=0",
                 "--set", "server.use_agent_edges=false"])
    assert code == 0
    text = capsys.readouterr().out
    assert "fused 1 agent(s)" in text and "skipped:" in text and "no such submap directory" in text
    assert json.loads((out / "report.json").read_text())["skipped"][0]["url"] == str(tmp_path / "nothing")
    assert main(["fuse", "--agents", str(tmp_path / "nothing"), "--out", str(tmp_path / "x")]) == 2
    assert "names its prior" in capsys.readouterr().err
