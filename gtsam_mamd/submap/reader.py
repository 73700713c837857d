"""Read and validate a submap (see :mod:`gtsam_mamd.submap.format`).

Submaps are untrusted input: file names, sizes, array headers and poses are checked before use
(:mod:`gtsam_mamd.submap.limits`), and every problem is a :class:`SubmapError` naming the submap.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from pathlib import Path
from typing import Optional, Union

import numpy as np

from gtsam_mamd.errors import SubmapError
from gtsam_mamd.submap.format import MANIFEST, Manifest, SubmapData, sha256
from gtsam_mamd.submap.limits import (ReaderLimits, check_members, check_name, frame_shapes, keyframe_shapes,
                                      load_npz_checked, open_npz, read_member)
from gtsam_mamd.submap.rows import PayloadFile, PayloadRows
from gtsam_mamd.submap.store import Store
from retrieval import AsmkIndex, IndexFileError, KeyframeIndex, load_index

#: Members read per keyframe, on demand, when a submap is read with ``lazy``: the dense ones.
_LAZY_KEYFRAME_KEYS = ("X", "C", "rgb")
#: Bytes per read while a payload file's checksum is streamed.
_CHUNK = 1 << 20
_KEYFRAME_KEYS = ("kf_id", "frame_index", "timestamp", "T_wc", "X", "C", "N", "rgb")
_FRAME_KEYS = ("frame_index", "timestamp", "kf", "T_kf", "status")


def read_manifest(url: Union[str, Path]) -> Manifest:
    """The manifest of the submap at ``url``, checked for format, version and safe file names.

    Raises:
        SubmapError: no manifest (absent, or an agent that never finished publishing), unreadable
            JSON, another format, an unsupported version, or a file name that leaves the submap.
    """
    store = Store(url)
    if not store.exists():
        raise SubmapError(f"{store.url}: no such submap directory")
    if not store.exists(MANIFEST):
        raise SubmapError(f"{store.url}: no {MANIFEST}; the agent did not finish publishing this submap")
    manifest = Manifest.from_json(store.read_bytes(MANIFEST), store.url_of(MANIFEST))
    for rel in manifest.files:
        check_name(store.url, rel)
    if manifest.payload is not None:
        check_name(store.url, manifest.payload)
    return manifest


def _listed(store: Store, manifest: Manifest, rel: str, limits: ReaderLimits) -> int:
    """The listed byte size of payload file ``rel``, checked against the limits and the store."""
    entry = manifest.files.get(rel)
    if entry is None:
        raise SubmapError(f"{store.url}: {rel} is not listed in {MANIFEST}")
    size = entry.bytes
    if not isinstance(size, int) or size < 0:
        raise SubmapError(f"{store.url}: {MANIFEST} gives no byte size for {rel}")
    if size > limits.max_payload_bytes:
        raise SubmapError(f"{store.url}: {rel} is listed at {size} bytes, over the limit of "
                          f"{limits.max_payload_bytes} (server.max_payload_bytes)")
    if not store.exists(rel):
        raise SubmapError(f"{store.url}: {rel} is missing")
    return size


def _check_sum(store: Store, manifest: Manifest, rel: str, got: int, size: int, digest: str) -> None:
    if got < size:
        raise SubmapError(f"{store.url}: {rel} is truncated ({got} of {size} bytes)")
    if got != size or digest != manifest.files[rel].sha256:
        raise SubmapError(f"{store.url}: {rel} is corrupted (checksum mismatch)")


def _checked(store: Store, manifest: Manifest, rel: str, limits: ReaderLimits) -> bytes:
    size = _listed(store, manifest, rel, limits)
    blob = store.read_bytes(rel, max_bytes=size)
    _check_sum(store, manifest, rel, len(blob), size, sha256(blob))
    return blob


def _checked_file(store: Store, manifest: Manifest, rel: str, limits: ReaderLimits) -> PayloadFile:
    """Payload file ``rel`` opened for per-keyframe reads, its checksum verified by streaming it once."""
    size = _listed(store, manifest, rel, limits)
    source = PayloadFile(store, rel)
    f = source.handle()
    try:
        h, got = hashlib.sha256(), 0
        while got <= size:
            chunk = f.read(min(_CHUNK, size + 1 - got))
            if not chunk:
                break
            h.update(chunk)
            got += len(chunk)
    finally:
        source.release(f)
    _check_sum(store, manifest, rel, got, size, h.hexdigest())
    return source


def verify_submap(url: Union[str, Path], limits: Optional[ReaderLimits] = None) -> Manifest:
    """Check every file listed in the manifest against its checksum; returns the manifest."""
    store = Store(url)
    manifest = read_manifest(url)
    for rel in manifest.files:
        _checked(store, manifest, rel, limits or ReaderLimits())
    return manifest


def read_submap(url: Union[str, Path], load_index: bool = False, limits: Optional[ReaderLimits] = None,
                lazy: bool = False) -> SubmapData:
    """Load a submap, verifying the checksum of every payload file it reads.

    Args:
        url: submap folder (path or fsspec URL).
        lazy: leave the dense per-keyframe arrays (``X``, ``C``, ``rgb`` and every encoding) in the
            store: they are :class:`~gtsam_mamd.submap.rows.PayloadRows`, read one keyframe at a time
            on access (the files' checksums are still verified here, by streaming them once).
        load_index: also load the agent's saved retrieval index (the fallback's; an ASMK index needs its
            codebook, see ``retrieval.load_index``, and is refused here).
        limits: keyframes per submap and bytes per payload file (default :class:`ReaderLimits`).

    Raises:
        SubmapError: naming the submap and the file that is missing, corrupted or malformed, an
            unsafe file name, a size over the limits, an array of the wrong shape or dtype, or a
            pose that is not a finite Sim(3).
    """
    limits = limits or ReaderLimits()
    store = Store(url)
    manifest = read_manifest(url)
    if manifest.localization:
        raise SubmapError(f"{store.url}: a localisation run (agent --localize-only in the map "
                          f"{manifest.map.url}): it holds no keyframes to fuse")
    payload = manifest.payload
    if not isinstance(payload, str):
        raise SubmapError(f"{store.url}/{MANIFEST}: no payload folder")
    camera = manifest.camera
    H, W = (int(camera.height), int(camera.width)) if camera is not None else (None, None)

    def keyframe_expectations(headers: dict) -> dict:
        K = headers["kf_id"][0][0] if "kf_id" in headers and len(headers["kf_id"][0]) == 1 else -1
        if K > limits.max_keyframes:
            raise SubmapError(f"{store.url}: {K} keyframes, over the limit of {limits.max_keyframes} "
                              "(server.max_submap_keyframes)")
        listed = manifest.counts.keyframes  # 0: not counted (manifests written by tools, not agents)
        if listed and K != listed:
            raise SubmapError(f"{store.url}: keyframes.npz holds {K} keyframes, the manifest counts {listed}")
        want = keyframe_shapes(K, H if H is not None else -1, W if W is not None else -1)
        if H is None:  # no camera: the image size is checked later, as unusable
            want = {k: v for k, v in want.items() if len(v[0]) <= 3 and k != "C"}
        return want

    def frame_expectations(headers: dict) -> dict:
        F = headers["frame_index"][0][0] if "frame_index" in headers and len(headers["frame_index"][0]) == 1 else -1
        return frame_shapes(F)

    def npz(name: str, expected=lambda h: {}) -> dict:
        rel = f"{payload}/{name}"
        return load_npz_checked(_checked(store, manifest, rel, limits), f"{store.url}: {name}", limits, expected)

    def npz_rows(name: str, dense, expected=lambda h: {}) -> dict:
        source = _checked_file(store, manifest, f"{payload}/{name}", limits)
        where = f"{store.url}: {name}"
        f = source.handle()
        try:
            with open_npz(f, where) as z:
                out: dict = {}
                for key, (shape, dtype, info, header, fortran) in check_members(z, where, limits, expected).items():
                    if dense(key) and not fortran and len(shape) >= 1:
                        out[key] = PayloadRows(source, info, header, shape, dtype)
                    else:
                        out[key] = read_member(z, info, key, where)
                return out
        finally:
            source.release(f)

    if lazy:
        kfs = npz_rows("keyframes.npz", lambda k: k in _LAZY_KEYFRAME_KEYS, keyframe_expectations)
        enc = npz_rows("encodings.npz", lambda k: k.startswith("enc_"))
    else:
        kfs = npz("keyframes.npz", keyframe_expectations)
        enc = npz("encodings.npz")
    frames = npz("frames.npz", frame_expectations)
    try:
        edges = json.loads(_checked(store, manifest, f"{payload}/edges.json", limits))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:  # a payload that passed its checksum but does not parse
        raise SubmapError(f"{store.url}: malformed payload edges.json ({exc})") from None
    for keys, arrays, name in ((_KEYFRAME_KEYS, kfs, "keyframes.npz"), (_FRAME_KEYS, frames, "frames.npz")):
        missing = [k for k in keys if k not in arrays]
        if missing:
            raise SubmapError(f"{store.url}: {name} lacks {', '.join(missing)}")
    _check_edges(store, edges)
    _check_poses(store, kfs["T_wc"], "keyframes.npz: T_wc")
    _check_poses(store, frames["T_kf"], "frames.npz: T_kf")
    K = len(kfs["kf_id"])
    encodings = _encodings(store, enc, K)
    retrieval, rows = _retrieval(store, enc, encodings, K)
    index = _load_index(store, manifest, payload, limits) if load_index else None
    return SubmapData(manifest=manifest, **{k: kfs[k] for k in _KEYFRAME_KEYS}, encodings=encodings,
                      retrieval=retrieval, frames=frames, edges=edges, retrieval_index=index, retrieval_rows=rows)


def _check_poses(store: Store, T: np.ndarray, what: str) -> None:
    """Every (4, 4) pose finite, with bottom row (0, 0, 0, 1) and a positive-scale rotation block."""
    T = np.asarray(T, dtype=np.float64)
    if not np.isfinite(T).all():
        bad = int(np.flatnonzero(~np.isfinite(T).reshape(len(T), -1).all(1))[0])
        raise SubmapError(f"{store.url}: {what}: pose {bad} is not finite (NaN or inf)")
    if len(T) and (not np.allclose(T[:, 3], [0, 0, 0, 1]) or not (np.linalg.det(T[:, :3, :3]) > 0).all()):
        raise SubmapError(f"{store.url}: {what}: not Sim(3) poses (bottom row or rotation block)")


def _check_edges(store: Store, edges: object) -> None:
    if not isinstance(edges, list) or not all(
            isinstance(e, dict) and isinstance(e.get("i"), int) and isinstance(e.get("j"), int) for e in edges):
        raise SubmapError(f"{store.url}: edges.json is not a list of edges with integer 'i' and 'j'")


def _encodings(store: Store, enc: dict, K: int) -> dict:
    """Per-keyframe encoding arrays: stacked (K, ...) or split back from ragged storage."""
    out = {}
    for key, value in enc.items():
        if not key.startswith("enc_"):
            continue
        name = key[len("enc_"):]
        offsets = enc.get(f"encoff_{name}")
        if offsets is None:
            out[name] = value
        elif (len(offsets) != K + 1 or int(offsets[-1]) != len(value) or int(offsets[0]) != 0
              or (np.diff(offsets) < 0).any()):
            raise SubmapError(f"{store.url}: encodings.npz: offsets of '{name}' do not match {K} keyframes")
        elif isinstance(value, PayloadRows):
            out[name] = PayloadRows(value.source, value.info, value.header, value.shape, value.dtype, offsets)
        else:
            out[name] = [value[offsets[k]:offsets[k + 1]] for k in range(K)]
    return out


def _retrieval(store: Store, enc: dict, encodings: dict, K: int):
    """Per-keyframe retrieval descriptors, stored directly or as rows of an encoding array."""
    offsets = enc.get("retrieval_offsets")
    if offsets is None or len(offsets) != K + 1:
        raise SubmapError(f"{store.url}: encodings.npz has no retrieval descriptors for {K} keyframes")
    if "retrieval_rows" in enc:
        source = str(enc.get("retrieval_source", ""))
        flat_rows = enc["retrieval_rows"]
        if source not in encodings or int(offsets[-1]) != len(flat_rows):
            raise SubmapError(f"{store.url}: encodings.npz: retrieval rows of unknown array '{source}'")
        rows = [flat_rows[offsets[k]:offsets[k + 1]] for k in range(K)]
        try:
            return [encodings[source][k][r].astype(np.float32) for k, r in enumerate(rows)], (source, rows)
        except IndexError:
            raise SubmapError(f"{store.url}: encodings.npz: retrieval rows out of range of '{source}'") from None
    if "retrieval" not in enc or int(offsets[-1]) != len(enc["retrieval"]):
        raise SubmapError(f"{store.url}: encodings.npz has no retrieval descriptors for {K} keyframes")
    flat = enc["retrieval"]
    return [flat[offsets[k]:offsets[k + 1]].astype(np.float32) for k in range(K)], None


def _load_index(store: Store, manifest: Manifest, payload: str, limits: ReaderLimits) -> KeyframeIndex | AsmkIndex:
    prefix = f"{payload}/retrieval/"
    rels = [rel for rel in manifest.files if rel.startswith(prefix)]
    if not rels:
        raise SubmapError(f"{store.url}: no retrieval index in the payload")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "retrieval"
        for rel in rels:
            out = root / rel[len(prefix):]
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(_checked(store, manifest, rel, limits))
        try:
            return load_index(root)
        except IndexFileError as exc:
            raise SubmapError(f"{store.url}: retrieval index: {exc}") from None
