"""Submaps record their retrieval method; the server refuses submaps of another method, by name."""

from __future__ import annotations

import json
import shutil

from gtsam_mamd.config import load_config
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.prior import make_prior
from gtsam_mamd.server.buffer import load_buffer
from tests.conftest import SYNTH_OVERRIDES


def test_a_submap_of_another_retrieval_method_is_refused_by_name(synth_submaps, tmp_path):
    first = synth_submaps["synth_agent1"]
    manifest = json.loads((first / "manifest.json").read_text())
    assert manifest["retrieval_method"] == "trainingfree-fallback"
    other = tmp_path / "asmk_agent"
    shutil.copytree(synth_submaps["synth_agent2"], other)
    doc = json.loads((other / "manifest.json").read_text())
    doc["retrieval_method"] = "asmk"
    (other / "manifest.json").write_text(json.dumps(doc))
    prior = make_prior("simulated", device="cpu")
    model = ResidualModel.resolve(load_config(overrides=SYNTH_OVERRIDES), prior)
    buf = load_buffer([first, other, synth_submaps["synth_agent3"]], prior, model, "trainingfree-fallback")
    assert [a.name for a in buf.agents] == ["synth_agent1", "synth_agent3"]
    (skipped,) = buf.skipped
    assert skipped.url == str(other)
    assert f"{other}: retrieval method is 'asmk' in this submap but 'trainingfree-fallback'" in skipped.reason
