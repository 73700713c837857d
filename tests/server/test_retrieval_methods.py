"""Submaps record their retrieval method; the server refuses to mix methods across agents."""

from __future__ import annotations

import json
import shutil

from gtsam_mamd.prior import make_prior
from gtsam_mamd.server.buffer import load_buffer


def test_a_submap_of_another_retrieval_method_is_refused_by_name(synth_submaps, tmp_path):
    first = synth_submaps["synth_agent1"]
    manifest = json.loads((first / "manifest.json").read_text())
    assert manifest["retrieval"]["method"] == "trainingfree-fallback"
    other = tmp_path / "asmk_agent"
    shutil.copytree(synth_submaps["synth_agent2"], other)
    doc = json.loads((other / "manifest.json").read_text())
    doc["retrieval"] = {"method": "asmk", "min_score": 5e-3}
    (other / "manifest.json").write_text(json.dumps(doc))
    buf = load_buffer([first, other, synth_submaps["synth_agent3"]], make_prior("simulated", device="cpu"))
    assert [a.name for a in buf.agents] == ["synth_agent1", "synth_agent3"]
    assert buf.retrieval_method == "trainingfree-fallback"
    (skipped,) = buf.skipped
    assert skipped.url == str(other)
    assert f"{other}: retrieval method asmk, but {first} uses trainingfree-fallback" in skipped.reason
