"""Read and validate a submap (see :mod:`gtsam_mamd.submap.format`)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Union

import numpy as np

from gtsam_mamd.errors import SubmapError
from gtsam_mamd.submap.format import MANIFEST, Manifest, SubmapData, sha256
from gtsam_mamd.submap.store import Store, load_npz
from retrieval import AsmkIndex, IndexFileError, KeyframeIndex, load_index

_KEYFRAME_KEYS = ("kf_id", "frame_index", "timestamp", "T_wc", "X", "C", "N", "rgb")
_FRAME_KEYS = ("frame_index", "timestamp", "kf", "T_kf", "status")


def read_manifest(url: Union[str, Path]) -> Manifest:
    """The manifest of the submap at ``url``, checked for format and version.

    Raises:
        SubmapError: no manifest (absent, or an agent that never finished publishing), unreadable
            JSON, another format, or an unsupported version.
    """
    store = Store(url)
    if not store.exists():
        raise SubmapError(f"{store.url}: no such submap directory")
    if not store.exists(MANIFEST):
        raise SubmapError(f"{store.url}: no {MANIFEST}; the agent did not finish publishing this submap")
    return Manifest.from_json(store.read_bytes(MANIFEST), store.url_of(MANIFEST))


def _checked(store: Store, manifest: Manifest, rel: str) -> bytes:
    entry = manifest.files.get(rel)
    if entry is None:
        raise SubmapError(f"{store.url}: {rel} is not listed in {MANIFEST}")
    if not store.exists(rel):
        raise SubmapError(f"{store.url}: {rel} is missing")
    blob = store.read_bytes(rel)
    if len(blob) != entry.bytes or sha256(blob) != entry.sha256:
        raise SubmapError(f"{store.url}: {rel} is corrupted (checksum mismatch)")
    return blob


def verify_submap(url: Union[str, Path]) -> Manifest:
    """Check every file listed in the manifest against its checksum; returns the manifest."""
    store = Store(url)
    manifest = read_manifest(url)
    for rel in manifest.files:
        _checked(store, manifest, rel)
    return manifest


def read_submap(url: Union[str, Path], load_index: bool = False) -> SubmapData:
    """Load a submap, verifying the checksum of every payload file it reads.

    Args:
        url: submap folder (path or fsspec URL).
        load_index: also load the agent's saved retrieval index (the fallback's; an ASMK index needs its
            codebook, see ``retrieval.load_index``, and is refused here).

    Raises:
        SubmapError: naming the submap and the file that is missing, corrupted or malformed.
    """
    store = Store(url)
    manifest = read_manifest(url)
    payload = manifest.payload
    if not isinstance(payload, str):
        raise SubmapError(f"{store.url}/{MANIFEST}: no payload folder")
    try:
        kfs = load_npz(_checked(store, manifest, f"{payload}/keyframes.npz"))
        enc = load_npz(_checked(store, manifest, f"{payload}/encodings.npz"))
        frames = load_npz(_checked(store, manifest, f"{payload}/frames.npz"))
        edges = json.loads(_checked(store, manifest, f"{payload}/edges.json"))
    except SubmapError:
        raise
    except Exception as exc:  # a payload that passed its checksum but does not parse
        raise SubmapError(f"{store.url}: malformed payload ({exc})") from None
    for keys, arrays, name in ((_KEYFRAME_KEYS, kfs, "keyframes.npz"), (_FRAME_KEYS, frames, "frames.npz")):
        missing = [k for k in keys if k not in arrays]
        if missing:
            raise SubmapError(f"{store.url}: {name} lacks {', '.join(missing)}")
    K = len(kfs["kf_id"])
    encodings = _encodings(store, enc, K)
    retrieval, rows = _retrieval(store, enc, encodings, K)
    index = _load_index(store, manifest, payload) if load_index else None
    return SubmapData(manifest=manifest, **{k: kfs[k] for k in _KEYFRAME_KEYS}, encodings=encodings,
                      retrieval=retrieval, frames=frames, edges=edges, retrieval_index=index, retrieval_rows=rows)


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
        elif len(offsets) != K + 1 or int(offsets[-1]) != len(value):
            raise SubmapError(f"{store.url}: encodings.npz: offsets of '{name}' do not match {K} keyframes")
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


def _load_index(store: Store, manifest: Manifest, payload: str) -> KeyframeIndex | AsmkIndex:
    prefix = f"{payload}/retrieval/"
    rels = [rel for rel in manifest.files if rel.startswith(prefix)]
    if not rels:
        raise SubmapError(f"{store.url}: no retrieval index in the payload")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "retrieval"
        for rel in rels:
            out = root / rel[len(prefix):]
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(_checked(store, manifest, rel))
        try:
            return load_index(root)
        except IndexFileError as exc:
            raise SubmapError(f"{store.url}: retrieval index: {exc}") from None
