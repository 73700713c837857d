"""The typed manifest: round trip, version check, older manifests, bad fields named."""

from __future__ import annotations

import json

import pytest

from gtsam_mamd.config import RETRIEVAL_METHOD, load_config
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.errors import SubmapError
from gtsam_mamd.submap.format import FORMAT_NAME, AgentInfo, FileEntry, Manifest, PriorInfo, RunCounts, SequenceInfo


def _manifest(**kw) -> Manifest:
    return Manifest(agent=AgentInfo(2, "a2"), sequence=SequenceInfo("s", "tum", "/data/s", True, 30),
                    prior=PriorInfo("rgbd", metric=True), use_calib=True, fix_scale=True,
                    camera=Camera(64, 48, 50.0, 50.0, 31.5, 23.5), config=load_config(calib=True),
                    counts=RunCounts(frames=30, keyframes=4), timings={"prior": 1.5}, payload="data-1",
                    files={"data-1/keyframes.npz": FileEntry("ab" * 32, 123)}, **kw)


def test_round_trip_through_json():
    m = _manifest(messages=["frame 3: tracking lost"])
    back = Manifest.from_json(m.to_json())
    assert back == m
    doc = json.loads(m.to_json())
    assert doc["format"] == FORMAT_NAME and doc["camera"]["width"] == 64 and doc["config"]["use_calib"] is True


@pytest.mark.parametrize("doc, message", [({"format": FORMAT_NAME, "version": 99}, "format version 99"),
                                          ({"format": "other", "version": 1}, "not a gtsam-mamd-submap manifest"),
                                          ([1, 2], "not a gtsam-mamd-submap manifest"),
                                          ({"format": FORMAT_NAME, "version": 1, "agent": 3}, "agent: expected an object"),
                                          ({"format": FORMAT_NAME, "version": 1, "config": {"trackng": {}}},
                                           "unknown key 'trackng'")])
def test_bad_manifests_are_named(doc, message):
    with pytest.raises(SubmapError, match=message):
        Manifest.from_dict(doc, where="s3://b/a1/manifest.json")
    with pytest.raises(SubmapError, match="not valid JSON"):
        Manifest.from_json(b"{", where="m.json")


def test_older_manifests_take_defaults_and_unknown_fields_are_ignored():
    old = {"format": FORMAT_NAME, "version": 1, "agent": {"id": 1, "name": "x", "colour": "red"},
           "prior": {"name": "rgbd", "metric": True}, "config": {"fix_scale": None}, "later_field": 1}
    m = Manifest.from_dict(old)
    assert m.agent == AgentInfo(1, "x") and m.retrieval_method == RETRIEVAL_METHOD
    assert m.fix_scale, "without a recorded fix_scale: config null -> the prior is metric"
    old["config"]["fix_scale"] = False
    assert not Manifest.from_dict(old).fix_scale
    old["config"]["dataset"] = {"img_size": 256, "img_downsample": 1}  # a key later versions retired
    assert Manifest.from_dict(old).config.dataset.img_size == 256
