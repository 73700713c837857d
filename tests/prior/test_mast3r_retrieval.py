"""MASt3R's retrieval head and codebook: loading through the real loaders, the head's maths, unsafe files."""

import argparse
import os
import pickle

import numpy as np
import pytest
import torch

from gtsam_mamd.errors import CheckpointError
from gtsam_mamd.prior.mast3r.codebook import load_codebook
from gtsam_mamd.prior.mast3r.retrieval import (RETRIEVAL_CHECKPOINT_NAME, RetrievalHead, RetrievalHeadConfig,
                                               codebook_path, load_retrieval)

DIM = 64


def head_args(**kw):
    args = dict(freeze_backbone=1, prewhiten=1, hdims="", residual=False, postwhiten=None, featweights="l2norm",
                nfeat=10, imsize=512, nclusters=32, pretrained="MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric")
    args.update(kw)
    return argparse.Namespace(**args)


def random_state(config: RetrievalHeadConfig, seed: int = 0) -> dict:
    torch.manual_seed(seed)
    head = RetrievalHead(config)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(torch.randn(p.shape, dtype=p.dtype) * 0.1)
    return head.state_dict()


def write_codebook(path, centroids, size=None):
    with open(path, "wb") as f:
        pickle.dump({"type": "Codebook", "params": {"size": len(centroids) if size is None else size},
                     "state": {"centroids": centroids}}, f)
    return path


def write_retrieval(folder, args=None, state=None, words=32, dim=DIM, name=RETRIEVAL_CHECKPOINT_NAME):
    """A retrieval checkpoint in the official layout and its codebook beside it; returns the .pth path."""
    args = head_args() if args is None else args
    config = RetrievalHeadConfig(dim=DIM, hdims=tuple(int(h) for h in args.hdims.split("_")) if args.hdims else (),
                                 residual=args.residual, prewhiten=args.prewhiten is not None,
                                 postwhiten=args.postwhiten is not None, nfeat=args.nfeat)
    path = folder / name
    torch.save({"model": random_state(config) if state is None else state, "args": args}, path)
    centroids = np.random.default_rng(1).standard_normal((words, dim)).astype(np.float32)
    write_codebook(codebook_path(path), centroids)
    return path


def test_codebook_sits_beside_the_checkpoint_as_upstream_names_it(tmp_path):
    assert codebook_path(tmp_path / RETRIEVAL_CHECKPOINT_NAME) == (
        tmp_path / "MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric_retrieval_codebook.pkl")


def test_prewhitening_head_matches_a_float64_reference(tmp_path):
    path = write_retrieval(tmp_path)
    model = load_retrieval(path, DIM, "cpu")
    assert model.centroids.shape == (32, DIM) and model.codebook == codebook_path(path)
    assert model.head.prewhiten.p.dtype == torch.float64
    feat = torch.randn(40, DIM, generator=torch.Generator().manual_seed(2))
    tokens, rows = model.head(feat)
    state = torch.load(path, weights_only=False, map_location="cpu")["model"]
    m, P = state["prewhiten.m"].numpy(), state["prewhiten.p"].numpy()
    y = (feat.numpy().astype(np.float64) - m) @ P
    order = np.argsort(-np.linalg.norm(y, axis=1), kind="stable")[:10]
    assert tokens.shape == (10, DIM) and tokens.dtype == torch.float32
    np.testing.assert_array_equal(rows.numpy(), order)
    np.testing.assert_allclose(tokens.numpy(), y[order], rtol=1e-5, atol=1e-5)


def test_projector_residual_and_postwhitening_are_applied(tmp_path):
    args = head_args(hdims="48_64", residual=True, postwhiten=1, nfeat=-0.25)
    path = write_retrieval(tmp_path, args)
    head = load_retrieval(path, DIM, "cpu").head
    s = {k: v.double() for k, v in torch.load(path, weights_only=False, map_location="cpu")["model"].items()}
    feat = torch.randn(40, DIM, generator=torch.Generator().manual_seed(3))
    y = (feat.double() - s["prewhiten.m"]) @ s["prewhiten.p"]
    h = torch.nn.functional.linear(y, s["projector.0.weight"], s["projector.0.bias"])
    h = torch.nn.functional.gelu(torch.nn.functional.layer_norm(h, (48,), s["projector.1.weight"], s["projector.1.bias"]))
    z = torch.nn.functional.linear(h, s["projector.3.weight"], s["projector.3.bias"]) + y
    out = (z - s["postwhiten.m"]) @ s["postwhiten.p"]
    order = torch.argsort(-z.norm(dim=1))[:10]
    tokens, rows = head(feat)
    np.testing.assert_array_equal(rows.numpy(), order.numpy())
    torch.testing.assert_close(tokens.double(), out[order], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("change,message", [
    (dict(featweights="gem"), "only 'l2norm'"),
    (dict(hdims="48_x"), "hdims='48_x'"),
    (dict(residual=True), "residual=True needs hdims"),
])
def test_unsupported_arguments_are_named(tmp_path, change, message):
    path = write_retrieval(tmp_path, state=random_state(RetrievalHeadConfig(dim=DIM)))
    ckpt = torch.load(path, weights_only=False)
    ckpt["args"] = head_args(**change)
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match=message):
        load_retrieval(path, DIM, "cpu")


def test_wrong_weights_backbone_and_dimensions_are_refused(tmp_path):
    state = random_state(RetrievalHeadConfig(dim=DIM))
    path = write_retrieval(tmp_path, state={"prewhiten.m": state["prewhiten.m"]})
    with pytest.raises(CheckpointError, match=r"1 missing key\(s\): prewhiten.p"):
        load_retrieval(path, DIM, "cpu")
    path = write_retrieval(tmp_path, state={**state, "backbone.enc_norm.weight": torch.ones(DIM)})
    with pytest.raises(CheckpointError, match="carries backbone weights"):
        load_retrieval(path, DIM, "cpu")
    path = write_retrieval(tmp_path, state=state)
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_retrieval(path, 2 * DIM, "cpu")
    write_retrieval(tmp_path, state=state, dim=DIM // 2)
    with pytest.raises(CheckpointError, match="codebook words are 32-d"):
        load_retrieval(path, DIM, "cpu")
    os.remove(codebook_path(path))
    with pytest.raises(CheckpointError, match="no codebook file"):
        load_retrieval(path, DIM, "cpu")
    with pytest.raises(CheckpointError, match="no such retrieval checkpoint"):
        load_retrieval(tmp_path / "absent.pth", DIM, "cpu")


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_pickle_that_would_run_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    bad = tmp_path / "bad_codebook.pkl"
    bad.write_bytes(pickle.dumps({"type": "Codebook", "params": {"size": 1},
                                  "state": {"centroids": _RunsCode(marker)}}))
    with pytest.raises(CheckpointError, match=r"bad_codebook.pkl: refusing to unpickle: global (posix|os)\.system"):
        load_codebook(bad)
    assert not marker.exists()
    with pytest.raises(CheckpointError, match="refusing to unpickle: global builtins.eval"):
        bad.write_bytes(pickle.dumps(eval))
        load_codebook(bad)


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_codebook_pickles_of_every_protocol_load(tmp_path, protocol):
    centroids = np.random.default_rng(0).standard_normal((16, 8)).astype(np.float32)
    path = tmp_path / "codebook.pkl"
    with open(path, "wb") as f:
        pickle.dump({"type": "Codebook", "params": {"size": "16"}, "state": {"centroids": centroids}}, f, protocol)
    np.testing.assert_array_equal(load_codebook(path), centroids)


def test_codebook_content_is_checked(tmp_path):
    centroids = np.zeros((16, 8), np.float32)
    with pytest.raises(CheckpointError, match="says size '1k' but holds 16 words"):
        load_codebook(write_codebook(tmp_path / "a.pkl", centroids, size="1k"))
    with pytest.raises(CheckpointError, match="not an asmk codebook"):
        (tmp_path / "b.pkl").write_bytes(pickle.dumps([centroids]))
        load_codebook(tmp_path / "b.pkl")
    with pytest.raises(CheckpointError, match="must be a \\(K, d\\) float array"):
        load_codebook(write_codebook(tmp_path / "c.pkl", centroids.astype(np.int32)))
    with pytest.raises(CheckpointError, match="not a readable pickle"):
        (tmp_path / "d.pkl").write_bytes(b"\x80\x04garbage")
        load_codebook(tmp_path / "d.pkl")


@pytest.fixture(scope="module")
def tiny_mast3r(tmp_path_factory):
    from tests.prior.test_mast3r_prior import TINY, TINY_STRING

    from gtsam_mamd.prior.mast3r import Mast3r

    torch.manual_seed(0)
    model = Mast3r(TINY)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pth"
    torch.save({"model": model.state_dict(), "args": argparse.Namespace(model=TINY_STRING)}, path)
    return path


def test_the_prior_runs_the_head_on_the_encoder_tokens_it_computes_once(tmp_path, tiny_mast3r, monkeypatch):
    from tests.prior.test_mast3r_prior import frame

    from gtsam_mamd.config import load_config
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.prior.retrieval_method import RETRIEVAL_CHECKPOINT_ENV, choose
    from retrieval import AsmkIndex

    path = write_retrieval(tmp_path)
    monkeypatch.setenv(RETRIEVAL_CHECKPOINT_ENV, str(path))
    cfg = load_config(overrides=(f'prior.checkpoint="{tiny_mast3r}"', 'prior.device="cpu"'))
    prior = make_prior(cfg)
    assert prior.retrieval_method == "asmk" and prior.retrieval_codebook.size == 32
    calls = []
    encode = prior.model.encode
    monkeypatch.setattr(prior.model, "encode", lambda x: calls.append(1) or encode(x))
    f = frame(0)
    enc = prior.encode(f)
    prior.mono(f)
    assert len(calls) == 1
    want, _ = prior.retrieval.head(enc.tensors["feat"])
    assert enc.retrieval.shape == (10, DIM) and enc.retrieval_rows is None
    np.testing.assert_array_equal(enc.retrieval, want.numpy())
    setup = choose(prior)
    assert setup.method == "asmk" and setup.min_score == 5e-3
    index = setup.new_index(DIM)
    assert isinstance(index, AsmkIndex)
    index.add(0, 0, enc.retrieval)
    assert index.query(prior.encode(frame(0, seed=0)).retrieval, k=1)[0].keyframe_id == 0
    fallback = make_prior(load_config(overrides=(f'prior.checkpoint="{tiny_mast3r}"', 'prior.device="cpu"',
                                                 'retrieval.method="trainingfree-fallback"')))
    assert fallback.retrieval is None and fallback.encode(frame(0)).retrieval_rows is not None
