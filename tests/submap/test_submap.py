"""Submaps: round trip through the reader, checksums, atomic publishing and fsspec storage."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from gtsam_mamd.errors import SubmapError
from gtsam_mamd.submap.format import MANIFEST
from gtsam_mamd.submap.reader import read_manifest, read_submap, verify_submap
from gtsam_mamd.submap.writer import write_submap


def _assert_same(a, b):
    for key, value in a.keyframe_arrays().items():
        np.testing.assert_array_equal(value, b.keyframe_arrays()[key], err_msg=key)
    assert a.encodings.keys() == b.encodings.keys()
    for key in a.encodings:
        np.testing.assert_array_equal(a.encodings[key], b.encodings[key], err_msg=key)
    for ra, rb in zip(a.retrieval, b.retrieval, strict=True):
        np.testing.assert_allclose(ra, rb, atol=1e-3)
    for key in a.frames:
        np.testing.assert_array_equal(a.frames[key], b.frames[key], err_msg=key)
    assert a.edges == b.edges


@pytest.fixture(scope="module")
def submap(synth_submaps):
    return read_submap(synth_submaps["synth_agent1"], load_index=True)


def test_round_trip_keeps_every_array(submap, tmp_path):
    manifest = write_submap(tmp_path / "copy", submap)
    back = read_submap(tmp_path / "copy", load_index=True)
    _assert_same(submap, back)
    assert back.manifest.files == manifest.files
    assert back.retrieval_index is not None and len(back.retrieval_index) == submap.num_keyframes
    ts, poses = back.frame_poses()
    assert len(ts) == int((submap.frames["kf"] >= 0).sum()) and np.isfinite(poses).all()


def test_retrieval_stored_as_rows_of_an_encoding_array(submap, tmp_path):
    """MASt3R's retrieval tokens are encoder tokens: the submap keeps their rows, not a second copy."""
    T = max(len(r) for r in submap.retrieval)
    tokens = np.zeros((submap.num_keyframes, T + 3, submap.retrieval[0].shape[1]), np.float16)
    rows = []
    for k, r in enumerate(submap.retrieval):
        rows.append(np.arange(len(r), dtype=np.int32)[::-1] + 3)
        tokens[k, rows[-1]] = r
    dense = dataclasses.replace(submap, encodings={**submap.encodings, "tokens": tokens})
    compact = dataclasses.replace(dense, retrieval_rows=("tokens", rows))
    sizes = {}
    for name, data in (("dense", dense), ("compact", compact)):
        m = write_submap(tmp_path / name, data)
        sizes[name] = m.files[f"{m.payload}/encodings.npz"].bytes
        back = read_submap(tmp_path / name)
        for a, b in zip(submap.retrieval, back.retrieval, strict=True):
            np.testing.assert_array_equal(a.astype(np.float16), b)
    assert read_submap(tmp_path / "compact").retrieval_rows[0] == "tokens"
    assert sizes["compact"] < sizes["dense"]


def test_ragged_encodings_round_trip(submap, tmp_path):
    """Encodings whose shape differs per keyframe (the rgbd prior's keypoints) are stored with offsets."""
    ragged = [np.full((k + 1, 2), k, np.float32) for k in range(submap.num_keyframes)]
    data = dataclasses.replace(submap, encodings={**submap.encodings, "keypoints": ragged})
    write_submap(tmp_path / "r", data)
    back = read_submap(tmp_path / "r")
    assert len(back.encodings["keypoints"]) == submap.num_keyframes
    for a, b in zip(ragged, back.encodings["keypoints"], strict=True):
        np.testing.assert_array_equal(a, b)


def test_republishing_replaces_the_payload(submap, tmp_path):
    first = write_submap(tmp_path / "a", submap)
    second = write_submap(tmp_path / "a", submap)
    assert first.payload != second.payload
    folders = sorted(p.name for p in (tmp_path / "a").iterdir() if p.name.startswith("data-"))
    assert folders == [second.payload]
    verify_submap(tmp_path / "a")


def test_checksums_catch_a_corrupted_file(submap, tmp_path):
    manifest = write_submap(tmp_path / "bad", submap)
    target = tmp_path / "bad" / manifest.payload / "keyframes.npz"
    blob = bytearray(target.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    target.write_bytes(bytes(blob))
    with pytest.raises(SubmapError, match="keyframes.npz is corrupted"):
        read_submap(tmp_path / "bad")
    with pytest.raises(SubmapError, match="corrupted"):
        verify_submap(tmp_path / "bad")


@pytest.mark.parametrize("content, message", [(None, "did not finish publishing"), (b"{not json", "not valid JSON"),
                                              (json.dumps({"format": "gtsam-mamd-submap", "version": 99}).encode(),
                                               "format version 99")])
def test_bad_manifests_are_named(submap, tmp_path, content, message):
    write_submap(tmp_path / "m", submap)
    if content is None:
        (tmp_path / "m" / MANIFEST).unlink()
    else:
        (tmp_path / "m" / MANIFEST).write_bytes(content)
    with pytest.raises(SubmapError, match=message):
        read_submap(tmp_path / "m")


_KILL_BEFORE_MANIFEST = textwrap.dedent("""
    import os, signal, sys
    from gtsam_mamd.submap import store, writer
    from gtsam_mamd.submap.format import MANIFEST
    from gtsam_mamd.submap.reader import read_submap

    data = read_submap(sys.argv[1], load_index=True)
    write_bytes = store.Store.write_bytes

    def dying_write(self, rel, blob):
        if rel == MANIFEST:
            os.kill(os.getpid(), signal.SIGKILL)
        write_bytes(self, rel, blob)

    store.Store.write_bytes = dying_write
    writer.write_submap(sys.argv[2], data)
""")


def test_a_killed_agent_leaves_no_complete_looking_submap(synth_submaps, submap, tmp_path):
    fresh, republished = tmp_path / "fresh", tmp_path / "old"
    old_manifest = write_submap(republished, submap)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    for target in (fresh, republished):
        proc = subprocess.run([sys.executable, "-c", _KILL_BEFORE_MANIFEST, str(synth_submaps["synth_agent1"]),
                               str(target)], env=env, capture_output=True)
        assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    with pytest.raises(SubmapError, match="did not finish publishing"):
        read_manifest(fresh)
    # the earlier complete submap is untouched: same manifest, payload intact
    assert read_manifest(republished).payload == old_manifest.payload
    _assert_same(submap, read_submap(republished))


def test_submaps_live_in_object_storage(submap):
    import fsspec

    url = "memory://gtsam-mamd-tests/run/agent1"
    try:
        write_submap(url, submap)
        _assert_same(submap, read_submap(url))
        assert fsspec.filesystem("memory").exists("/gtsam-mamd-tests/run/agent1/manifest.json")
    finally:
        fsspec.filesystem("memory").rm("/gtsam-mamd-tests", recursive=True)
