"""The ``mast3r`` prior adapter on tiny random-weight checkpoints and small frames."""

import argparse
import dataclasses

import numpy as np
import pytest
import torch

from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import CheckpointError, DataError
from gtsam_mamd.prior.base import PairPrediction
from gtsam_mamd.prior.mast3r import CHECKPOINT_NAME, Mast3r, Mast3rConfig, Mast3rPrior

TINY = Mast3rConfig(enc_embed_dim=64, enc_depth=2, enc_num_heads=2, dec_embed_dim=48, dec_depth=10, dec_num_heads=2)
TINY_STRING = ("AsymmetricMASt3R(pos_embed='RoPE100', patch_embed_cls='PatchEmbedDust3R', img_size=(512, 512), "
               "head_type='catmlp+dpt', output_mode='pts3d+desc24', depth_mode=('exp', -inf, inf), "
               "conf_mode=('exp', 1, inf), enc_embed_dim=64, enc_depth=2, enc_num_heads=2, dec_embed_dim=48, "
               "dec_depth=10, dec_num_heads=2, two_confs=True, desc_conf_mode=('exp', 0, inf), landscape_only=False)")


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    torch.manual_seed(0)
    model = Mast3r(TINY)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pth"
    torch.save({"model": model.state_dict(), "args": argparse.Namespace(model=TINY_STRING)}, path)
    return path


@pytest.fixture(scope="module")
def prior(tiny_ckpt):
    return Mast3rPrior(tiny_ckpt, device="cpu")


def frame(index, h=48, w=64, seed=None):
    rgb = np.random.default_rng(index if seed is None else seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    return Frame(index=index, timestamp=0.1 * index, rgb=rgb, camera=Camera(w, h, 50.0, 50.0, w / 2, h / 2),
                 source=f"frame_{index:03d}.png")


def assert_prediction(pred: PairPrediction, h, w):
    for X, C, D, Q in ((pred.X_ii, pred.C_ii, pred.D_ii, pred.Q_ii), (pred.X_ji, pred.C_ji, pred.D_ji, pred.Q_ji)):
        assert X.shape == (h, w, 3) and C.shape == (h, w) and D.shape == (h, w, 24) and Q.shape == (h, w)
        assert all(t.dtype == torch.float32 and t.device.type == "cpu" for t in (X, C, D, Q))
        assert (C >= 1).all() and (Q > 0).all() and torch.isfinite(X).all()
        torch.testing.assert_close(D.norm(dim=-1), torch.ones(h, w), rtol=0, atol=1e-5)
    assert not pred.simulated


def assert_same(a: PairPrediction, b: PairPrediction, **tol):
    for f in ("X_ii", "C_ii", "D_ii", "Q_ii", "X_ji", "C_ji", "D_ji", "Q_ji"):
        torch.testing.assert_close(getattr(a, f), getattr(b, f), **tol)


def test_capabilities_and_name(prior):
    assert prior.name == "mast3r"
    assert prior.capabilities.descriptors and not prior.capabilities.needs_pose_guess
    assert not prior.capabilities.simulated


def test_pair_gives_pair_predictions(prior):
    pred = prior.pair(frame(0), frame(1))
    assert_prediction(pred, 48, 64)


def test_encoding_is_cached_with_float16_tokens_and_float32_retrieval(tiny_ckpt):
    p = Mast3rPrior(tiny_ckpt, device="cpu", retrieval_tokens=5)
    f = frame(2)
    enc = p.encode(f)
    assert p.encode(f) is enc and f.encoding is enc
    assert enc.arrays["feat"].dtype == np.float16 and enc.arrays["feat"].shape == (12, 64)
    feat = enc.tensors["feat"]
    assert feat.dtype == torch.float32 and feat.shape == (12, 64)
    np.testing.assert_allclose(enc.arrays["feat"], feat.numpy(), rtol=1e-3, atol=1e-3)
    assert enc.retrieval.dtype == np.float32 and enc.retrieval.shape == (5, 64)
    norms = np.linalg.norm(enc.retrieval, axis=1)
    assert (np.diff(norms) <= 0).all() and norms[-1] >= np.sort(feat.norm(dim=-1).numpy())[-5] - 1e-6
    assert all(any(np.array_equal(r, t) for t in feat.numpy()) for r in enc.retrieval)
    name, rows = enc.retrieval_rows
    assert name == "feat" and rows.shape == (5,)
    np.testing.assert_array_equal(enc.retrieval, feat.numpy()[rows])


def test_mono_is_the_self_pair(prior):
    f = frame(3)
    X, C = prior.mono(f)
    pred = prior.pair(f, f)
    assert torch.equal(X, pred.X_ii) and torch.equal(C, pred.C_ii)


def test_pairs_symmetric_matches_both_asymmetric_orders(tiny_ckpt):
    p = Mast3rPrior(tiny_ckpt, device="cpu", batch_size=2)
    small = [frame(10, 32, 48), frame(11, 32, 48)]
    big = [frame(k) for k in range(4, 8)]
    pairs = [(big[0], big[1]), (small[0], small[1]), (big[2], big[3]), (big[1], big[2])]
    out = p.pairs_symmetric(pairs)
    assert len(out) == len(pairs)
    for (fi, fj), (ij, ji) in zip(pairs, out):
        h, w = fi.shape
        assert_prediction(ij, h, w)
        assert_prediction(ji, h, w)
        assert_same(ij, p.pair(fi, fj), rtol=1e-4, atol=1e-5)
        assert_same(ji, p.pair(fj, fi), rtol=1e-4, atol=1e-5)


def test_encoding_from_arrays_decodes_the_stored_float16_tokens(prior):
    fi, fj = frame(20), frame(21)
    ei, ej = prior.encode(fi), prior.encode(fj)
    gi = dataclasses.replace(fi, encoding=prior.encoding_from_arrays(ei.arrays, ei.retrieval))
    gj = dataclasses.replace(fj, encoding=prior.encoding_from_arrays(ej.arrays, ej.retrieval))
    assert gi.encoding.tensors["feat"].dtype == torch.float32
    rebuilt = prior.pair(gi, gj)
    rounded = prior.model.decode(ei.tensors["feat"].half().float()[None], ej.tensors["feat"].half().float()[None],
                                 (48, 64))
    torch.testing.assert_close(rebuilt.X_ji, rounded[1].X[0], rtol=0, atol=0)
    with pytest.raises(DataError, match=r"arrays\['feat'\]"):
        prior.encoding_from_arrays({"feat": np.zeros((12, 32), np.float16)}, ei.retrieval)


def test_bad_frames_are_refused_with_the_frame_named(prior):
    odd = frame(30, 50, 64)
    with pytest.raises(DataError, match="frame_030.png.*multiples of 16"):
        prior.mono(odd)
    floats = dataclasses.replace(frame(31), rgb=np.zeros((48, 64, 3), np.float32))
    with pytest.raises(DataError, match="frame_031.png.*uint8"):
        prior.encode(floats)
    with pytest.raises(DataError, match="differ in size"):
        prior.pair(frame(32), frame(33, 32, 48))


def test_checkpoint_comes_from_the_argument_or_the_environment(monkeypatch, tmp_path, tiny_ckpt):
    monkeypatch.delenv("MAST3R_CHECKPOINT", raising=False)
    with pytest.raises(CheckpointError) as err:
        Mast3rPrior(device="cpu")
    for words in ("--checkpoint PATH", "MAST3R_CHECKPOINT", CHECKPOINT_NAME):
        assert words in str(err.value)
    monkeypatch.setenv("MAST3R_CHECKPOINT", str(tmp_path / CHECKPOINT_NAME))
    with pytest.raises(CheckpointError, match="no such checkpoint file") as err:
        Mast3rPrior(device="cpu")
    assert str(tmp_path / CHECKPOINT_NAME) in str(err.value)
    monkeypatch.setenv("MAST3R_CHECKPOINT", str(tiny_ckpt))
    assert Mast3rPrior(device="cpu").model.config == TINY


def test_a_built_model_can_be_shared(prior):
    shared = Mast3rPrior(model=prior.model)
    assert shared.model is prior.model and shared.device == prior.device
    f = frame(40)
    assert torch.equal(shared.mono(f)[0], prior.mono(dataclasses.replace(f, encoding=None))[0])


def test_precision_setting_reaches_the_model(tiny_ckpt):
    """``prior.precision`` (tf32, the CUDA default, included) reaches MASt3R through ``make_prior``."""
    from gtsam_mamd.config import load_config
    from gtsam_mamd.errors import ConfigError
    from gtsam_mamd.prior import make_prior

    base = ["prior.name=mast3r", f"prior.checkpoint={tiny_ckpt}"]
    assert make_prior(load_config(overrides=base + ["prior.precision=bf16"]), device="cpu").model.precision == "bf16"
    tf32 = make_prior(load_config(overrides=base + ["prior.precision=tf32"]), device="cpu").model
    assert tf32.precision == "tf32" and tf32.resolved_precision == "fp32"  # TF32 exists on CUDA only
    assert make_prior(load_config(overrides=base), device="cpu").model.resolved_precision == "fp32"
    with pytest.raises(ConfigError):
        load_config(overrides=base + ["prior.precision=fp8"])
