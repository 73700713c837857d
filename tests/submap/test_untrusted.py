"""Untrusted submaps: the reader refuses unsafe names, oversize or malformed payloads and bad poses,
each with an error naming the submap, while the server's buffer still loads the good ones."""

from __future__ import annotations

import io
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gtsam_mamd.errors import SubmapError
from gtsam_mamd.prior import make_prior
from gtsam_mamd.prior.retrieval_method import choose
from gtsam_mamd.server.buffer import load_buffer
from gtsam_mamd.config import load_config
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.submap.format import MANIFEST, STATUS_CODES, AgentInfo, Manifest, PriorInfo, RunCounts, SubmapData, sha256
from gtsam_mamd.submap.limits import ReaderLimits
from gtsam_mamd.submap.reader import read_submap, verify_submap
from gtsam_mamd.submap.store import npz_bytes
from gtsam_mamd.submap.writer import write_submap

K, H, W = 3, 8, 10


def _data(name: str) -> SubmapData:
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (K, 1, 1))
    T[:, 0, 3] = np.arange(K) * 0.1
    camera = Camera(W, H, 10.0, 10.0, W / 2, H / 2)
    return SubmapData(
        manifest=Manifest(agent=AgentInfo(0, name), prior=PriorInfo("simulated"), camera=camera,
                          counts=RunCounts(frames=K, keyframes=K)),
        kf_id=np.arange(K), frame_index=np.arange(K), timestamp=np.arange(K) * 0.1, T_wc=T,
        X=rng.normal(size=(K, H, W, 3)).astype(np.float16), C=np.ones((K, H, W), np.float16),
        N=np.ones(K, np.int32), rgb=np.zeros((K, H, W, 3), np.uint8),
        encodings={"depth": np.ones((K, H, W), np.float32), "T_wc_gt": T.copy(), "uid": np.arange(K)},
        retrieval=[rng.normal(size=(2, 8)).astype(np.float32) for _ in range(K)],
        frames={"frame_index": np.arange(K), "timestamp": np.arange(K) * 0.1, "kf": np.arange(K),
                "T_kf": np.tile(np.eye(4), (K, 1, 1)), "status": np.full(K, STATUS_CODES["keyframe"], np.int8)},
        edges=[{"i": k - 1, "j": k, "kind": "sequential"} for k in range(1, K)])


def _publish(root: Path, name: str) -> Path:
    write_submap(root / name, _data(name))
    return root / name


def _manifest(sub: Path) -> dict:
    return json.loads((sub / MANIFEST).read_text())


def _tamper(sub: Path, rel: str, blob: bytes, listed: int | None = None) -> None:
    """Replace a payload file and, as an attacker controlling the folder would, its checksum."""
    m = _manifest(sub)
    (sub / rel).write_bytes(blob)
    m["files"][rel] = {"sha256": sha256(blob), "bytes": len(blob) if listed is None else listed}
    (sub / MANIFEST).write_text(json.dumps(m))


def _payload(sub: Path, name: str) -> str:
    return f"{_manifest(sub)['payload']}/{name}"


def _replace_array(sub: Path, file: str, key: str, value: np.ndarray) -> None:
    data = read_submap(sub)
    arrays = data.keyframe_arrays() if file == "keyframes.npz" else dict(data.frames)
    arrays[key] = value
    _tamper(sub, _payload(sub, file), npz_bytes(arrays))


def _refused(sub: Path, *needles: str, limits: ReaderLimits | None = None) -> str:
    with pytest.raises(SubmapError) as exc:
        read_submap(sub, limits=limits)
    msg = str(exc.value)
    assert str(sub) in msg and all(n in msg for n in needles), msg
    return msg


def test_payload_of_another_agent_by_path_traversal_is_refused(tmp_path):
    victim = _publish(tmp_path, "victim")
    thief = _publish(tmp_path, "thief")
    m, mv = _manifest(thief), _manifest(victim)
    m["payload"] = f"../victim/{mv['payload']}"
    m["files"] = {f"../victim/{rel}": entry for rel, entry in mv["files"].items()}
    (thief / MANIFEST).write_text(json.dumps(m))
    _refused(thief, "refused file name", "'../victim/")
    with pytest.raises(SubmapError, match="refused file name"):
        verify_submap(thief)


@pytest.mark.parametrize("rel", ["../../dev/zero", "/etc/passwd", "file:///etc/passwd", "s3://bucket/x",
                                 "data-x/./keyframes.npz", "data-x\\..\\y", "C:/x"])
def test_unsafe_file_names_are_refused_before_reading(tmp_path, rel):
    sub = _publish(tmp_path, "a")
    m = _manifest(sub)
    m["files"][rel] = {"sha256": "0" * 64, "bytes": 10}
    (sub / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(SubmapError, match="refused file name") as exc:
        verify_submap(sub)
    assert str(sub) in str(exc.value)


def test_decompression_bomb_is_refused_before_decompressing(tmp_path):
    sub = _publish(tmp_path, "bomb")
    data = read_submap(sub)
    bomb = np.zeros(64 * 2 ** 20, np.uint8)  # 64 MB of zeros: a 64 kB compressed member
    enc = {f"enc_{k}": v for k, v in data.encodings.items()}
    blob = npz_bytes({**enc, "retrieval": np.concatenate(data.retrieval).astype(np.float16),
                      "retrieval_offsets": np.arange(K + 1) * 2, "enc_bomb": bomb})
    assert len(blob) < 2 ** 20
    _tamper(sub, _payload(sub, "encodings.npz"), blob)
    _refused(sub, "encodings.npz", "decompress to", "over the limit", limits=ReaderLimits(max_payload_bytes=2 ** 24))


def test_header_claiming_a_trillion_elements_is_refused(tmp_path):
    sub = _publish(tmp_path, "huge")
    data = read_submap(sub)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f2", "fortran_order": False,
                                                  "shape": (10 ** 12, H, W, 3)})
    arrays = {k: v for k, v in data.keyframe_arrays().items() if k != "X"}
    zbuf = io.BytesIO()
    with zipfile.ZipFile(zbuf, "w", zipfile.ZIP_DEFLATED) as z:
        for key, value in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, value)
            z.writestr(f"{key}.npy", member.getvalue())
        z.writestr("X.npy", header.getvalue() + b"\0" * 64)
    _tamper(sub, _payload(sub, "keyframes.npz"), zbuf.getvalue())
    _refused(sub, "keyframes.npz", "'X'", "header claims shape")


@pytest.mark.parametrize("key, value, needle", [
    ("X", np.zeros((K, H + 1, W, 3), np.float16), "expected float16[3, 8, 10, 3]"),
    ("X", np.zeros((K, H, W, 3), np.float64), "expected float16[3, 8, 10, 3]"),
    ("T_wc", np.zeros((K, 4, 4), np.float32), "expected float64[3, 4, 4]"),
    ("kf_id", np.arange(K + 1), "the manifest counts 3"),
    ("X", np.zeros((K, H, W, 3), object), "unsupported dtype"),
])
def test_arrays_of_wrong_shape_or_dtype_are_refused(tmp_path, key, value, needle):
    sub = _publish(tmp_path, "shape")
    data = read_submap(sub)
    arrays = data.keyframe_arrays()
    arrays[key] = value
    if value.dtype == object:  # numpy will not write it without pickle: forge the member by hand
        member = io.BytesIO()
        np.lib.format.write_array_header_1_0(member, {"descr": "|O", "fortran_order": False, "shape": value.shape})
        blob = npz_bytes({k: v for k, v in arrays.items() if k != key})
        zbuf = io.BytesIO(blob)
        with zipfile.ZipFile(zbuf, "a") as z:
            z.writestr(f"{key}.npy", member.getvalue())
        _tamper(sub, _payload(sub, "keyframes.npz"), zbuf.getvalue())
    else:
        _tamper(sub, _payload(sub, "keyframes.npz"), npz_bytes(arrays))
    _refused(sub, "keyframes.npz", needle)


@pytest.mark.parametrize("file, key", [("keyframes.npz", "T_wc"), ("frames.npz", "T_kf")])
def test_nan_poses_are_refused(tmp_path, file, key):
    sub = _publish(tmp_path, "nan")
    T = np.tile(np.eye(4), (K, 1, 1))
    T[1, 2, 3] = np.nan
    _replace_array(sub, file, key, T)
    _refused(sub, f"{key}: pose 1 is not finite")


def test_manifest_naming_missing_files_is_refused(tmp_path):
    sub = _publish(tmp_path, "missing")
    (sub / _payload(sub, "frames.npz")).unlink()
    _refused(sub, "frames.npz is missing")


def test_truncated_payload_is_refused(tmp_path):
    sub = _publish(tmp_path, "truncated")
    rel = _payload(sub, "keyframes.npz")
    blob = (sub / rel).read_bytes()
    (sub / rel).write_bytes(blob[: len(blob) // 2])
    _refused(sub, "keyframes.npz is truncated")
    _tamper(sub, rel, blob[: len(blob) // 2])  # with a matching checksum: the zip itself is cut
    _refused(sub, "keyframes.npz")


def test_limits_on_keyframes_and_payload_bytes(tmp_path):
    sub = _publish(tmp_path, "limits")
    _refused(sub, "3 keyframes, over the limit of 2", limits=ReaderLimits(max_keyframes=2))
    _refused(sub, "over the limit of 1000", limits=ReaderLimits(max_payload_bytes=1000))
    read_submap(sub, limits=ReaderLimits(max_keyframes=3))


def test_the_buffer_skips_each_bad_submap_and_loads_the_others(tmp_path):
    good = [_publish(tmp_path, "good1"), _publish(tmp_path, "good2")]
    bad = {}
    bad["traversal"] = _publish(tmp_path, "traversal")
    m = _manifest(bad["traversal"])
    m["payload"] = f"../good1/{_manifest(good[0])['payload']}"
    (bad["traversal"] / MANIFEST).write_text(json.dumps(m))
    bad["nan"] = _publish(tmp_path, "nan")
    T = np.tile(np.eye(4), (K, 1, 1))
    T[0, 0, 0] = np.inf
    _replace_array(bad["nan"], "keyframes.npz", "T_wc", T)
    bad["shape"] = _publish(tmp_path, "shape")
    _replace_array(bad["shape"], "keyframes.npz", "C", np.ones((K, H, W + 2), np.float16))
    bad["truncated"] = shutil.copytree(good[1], tmp_path / "truncated")
    rel = _payload(bad["truncated"], "encodings.npz")
    (bad["truncated"] / rel).write_bytes((bad["truncated"] / rel).read_bytes()[:100])
    prior, cfg = make_prior("simulated", device="cpu"), load_config()
    buf = load_buffer([good[0], *bad.values(), good[1]], prior, ResidualModel.resolve(cfg, prior),
                      choose(prior, cfg.retrieval.method, encodes=False).method)
    assert [a.url for a in buf.agents] == [str(good[0]), str(good[1])]
    assert len(buf) == 2 * K
    reasons = {s.url: s.reason for s in buf.skipped}
    assert set(reasons) == {str(p) for p in bad.values()}
    for kind, needle in (("traversal", "refused file name"), ("nan", "not finite"), ("shape", "'C'"),
                         ("truncated", "truncated")):
        assert str(bad[kind]) in reasons[str(bad[kind])] and needle in reasons[str(bad[kind])], reasons
