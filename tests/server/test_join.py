"""Maps over days: a session joining a fused map (``fuse --map``) on the synthetic room.

Agents 1 and 2 are fused into map A. Agent 3 and a second pass of agent 1 (its frames in reverse
order: the same room walked the other way, published as another agent) join A as map B, once
with A's keyframes fixed and once refining everything. Map B is judged in A's frame: one Sim(3)
of A's trajectories onto the ground truth, applied unchanged to B's new agents.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.agent.run import run_agent
from gtsam_mamd.config import apply_overrides, load_config
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.errors import MapError
from gtsam_mamd.eval.ate import Trajectory, joint_ate
from gtsam_mamd.prior.retrieval_method import choose
from gtsam_mamd.server import PairCache, fuse
from gtsam_mamd.server import loops
from gtsam_mamd.server.format import MAP_STATE, REPORT, MapState, open_run
from gtsam_mamd.server.fuse import read_published
from gtsam_mamd.server.join import Join
from gtsam_mamd.server.map_state import open_map
from gtsam_mamd.server.pair_store import PersistentPairCache
from gtsam_mamd.submap.format import sha256
from tests.server.test_fuse import cfg, prior  # noqa: F401 (the module's fixtures)

OLD = ("synth_agent1", "synth_agent2")
PASS2 = "synth_agent1_pass2"


def folder_hash(path: Path) -> str:
    """sha256 over every file's relative path and bytes."""
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(f.relative_to(path).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _reversed_copy(part: Path, out: Path) -> Path:
    """A sequence folder holding ``part``'s frames and poses in reverse order."""
    (out / "results").mkdir(parents=True)
    frames = sorted((part / "results").glob("frame*.jpg"))
    n = len(frames)
    for k in range(n):
        src = n - 1 - k
        shutil.copy(part / "results" / f"frame{src:06d}.jpg", out / "results" / f"frame{k:06d}.jpg")
        shutil.copy(part / "results" / f"depth{src:06d}.png", out / "results" / f"depth{k:06d}.png")
    lines = (part / "traj.txt").read_text().strip().splitlines()
    (out / "traj.txt").write_text("\n".join(reversed(lines)) + "\n")
    shutil.copy(part / "camera.json", out / "camera.json")
    return out


def _gt(spec) -> Trajectory:
    ts, poses = open_sequence(spec, load_config().dataset).gt_trajectory()
    return Trajectory(ts, poses, f"{spec.name} ground truth")


@pytest.fixture(scope="module")
def pass2(synth_root, cfg, prior, tmp_path_factory):
    """The second pass of agent 1: its sequence spec and submap."""
    part = synth_root / "SynthMultiagent" / "synth_room" / "synth_room_part1"
    seq = _reversed_copy(part, tmp_path_factory.mktemp("pass2") / PASS2)
    spec = resolve_sequence(str(seq))
    out = tmp_path_factory.mktemp("pass2_submap") / PASS2
    run_agent(spec, out, prior, cfg, agent_id=3, progress=False)
    return spec, out


@pytest.fixture(scope="module")
def map_a(synth_map_a):
    """Map A's folder, and a cache of every pair its fusion decoded (not backed by a folder)."""
    out, pairs = synth_map_a
    return out, PersistentPairCache(pairs).copy()


class Decodes:
    """Records the keyframe pairs handed to the matcher (their global ids)."""

    def __init__(self, monkeypatch):
        self.pairs: list[tuple[int, int]] = []
        match = loops.match_pairs_parallel

        def counted(prior, pairs, *a, **k):
            self.pairs += [(p.id, q.id) for p, q in pairs]
            return match(prior, pairs, *a, **k)

        monkeypatch.setattr(loops, "match_pairs_parallel", counted)


@pytest.fixture(scope="module")
def joined(map_a, synth_submaps, pass2, cfg, prior, tmp_path_factory):
    """Map B with A fixed (and the pairs it decoded), then map B refined from the same pairs."""
    a_dir, _ = map_a
    before = folder_hash(a_dir)
    mp = pytest.MonkeyPatch()
    decodes = Decodes(mp)
    cache = PairCache()
    new = [synth_submaps["synth_agent3"], pass2[1]]
    fixed = fuse(new, tmp_path_factory.mktemp("map_b_fixed"), prior, cfg, cache=cache,
                 join=Join(str(a_dir), map_fixed=True))
    mp.undo()
    refined = fuse(new, tmp_path_factory.mktemp("map_b_refined"), prior, cfg, cache=cache.copy(),
                   join=Join(str(a_dir), map_fixed=False))
    return fixed, refined, decodes.pairs, before, cache


def _map_frame_errors(result, map_dir: Path, gts: dict[str, Trajectory]) -> dict[str, float]:
    """Position RMSE [m] of each agent of ``result`` under the Sim(3) of map A's agents onto the truth."""
    a = joint_ate({k: (gts[k], Trajectory.read(map_dir / "trajectories" / f"{k}.txt")) for k in OLD}, "sim3")
    errors = {}
    for name in result.report["map"]["join"]["new_agents"]:
        est = Trajectory.read(Path(result.out) / "trajectories" / f"{name}.txt")
        gt = gts[name]
        idx = np.abs(gt.timestamps[None] - est.timestamps[:, None]).argmin(1)
        p = sim3.act(a.T_align, est.positions)
        errors[name] = float(np.sqrt(np.mean(np.sum((p - gt.positions[idx]) ** 2, axis=1))))
    return errors


@pytest.fixture(scope="module")
def gts(synth_root, pass2):
    out = {n: _gt(resolve_sequence(n, data_root=synth_root)) for n in (*OLD, "synth_agent3")}
    out[PASS2] = _gt(pass2[0])
    return out


def test_join_places_new_agents_within_1cm_in_the_map_frame(joined, map_a, gts):
    fixed, refined = joined[:2]
    assert fixed.report["map"]["join"]["new_agents"] == ["synth_agent3", PASS2]
    assert fixed.report["components"] == [[*OLD, "synth_agent3", PASS2]]
    for result in (fixed, refined):
        for name, err in _map_frame_errors(result, map_a[0], gts).items():
            assert err <= 0.01, f"{name}: {100 * err:.2f} cm in the map's frame"


def test_map_fixed_keeps_old_keyframes_bitwise(joined, map_a):
    fixed, refined = joined[:2]
    a_dir = Path(map_a[0])
    old = MapState.from_json((a_dir / MAP_STATE).read_bytes(), "A")
    new = MapState.from_json((Path(fixed.out) / MAP_STATE).read_bytes(), "B")
    for key, T in old.poses.items():
        assert np.array_equal(new.poses[key], T), key
    for name in OLD:
        assert (Path(fixed.out) / "keyframes" / f"{name}.txt").read_bytes() == \
               (a_dir / "keyframes" / f"{name}.txt").read_bytes()
    moved = max(float(np.abs(MapState.from_json((Path(refined.out) / MAP_STATE).read_bytes(), "B").poses[k] - T).max())
                for k, T in old.poses.items())
    assert moved > 0.0  # refining moves old keyframes (a little)
    assert new.parent["url"] == str(a_dir.resolve())
    assert new.parent["report_sha256"] == sha256((a_dir / REPORT).read_bytes())


def test_join_decodes_only_new_pairs(joined, map_a):
    fixed, refined, decoded = joined[:3]
    state = MapState.from_json((Path(map_a[0]) / MAP_STATE).read_bytes(), "A")
    buf = fixed.buffer
    new = {buf.agents[a].name for a in range(len(OLD), len(buf.agents))}
    assert decoded, "the join decoded nothing"
    for i, j in decoded:
        assert buf.key_of[i][0] in new or buf.key_of[j][0] in new, (buf.key_of[i], buf.key_of[j])
    assert len(decoded) == len(set(decoded)) == fixed.report["cache"]["decoded"]
    assert fixed.report["cache"]["hits"] == len(state.edges)  # every old edge came from the map's pairs
    assert refined.report["cache"]["decoded"] == 0
    # old keyframe pairs that were not accepted edges of A are not even proposed
    old_pairs = {(buf.key_of[v.candidate.i], buf.key_of[v.candidate.j]) for v in fixed.verified
                 if buf.key_of[v.candidate.i][0] not in new and buf.key_of[v.candidate.j][0] not in new}
    assert old_pairs == {(tuple(e.i), tuple(e.j)) for e in state.edges}


def test_join_proposes_the_scratch_candidates_with_a_new_keyframe(joined, cfg, prior):
    """Both directions, as a fusion of all four agents from scratch proposes them, and no other pair."""
    buf = joined[0].buffer
    new = set(range(len(OLD), len(buf.agents)))
    setup = choose(prior, cfg.retrieval.method, cfg.server.min_score, encodes=False)
    index = loops.build_index(buf, cfg.retrieval.index, setup)
    scratch = {c.key for c in loops.propose(buf, cfg.server, setup.min_score, index)
               if buf.agent_of[c.i] in new or buf.agent_of[c.j] in new}
    join = loops.propose(buf, cfg.server, setup.min_score, index, new=new)
    assert {c.key for c in join} == scratch
    assert any((buf.agent_of[c.i] in new) != (buf.agent_of[c.j] in new) for c in join), "no old-new pair"


def test_parent_map_untouched_and_new_map_complete(joined, map_a):
    fixed, refined, _, before, _ = joined
    assert folder_hash(Path(map_a[0])) == before
    for result in (fixed, refined):
        assert read_published(result.out) is not None
        run = open_run(result.out)
        assert set(run.agents) == {*OLD, "synth_agent3", PASS2}
        state, _, _ = open_map(result.out)  # a joined map is itself a map
        assert [s.agent for s in state.submaps] == [*OLD, "synth_agent3", PASS2]


def _short(cfg):
    """``cfg`` with a short global solve, for maps whose poses the test does not judge."""
    return apply_overrides(cfg, ["server.max_iters=2", "server.robust_iters=0"])


def test_final_map_is_fixed_by_default(map_a, synth_submaps, cfg, prior, tmp_path):
    final = tmp_path / "final"
    fuse([synth_submaps[a] for a in OLD], final, prior, _short(cfg), cache=map_a[1].copy(), final=True)
    assert Join(str(final)).map_fixed
    assert not Join(str(map_a[0])).map_fixed
    assert not Join(str(final), map_fixed=False).map_fixed


def _copy_map(map_a, synth_submaps, cfg, prior, tmp_path) -> tuple[Path, dict[str, Path]]:
    """Map A fused again from copies of its submaps (so the test may break them), from A's pairs."""
    subs = {}
    for a in OLD:
        subs[a] = tmp_path / "submaps" / a
        shutil.copytree(synth_submaps[a], subs[a])
    out = tmp_path / "A"
    fuse([subs[a] for a in OLD], out, prior, _short(cfg), cache=map_a[1].copy())
    return out, subs


def test_missing_or_tampered_submap_names_the_file(map_a, synth_submaps, synth_root, cfg, prior, tmp_path):
    a_dir, subs = _copy_map(map_a, synth_submaps, cfg, prior, tmp_path)
    new = [synth_submaps["synth_agent3"]]
    manifest = subs["synth_agent2"] / "manifest.json"
    text = manifest.read_bytes()
    manifest.write_bytes(text + b"\n")
    with pytest.raises(MapError, match=r"synth_agent2/manifest.json: checksum mismatch"):
        fuse(new, tmp_path / "B", prior, cfg, join=Join(str(a_dir)))
    manifest.write_bytes(text)
    payload = json.loads(text)["payload"]
    victim = sorted((subs["synth_agent2"] / payload).glob("*.npz"))[0]
    blob = bytearray(victim.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    victim.write_bytes(bytes(blob))
    with pytest.raises(MapError, match=rf"{victim.name} is corrupted \(checksum mismatch\)"):
        fuse(new, tmp_path / "B", prior, cfg, join=Join(str(a_dir)))
    shutil.rmtree(subs["synth_agent2"])
    with pytest.raises(MapError, match=r"synth_agent2/manifest.json: missing"):
        Join(str(a_dir))
    assert not (tmp_path / "B" / REPORT).exists()


def test_incompatible_map_refused_by_field(map_a, synth_submaps, prior, cfg, tmp_path):
    other = apply_overrides(cfg, ["use_calib=true"])
    with pytest.raises(MapError, match=r"map.json: use_calib is False in the map but True"):
        fuse([synth_submaps["synth_agent3"]], tmp_path / "B", prior, other, join=Join(str(map_a[0])))
    with pytest.raises(MapError, match=r"the output folder is the map being extended"):
        fuse([synth_submaps["synth_agent3"]], map_a[0], prior, cfg, join=Join(str(map_a[0])))


def test_other_map_version_refused(map_a, tmp_path):
    copy = tmp_path / "A"
    shutil.copytree(map_a[0], copy)
    doc = json.loads((copy / MAP_STATE).read_text())
    doc["version"] = 99
    blob = json.dumps(doc).encode()
    (copy / MAP_STATE).write_bytes(blob)
    with pytest.raises(MapError, match=r"map.json: checksum mismatch"):
        Join(str(copy))
    report = json.loads((copy / REPORT).read_text())
    report["outputs"][MAP_STATE] = sha256(blob)
    (copy / REPORT).write_text(json.dumps(report))
    with pytest.raises(MapError, match=r"map.json: map version 99.*field 'version'"):
        Join(str(copy))


def test_join_killed_halfway_leaves_the_parent_intact(map_a, synth_submaps, cfg, prior, tmp_path, monkeypatch):
    a_dir = Path(map_a[0])
    before = folder_hash(a_dir)

    def killed(*_a, **_k):
        raise KeyboardInterrupt("killed while building edges")

    monkeypatch.setattr(loops, "match_pairs_parallel", killed)
    with pytest.raises(KeyboardInterrupt):
        fuse([synth_submaps["synth_agent3"]], tmp_path / "B", prior, cfg, join=Join(str(a_dir)))
    assert folder_hash(a_dir) == before
    assert read_published(tmp_path / "B") is None
    open_map(str(a_dir))
    assert set(open_run(a_dir).agents) == set(OLD)


def test_eval_lineage_and_export_take_a_joined_map(joined, map_a, synth_root, tmp_path, capsys):
    from gtsam_mamd.cli import main
    from gtsam_mamd.server.format import lineage

    fixed = joined[0]
    assert lineage(fixed.out) == [str(Path(fixed.out)), str(Path(map_a[0]).resolve())]
    assert main(["eval", "--run", str(fixed.out), "--lineage", "--out", str(tmp_path / "eval"), "--no-recon",
                 "--no-plots", "--no-baselines", "--data-root", str(synth_root)]) == 0
    printed = capsys.readouterr().out
    assert "map 0 of 2" in printed and "map 1 of 2" in printed
    for k, agents in ((0, {*OLD, "synth_agent3", PASS2}), (1, set(OLD))):
        doc = json.loads((tmp_path / "eval" / str(k) / "eval.json").read_text())
        assert set(doc["agents"]) == agents
    assert main(["export", str(fixed.out), "--format", "tum", "--out", str(tmp_path / "tum")]) == 0
    assert {p.stem for p in (tmp_path / "tum").rglob("*.txt")} >= {*OLD, "synth_agent3", PASS2}
    assert main(["eval", "--run", str(fixed.out), "--lineage"]) == 2  # the parent maps are never written


def test_view_takes_a_joined_map(joined, tmp_path):
    pytest.importorskip("rerun", reason="the viz extra (rerun-sdk) is not installed: pip install 'gtsam-mamd[viz]'")
    from gtsam_mamd.cli import main
    from tests.viz.rrd import read_rows

    out = tmp_path / "map_b.rrd"
    assert main(["view", str(joined[0].out), "--save", str(out)]) == 0
    rows = read_rows(out)
    for name in (*OLD, "synth_agent3", PASS2):
        assert f"/server/trajectories/{name}" in rows and f"/server/keyframes/{name}" in rows, name
    assert "/server/fused_map" in rows


def test_changed_parent_breaks_the_lineage(joined, map_a, tmp_path):
    from gtsam_mamd.errors import DataError
    from gtsam_mamd.server.format import lineage

    a_copy, b_copy = tmp_path / "A", tmp_path / "B"
    shutil.copytree(map_a[0], a_copy)
    shutil.copytree(joined[0].out, b_copy)
    doc = json.loads((b_copy / MAP_STATE).read_text())
    doc["parent"]["url"] = str(a_copy)
    (b_copy / MAP_STATE).write_text(json.dumps(doc))
    assert lineage(b_copy) == [str(b_copy), str(a_copy)]
    (a_copy / REPORT).write_text((a_copy / REPORT).read_text() + " ")
    with pytest.raises(DataError, match=r"A/report.json: checksum mismatch"):
        lineage(b_copy)


def test_watch_joins_the_map_at_each_round(joined, map_a, synth_submaps, pass2, cfg, prior, tmp_path):
    from gtsam_mamd.server.watch import watch

    cache = joined[4].copy()
    out = tmp_path / "B"
    rounds = watch([str(synth_submaps["synth_agent3"]), str(pass2[1])], str(out), prior, _short(cfg), poll_s=0,
                   cache=cache, join=Join(str(map_a[0]), map_fixed=True))
    assert len(rounds) == 1 and rounds[0].decoded == 0
    state, report, _ = open_map(str(out))
    assert report["map"]["join"]["parent"] == str(Path(map_a[0]).resolve())
    old = MapState.from_json((Path(map_a[0]) / MAP_STATE).read_bytes(), "A")
    assert all(np.array_equal(state.poses[k], T) for k, T in old.poses.items())
