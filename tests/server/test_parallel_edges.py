"""Parallel edge building (:mod:`gtsam_mamd.server.parallel`) equals the serial one."""

from __future__ import annotations

import pytest
import torch

from gtsam_mamd.config import ServerConfig, load_config
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.data.synth import SynthParams, build_scene
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.graph.edges import match_pairs
from gtsam_mamd.prior import make_prior
from gtsam_mamd.prior.retrieval_method import choose
from gtsam_mamd.server.buffer import load_buffer
from gtsam_mamd.server.loops import PairCache, build_index, propose, verify
from gtsam_mamd.server.parallel import edge_workers, match_pairs_parallel
from tests.conftest import SYNTH_OVERRIDES

#: Candidates verified: two batches of the default size per worker.
CANDIDATES = 16
FIELDS = ("idx_i2j", "valid_j", "Q_j", "idx_j2i", "valid_i", "Q_i")


def _same(a, b) -> bool:
    return (a.i, a.j, a.kind) == (b.i, b.j, b.kind) and all(torch.equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


def _keyframes(prior, n: int = 5) -> list[Keyframe]:
    scene = build_scene(SynthParams(agents=1, frames=60, width=64, height=48, seed=0))
    renderer = scene.renderer()
    out = []
    for k in range(n):
        i = 3 * k
        rgb, depth = renderer.render(scene.poses[0][i])
        f = Frame(i, i / 30.0, rgb, scene.camera, depth, scene.poses[0][i], source=f"test/{i}")
        X, C = prior.mono(f)
        out.append(Keyframe(k, f, f.T_wc_gt.copy(), CanonicalPointmap.first(X, C)))
    return out


@pytest.mark.slow
def test_process_pool_equals_serial():
    prior = make_prior("simulated", device="cpu")
    cfg = load_config()
    kfs = _keyframes(prior)
    pairs = [(kfs[a], kfs[b]) for a in range(len(kfs)) for b in range(a + 1, len(kfs))][:6]
    kinds = ["loop"] * len(pairs)
    serial = match_pairs(prior, pairs, 1.5, cfg.matching, kinds=kinds, batch=2)
    parallel = match_pairs_parallel(prior, pairs, 1.5, cfg.matching, None, kinds, 2, workers=2, cores=2)
    assert len(parallel) == len(serial) and all(_same(a, b) for a, b in zip(serial, parallel))


def test_worker_count():
    prior = make_prior("simulated", device="cpu")
    assert edge_workers(ServerConfig(edge_workers=4), 3, prior) == 3
    assert edge_workers(ServerConfig(edge_workers=1), 10, prior) == 1
    assert edge_workers(ServerConfig(edge_workers=0), 10, prior) >= 1


@pytest.mark.slow
def test_verify_in_parallel_equals_serial_and_keeps_the_cache(synth_submaps):
    prior = make_prior("simulated", device="cpu")
    cfg = load_config(overrides=SYNTH_OVERRIDES)
    buf = load_buffer([synth_submaps[a] for a in ("synth_agent1", "synth_agent2")], prior,
                      ResidualModel.resolve(cfg, prior), choose(prior, cfg.retrieval.method, encodes=False).method)
    candidates = propose(buf, cfg.server, prior.retrieval_threshold(cfg.server.min_score),
                         build_index(buf, cfg.retrieval.index))[:CANDIDATES]
    assert len(candidates) == CANDIDATES
    serial = verify(buf, candidates, prior, cfg, PairCache())
    cfg.server.edge_workers = 2
    cache = PairCache()
    parallel = verify(buf, candidates, prior, cfg, cache)
    assert cache.decoded == len(candidates) and cache.hits == 0
    assert [v.accepted for v in serial] == [v.accepted for v in parallel]
    assert all(_same(a.edge, b.edge) for a, b in zip(serial, parallel))
    again = verify(buf, candidates, prior, cfg, cache)
    assert cache.decoded == len(candidates) and cache.hits == len(candidates)
    assert all(_same(a.edge, b.edge) for a, b in zip(parallel, again))
