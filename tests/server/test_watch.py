"""`fuse --watch`: submaps published in stages are fused as they arrive, reusing earlier work."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from gtsam_mamd.config import load_config
from gtsam_mamd.eval.ate import Trajectory, joint_ate
from gtsam_mamd.prior import make_prior
from gtsam_mamd.server.loops import PairCache
from gtsam_mamd.server.watch import submap_state, watch
from gtsam_mamd.submap.format import SubmapData
from gtsam_mamd.submap.reader import read_submap
from gtsam_mamd.submap.writer import write_submap
from tests.conftest import SYNTH_OVERRIDES
from tests.server.test_fuse import AGENTS, _gt, _scene_size


def truncated(data: SubmapData, n: int) -> SubmapData:
    """The submap an agent would have published after its first ``n`` keyframes."""
    if n >= data.num_keyframes:
        return data
    kept = set(data.kf_id[:n].tolist())
    stop = data.frame_index[n]
    f = data.frames
    rows = np.isin(f["kf"], list(kept) + [-1]) & (f["frame_index"] < stop)
    return dataclasses.replace(
        data, manifest=dataclasses.replace(data.manifest, complete=False,
                                           counts=dataclasses.replace(data.manifest.counts, keyframes=n)),
        **{k: v[:n] for k, v in data.keyframe_arrays().items()},
        encodings={k: v[:n] for k, v in data.encodings.items()}, retrieval=data.retrieval[:n],
        frames={k: v[rows] for k, v in f.items()}, edges=[e for e in data.edges if {e["i"], e["j"]} <= kept],
        retrieval_index=None, retrieval_rows=None)


def test_watch_fuses_stages_as_they_arrive(synth_root, synth_submaps, tmp_path):
    full = {a: read_submap(synth_submaps[a]) for a in AGENTS}
    urls = {a: str(tmp_path / "agents" / a) for a in AGENTS}
    # agents publish every 4 keyframes; the third agent starts late
    stages = [{AGENTS[0]: 4, AGENTS[1]: 4}, {a: 8 for a in AGENTS}, {a: 10 ** 6 for a in AGENTS}]

    def publish(stage: int) -> None:
        for a, n in stages[stage].items():
            write_submap(urls[a], truncated(full[a], n))

    publish(0)
    state = {"stage": 0}

    def next_stage(_seconds: float) -> None:
        if state["stage"] + 1 < len(stages):
            state["stage"] += 1
            publish(state["stage"])

    out = tmp_path / "fused"
    assert submap_state(urls[AGENTS[2]]) is None
    cache = PairCache()
    rounds = watch([urls[a] for a in AGENTS], str(out), make_prior("simulated", device="cpu"),
                   load_config(overrides=SYNTH_OVERRIDES), poll_s=0.0, timeout_s=1800, sleep=next_stage, cache=cache)
    assert len(rounds) == len(stages)
    assert rounds[0].changed == [urls[AGENTS[0]], urls[AGENTS[1]]]
    assert rounds[-1].keyframes == sum(d.num_keyframes for d in full.values())
    assert len(rounds[-1].complete) == len(AGENTS)
    # later rounds reuse the pairs decoded before: no pair is ever decoded twice
    assert all(r.cache_hits > 0 for r in rounds[1:])
    assert sum(r.decoded for r in rounds) == cache.decoded == len(cache)
    gts = {a: _gt(synth_root, a) for a in AGENTS}
    res = joint_ate({a: (g, Trajectory.read(out / "trajectories" / f"{a}.txt")) for a, g in gts.items()}, "sim3")
    assert res.stats.rmse <= 0.02 * _scene_size(gts.values())
    report = json.loads((out / "report.json").read_text())
    assert report["counts"]["keyframes"] == rounds[-1].keyframes


def test_watch_stops_at_the_timeout_when_an_agent_never_publishes(synth_submaps, tmp_path):
    missing = str(tmp_path / "never")
    rounds = watch([str(synth_submaps[AGENTS[0]]), missing], str(tmp_path / "fused"),
                   make_prior("simulated", device="cpu"), load_config(overrides=SYNTH_OVERRIDES),
                   poll_s=0.01, timeout_s=0.0)
    assert len(rounds) == 1 and rounds[0].keyframes == read_submap(synth_submaps[AGENTS[0]]).num_keyframes


@pytest.mark.parametrize("n", [1, 3])
def test_truncated_submaps_are_valid(synth_submaps, tmp_path, n):
    data = truncated(read_submap(synth_submaps[AGENTS[0]]), n)
    write_submap(tmp_path / "t", data)
    back = read_submap(tmp_path / "t")
    assert back.num_keyframes == n and not back.manifest.complete
    assert set(back.frames["kf"][back.frames["kf"] >= 0].tolist()) <= set(back.kf_id.tolist())


def test_watch_cli_says_when_nothing_was_published(tmp_path, capsys):
    from gtsam_mamd.cli import main

    rc = main(["fuse", "--watch", "--agents", str(tmp_path / "a1"), "--out", str(tmp_path / "fused"),
               "--prior", "simulated", "--timeout", "0"])
    assert rc == 1 and "no submap was published" in capsys.readouterr().err
    assert not (tmp_path / "fused").exists()
