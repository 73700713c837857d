"""AsmkIndex: against a float64 numpy reference of the formulas, against the asmk package, filtering, storage."""

from __future__ import annotations

import numpy as np
import pytest

from retrieval import AsmkIndex, Codebook, IndexFileError, KeyframeIndex, load_index


def reference_scores(centroids, database, query, alpha=3.0, tau=0.0, m_build=1, m_query=5) -> np.ndarray:
    """ASMK scores of ``query`` against each image of ``database``, in float64 with plain loops."""
    C = np.asarray(centroids, dtype=np.float64)

    def aggregated(x, m):
        x = np.asarray(x, dtype=np.float64)
        d2 = ((x[:, None, :] - C[None]) ** 2).sum(-1)
        nearest = np.argsort(d2, axis=1, kind="stable")[:, :m]
        out = {}
        for t in range(len(x)):
            for w in nearest[t]:
                out[int(w)] = out.get(int(w), 0.0) + (x[t] - C[w])
        return {w: v > 0 for w, v in out.items()}

    q = aggregated(query, m_query)
    scores = []
    for image in database:
        db = aggregated(image, m_build)
        total = 0.0
        for w, bits in q.items():
            if w in db:
                s = 1.0 - 2.0 * np.mean(bits != db[w])
                total += s ** alpha if s >= tau else 0.0
        scores.append(total / np.sqrt(len(q) * len(db)))
    return np.array(scores)


@pytest.fixture
def scene():
    """16 words of dimension 64, and 8 images of 20 descriptors near them (images share words)."""
    rng = np.random.default_rng(3)
    centroids = rng.standard_normal((16, 64)).astype(np.float32)
    images = [(centroids[rng.integers(0, 16, 20)] + 0.7 * rng.standard_normal((20, 64))).astype(np.float32)
              for _ in range(8)]
    return centroids, images


def build(centroids, images, agent=lambda i: 0, **kwargs) -> AsmkIndex:
    index = AsmkIndex(Codebook(centroids), **kwargs)
    for i, x in enumerate(images):
        index.add(i, agent(i), x)
    return index


def test_scores_match_a_float64_reference(scene):
    centroids, images = scene
    index = build(centroids, images)
    for query in (images[2], images[5][::-1] + 0.1, np.concatenate(images[:2])):
        got = index.scores(query)
        want = reference_scores(centroids, images, query)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        assert np.all((got >= 0) & (got <= 1)), got
    assert index.scores(images[2]).argmax() == 2


@pytest.mark.parametrize("alpha,tau,m_build,m_query", [(1.0, -1.0, 2, 3), (3.0, 0.25, 1, 1)])
def test_parameters_follow_the_reference(scene, alpha, tau, m_build, m_query):
    centroids, images = scene
    index = build(centroids, images, alpha=alpha, similarity_threshold=tau, build_assignment=m_build,
                  query_assignment=m_query)
    got = index.scores(images[4])
    want = reference_scores(centroids, images, images[4], alpha, tau, m_build, m_query)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def test_scores_match_the_asmk_package(scene):
    asmk_method = pytest.importorskip("asmk.asmk_method", reason="the asmk package is not installed")
    from asmk import codebook as asmk_codebook
    from asmk import index as asmk_index

    centroids, images = scene
    params = {"index": {"gpu_id": None}, "train_codebook": {"codebook": {"size": len(centroids)}},
              "build_ivf": {"kernel": {"binary": True}, "ivf": {"use_idf": False},
                            "quantize": {"multiple_assignment": 1}, "aggregate": {}},
              "query_ivf": {"quantize": {"multiple_assignment": 5}, "aggregate": {}, "search": {"topk": None},
                            "similarity": {"similarity_threshold": 0.0, "alpha": 3.0}}}
    method = asmk_method.ASMKMethod.initialize_untrained(params)
    state = {"type": "Codebook", "params": {"size": len(centroids)}, "state": {"centroids": centroids}}
    method.codebook = asmk_codebook.Codebook.initialize_from_state(state, index_factory=asmk_index.FaissL2Index())
    feats = np.concatenate(images)
    imids = np.repeat(np.arange(len(images)), [len(x) for x in images])
    built = method.build_ivf(feats, imids)
    _, _, ranks, ranked = built.query_ivf(feats, imids)
    theirs = np.empty_like(ranked)
    theirs[np.arange(len(ranks))[:, None], ranks] = ranked
    index = build(centroids, images)
    ours = np.stack([index.scores(x) for x in images])
    np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-7,
                               err_msg=f"max difference {np.abs(ours - theirs).max():.3g}")


def test_query_filters_agents_and_excluded_keyframes(scene):
    centroids, images = scene
    index = build(centroids, images, agent=lambda i: i % 3)
    scores = index.scores(images[3])
    hits = index.query(images[3], k=10, min_score=-1.0, agents=[0, 1], exclude=[(0, 3)])
    got = {(h.agent_id, h.keyframe_id) for h in hits}
    assert got == {(i % 3, i) for i in range(8) if i % 3 in (0, 1) and i != 3}
    assert [h.score for h in hits] == sorted((scores[i] for i in range(8) if i % 3 in (0, 1) and i != 3),
                                             reverse=True)
    assert index.query(images[3], agents=[]) == []
    top = index.query(images[3], k=1, min_score=0.0)
    assert [(top[0].agent_id, top[0].keyframe_id)] == [(0, 3)] and top[0].score > 0


def test_an_added_keyframe_reuses_the_assignment_of_its_query(scene, monkeypatch):
    centroids, images = scene
    index = build(centroids, images[:4])
    calls = []
    assign = index.codebook.assign
    monkeypatch.setattr(index.codebook, "assign", lambda x, m: calls.append(m) or assign(x, m))
    index.query(images[5])
    index.add(5, 0, images[5])
    index.add(6, 0, images[6])
    assert calls == [5, 1]
    np.testing.assert_array_equal(index.scores(images[4]), build(centroids, images[:4] + images[5:7]).scores(images[4])
                                  [[0, 1, 2, 3, 4, 5]])


def test_save_load_roundtrip_and_codebook_check(scene, tmp_path):
    centroids, images = scene
    index = build(centroids, images, agent=lambda i: i % 2)
    index.save(tmp_path / "asmk")
    back = load_index(tmp_path / "asmk", Codebook(centroids))
    assert isinstance(back, AsmkIndex) and back.keyframes() == index.keyframes()
    np.testing.assert_array_equal(back.scores(images[1]), index.scores(images[1]))
    back.add(20, 1, images[0])
    assert (1, 20) in back and len(back) == 9
    with pytest.raises(IndexFileError, match="needs its codebook"):
        load_index(tmp_path / "asmk")
    with pytest.raises(IndexFileError, match="built with codebook"):
        AsmkIndex.load(tmp_path / "asmk", Codebook(centroids + 1))
    KeyframeIndex(64).save(tmp_path / "flat")
    with pytest.raises(IndexFileError, match="expected 'retrieval-asmk-index'"):
        AsmkIndex.load(tmp_path / "flat", Codebook(centroids))
    fallback = load_index(tmp_path / "flat")
    assert isinstance(fallback, KeyframeIndex)


def test_bad_input_is_refused_with_its_shape(scene):
    centroids, images = scene
    index = build(centroids, images[:2])
    with pytest.raises(ValueError, match=r"shape \(T, 64\)"):
        index.add(9, 0, images[0][:, :32])
    with pytest.raises(ValueError, match="already in the index"):
        index.add(1, 0, images[1])
    with pytest.raises(ValueError, match="codebook centroids must be a"):
        Codebook(np.zeros((4,), np.float32))
    with pytest.raises(ValueError, match="query_assignment"):
        AsmkIndex(Codebook(centroids), query_assignment=0)
