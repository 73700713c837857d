"""The server within a memory budget (server.memory_budget, server/payload_cache.py).

Two small agents made straight from the synthetic scene's ground truth (bench/fuse.py's
``make_submap``: every second frame a keyframe with the simulated prior's pointmap), fused once
unbounded and once with a budget of a few keyframes: the budget is never exceeded, the fused poses
and every output file are the same, and a keyframe that fits the cache is decoded once.
"""

from __future__ import annotations

import dataclasses
import io
import zipfile

import numpy as np
import pytest

from bench.fuse import make_submap
from gtsam_mamd.config import load_config
from gtsam_mamd.data.synth import generate_scene
from gtsam_mamd.errors import ConfigError, PayloadGoneError
from gtsam_mamd.prior import make_prior
from gtsam_mamd.server import PairCache, fuse
from gtsam_mamd.server import watch as watch_module
from gtsam_mamd.server.payload_cache import MB, PayloadCache, budget_bytes, keyframe_nbytes
from gtsam_mamd.submap.format import FileEntry, sha256
from gtsam_mamd.submap.reader import read_manifest, read_submap
from gtsam_mamd.submap.rows import PayloadRows
from gtsam_mamd.submap.store import Store
from gtsam_mamd.submap.writer import write_submap

OVERRIDES = ("dataset.img_size=64", "local_opt.pixel_stride=2", "server.k_intra=1", "server.k_inter=2",
             "server.robust_iters=1", "server.max_iters=5")


@pytest.fixture(scope="module")
def cfg():
    return load_config(overrides=OVERRIDES)


@pytest.fixture(scope="module")
def prior():
    return make_prior("simulated", device="cpu")


@pytest.fixture(scope="module")
def submaps(tmp_path_factory, cfg, prior) -> list[str]:
    root = tmp_path_factory.mktemp("budget")
    scene = generate_scene(root / "scene", scene="budget", agents=2, frames=16, size=(64, 48), seed=0)
    rng = np.random.default_rng(0)
    urls = []
    for a in range(2):
        url = str(root / "submaps" / f"agent{a + 1}")
        write_submap(url, make_submap(scene / f"budget_part{a + 1}", f"agent{a + 1}", a, prior, cfg, rng))
        urls.append(url)
    return urls


@pytest.fixture(scope="module")
def unbounded(submaps, cfg, prior, tmp_path_factory):
    return fuse(submaps, tmp_path_factory.mktemp("unbounded"), prior, cfg, cache=PairCache())


def _with_budget(cfg, mb):
    return dataclasses.replace(cfg, server=dataclasses.replace(cfg.server, memory_budget=mb))


def test_lazy_rows_equal_the_eager_arrays(submaps):
    eager, lazy = read_submap(submaps[0]), read_submap(submaps[0], lazy=True)
    assert isinstance(lazy.X, PayloadRows) and isinstance(lazy.encodings["depth"], PayloadRows)
    for key in ("X", "C", "rgb"):
        for r in range(eager.num_keyframes):
            assert np.array_equal(getattr(eager, key)[r], getattr(lazy, key)[r])
    for name, rows in eager.encodings.items():
        assert all(np.array_equal(rows[r], lazy.encodings[name][r]) for r in range(eager.num_keyframes))
    assert all(np.array_equal(a, b) for a, b in zip(eager.retrieval, lazy.retrieval))


def test_compressed_payload_of_older_submaps_reads_by_row(submaps, tmp_path):
    """Submaps written before the payload was stored uncompressed still read, row by row."""
    store = Store(submaps[0])
    manifest = read_manifest(submaps[0])
    rel = f"{manifest.payload}/keyframes.npz"
    with np.load(io.BytesIO(store.read_bytes(rel))) as z:
        arrays = {k: z[k] for k in z.files}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    blob = buf.getvalue()
    copy = Store(tmp_path / "old")
    for name in manifest.files:
        copy.write_bytes(name, blob if name == rel else store.read_bytes(name))
    files = dict(manifest.files, **{rel: FileEntry(sha256(blob), len(blob))})
    copy.write_bytes("manifest.json", dataclasses.replace(manifest, files=files).to_json())
    lazy = read_submap(tmp_path / "old", lazy=True)
    assert lazy.X.info.compress_type == zipfile.ZIP_DEFLATED
    assert all(np.array_equal(lazy.X[r], arrays["X"][r]) for r in (0, len(arrays["X"]) - 1, 1))


def test_unbounded_fusion_decodes_every_keyframe_once(unbounded):
    stats = unbounded.report["payload_cache"]
    assert stats["budget_bytes"] is None and stats["evicted"] == 0
    assert stats["decoded"] == len(unbounded.poses) and stats["max_decodes"] == 1
    assert stats["hits"] > 0


def test_budget_that_holds_everything_decodes_each_keyframe_once(submaps, cfg, prior, unbounded, tmp_path):
    need = unbounded.report["payload_cache"]["peak_bytes"]
    res = fuse(submaps, tmp_path, prior, _with_budget(cfg, need / MB), cache=PairCache())
    stats = res.report["payload_cache"]
    assert stats["evicted"] == 0 and stats["max_decodes"] == 1 and stats["peak_bytes"] <= stats["budget_bytes"]


def test_small_budget_is_never_exceeded_and_fuses_the_same(submaps, cfg, prior, unbounded, tmp_path):
    per_keyframe = unbounded.report["payload_cache"]["peak_bytes"] / len(unbounded.poses)
    budget_mb = 3.5 * per_keyframe / MB  # three keyframes: a pair and one more
    res = fuse(submaps, tmp_path, prior, _with_budget(cfg, budget_mb), cache=PairCache())
    stats = res.report["payload_cache"]
    assert stats["budget_bytes"] == budget_bytes(budget_mb)
    assert 0 < stats["peak_bytes"] <= stats["budget_bytes"]
    assert stats["evicted"] > 0 and stats["max_decodes"] > 1
    assert res.poses.keys() == unbounded.poses.keys()
    assert all(np.array_equal(res.poses[g], unbounded.poses[g]) for g in res.poses)
    assert res.report["outputs"] == unbounded.report["outputs"]  # every file, by its sha256


def test_cache_holds_within_budget_and_evicts_least_recent(unbounded):
    kfs = {g: unbounded.buffer.keyframes[g] for g in list(unbounded.poses)[:4]}
    size = max(keyframe_nbytes(kf) for kf in kfs.values())
    cache = PayloadCache(budget=2 * size)
    held = []
    for g in [*kfs, *kfs]:
        cache.get(g, lambda g=g: kfs[g])
        held.append(cache.held)
    assert max(held) <= 2 * size and cache.peak <= 2 * size
    assert cache.decoded == 8 and cache.evicted == 6  # cycling through 4 with room for 2: every lookup misses
    cache.get(list(kfs)[-1], lambda: pytest.fail("the most recent keyframe was evicted"))
    tiny = PayloadCache(budget=size // 2)  # a keyframe larger than the whole budget is handed out, not kept
    assert tiny.get(0, lambda: kfs[next(iter(kfs))]) is kfs[next(iter(kfs))] and tiny.held == 0 and len(tiny) == 0


def test_memory_budget_config(cfg):
    assert cfg.server.memory_budget is None and budget_bytes(None) is None and budget_bytes(0) is None
    assert budget_bytes(1.5) == 1_500_000
    assert load_config(overrides=("server.memory_budget=512",)).server.memory_budget == 512.0
    with pytest.raises(ConfigError, match="memory_budget"):
        load_config(overrides=("server.memory_budget=-1",))


def test_a_payload_removed_while_read_is_named_and_the_watch_fuses_again(submaps, cfg, prior, tmp_path, monkeypatch):
    data = read_submap(submaps[1])
    write_submap("memory://budget/agent2", data)
    lazy = read_submap("memory://budget/agent2", lazy=True)
    Store("memory://budget/agent2").remove(lazy.manifest.payload)  # as an agent republishing on an object store
    with pytest.raises(PayloadGoneError, match="agent2"):
        lazy.X[0]
    calls = []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise PayloadGoneError("memory://budget/agent2: the payload is gone")
        return fuse(*args, **kwargs)

    monkeypatch.setattr(watch_module, "fuse", flaky)
    rounds = watch_module.watch(submaps, str(tmp_path / "out"), prior, cfg, poll_s=0, sleep=lambda s: None)
    assert len(calls) == 2 and len(rounds) == 1 and rounds[0].keyframes == sum(
        read_submap(u).num_keyframes for u in submaps)
