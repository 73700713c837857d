"""The MASt3R network: official key set, RoPE2D, output shapes/ranges, view ordering, batching."""

import math

import pytest
import torch

from gtsam_mamd.prior.mast3r import Mast3r, Mast3rConfig
from gtsam_mamd.prior.mast3r.model import float32_matmuls, resolve_precision
from gtsam_mamd.prior.mast3r.rope import RoPE2D, grid_positions

TINY = Mast3rConfig(enc_embed_dim=64, enc_depth=2, enc_num_heads=2, dec_embed_dim=48, dec_depth=10, dec_num_heads=2)


def perturbed(model: Mast3r, seed: int = 0) -> Mast3r:
    """Add N(0, 0.02) to every parameter so that zero biases and unit LayerNorms hide nothing."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.02)
    return model.eval()


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    return perturbed(Mast3r(TINY, precision="fp32"))


def images(b, h, w, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g) * 2 - 1


def official_state_shapes(enc=1024, enc_depth=24, dec=768, dec_depth=12, desc=24):
    """The official AsymmetricMASt3R state_dict layout, enumerated from naver/mast3r's model."""
    s = {"mask_token": (1, 1, dec), "patch_embed.proj.weight": (enc, 3, 16, 16), "patch_embed.proj.bias": (enc,)}

    def norm(p, d):
        s[f"{p}.weight"], s[f"{p}.bias"] = (d,), (d,)

    def linear(p, i, o):
        s[f"{p}.weight"], s[f"{p}.bias"] = (o, i), (o,)

    def conv(p, i, o, k, bias=True, transposed=False):
        s[f"{p}.weight"] = (i, o, k, k) if transposed else (o, i, k, k)
        if bias:
            s[f"{p}.bias"] = (o,)

    for i in range(enc_depth):
        p = f"enc_blocks.{i}"
        norm(f"{p}.norm1", enc), norm(f"{p}.norm2", enc)
        linear(f"{p}.attn.qkv", enc, 3 * enc), linear(f"{p}.attn.proj", enc, enc)
        linear(f"{p}.mlp.fc1", enc, 4 * enc), linear(f"{p}.mlp.fc2", 4 * enc, enc)
    norm("enc_norm", enc)
    linear("decoder_embed", enc, dec)
    for stack in ("dec_blocks", "dec_blocks2"):
        for i in range(dec_depth):
            p = f"{stack}.{i}"
            for n in ("norm1", "norm2", "norm3", "norm_y"):
                norm(f"{p}.{n}", dec)
            linear(f"{p}.attn.qkv", dec, 3 * dec), linear(f"{p}.attn.proj", dec, dec)
            for n in ("projq", "projk", "projv", "proj"):
                linear(f"{p}.cross_attn.{n}", dec, dec)
            linear(f"{p}.mlp.fc1", dec, 4 * dec), linear(f"{p}.mlp.fc2", 4 * dec, dec)
    norm("dec_norm", dec)
    for h in (1, 2):
        d = f"downstream_head{h}.dpt"
        conv(f"{d}.act_postprocess.0.0", enc, 96, 1), conv(f"{d}.act_postprocess.0.1", 96, 96, 4, transposed=True)
        conv(f"{d}.act_postprocess.1.0", dec, 192, 1), conv(f"{d}.act_postprocess.1.1", 192, 192, 2, transposed=True)
        conv(f"{d}.act_postprocess.2.0", dec, 384, 1)
        conv(f"{d}.act_postprocess.3.0", dec, 768, 1), conv(f"{d}.act_postprocess.3.1", 768, 768, 3)
        for k, c in enumerate((96, 192, 384, 768)):
            conv(f"{d}.scratch.layer_rn.{k}", c, 256, 3, bias=False)
            conv(f"{d}.scratch.layer{k + 1}_rn", c, 256, 3, bias=False)
        for r in range(1, 5):
            conv(f"{d}.scratch.refinenet{r}.out_conv", 256, 256, 1)
            for u in (1, 2):
                for c in (1, 2):
                    conv(f"{d}.scratch.refinenet{r}.resConfUnit{u}.conv{c}", 256, 256, 3)
        conv(f"{d}.head.0", 256, 128, 3), conv(f"{d}.head.2", 128, 128, 3), conv(f"{d}.head.4", 128, 4, 1)
        linear(f"downstream_head{h}.head_local_features.fc1", enc + dec, 4 * (enc + dec))
        linear(f"downstream_head{h}.head_local_features.fc2", 4 * (enc + dec), (desc + 1) * 256)
    return s


def test_full_size_architecture_has_the_official_state_dict():
    with torch.device("meta"):
        model = Mast3r()
    state = model.state_dict()
    expected = official_state_shapes()
    assert len(expected) == 1017
    assert set(state) == set(expected)
    assert {k: tuple(v.shape) for k, v in state.items()} == expected
    assert sum(p.numel() for p in model.parameters()) == 688_638_856
    assert len({id(p) for p in model.parameters()}) == 1009


def test_tiny_architecture_matches_its_enumeration(tiny):
    expected = official_state_shapes(enc=64, enc_depth=2, dec=48, dec_depth=10)
    assert {k: tuple(v.shape) for k, v in tiny.state_dict().items()} == expected
    assert TINY.hooks == (0, 5, 7, 10) and Mast3rConfig().hooks == (0, 6, 9, 12)


def naive_rope(t, h, w, base):
    """Rotate each token's 2x2 channel pairs (k, k+D/4) of the row and column halves, in float64."""
    D = t.shape[-1]
    q = D // 4
    out = t.clone()
    for n in range(h * w):
        row, col = divmod(n, w)
        for offset, p in ((0, row), (D // 2, col)):
            for k in range(q):
                theta = p * base ** (-k / q)
                c, s = math.cos(theta), math.sin(theta)
                u, v = t[..., n, offset + k], t[..., n, offset + k + q]
                out[..., n, offset + k] = u * c - v * s
                out[..., n, offset + k + q] = v * c + u * s
    return out


@pytest.mark.parametrize("head_dim,grid,base", [(64, (3, 5), 100.0), (24, (4, 2), 100.0), (8, (2, 3), 10.0)])
def test_rope_equals_naive_rotation(head_dim, grid, base):
    t = torch.randn(2, 3, grid[0] * grid[1], head_dim, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    got = RoPE2D(base)(t, grid)
    # the tables are float32 (as the reference), so angles carry ~1e-7 relative error
    torch.testing.assert_close(got, naive_rope(t, *grid, base), rtol=0, atol=1e-5)
    torch.testing.assert_close(got.norm(dim=-1), t.norm(dim=-1))


def test_rope_scores_depend_on_relative_position_only():
    rope, grid = RoPE2D(100.0), (4, 6)
    g = torch.Generator().manual_seed(2)
    q = torch.randn(64, dtype=torch.float64, generator=g).expand(1, 1, 24, 64)
    k = torch.randn(64, dtype=torch.float64, generator=g).expand(1, 1, 24, 64)
    scores = rope(q, grid)[0, 0] @ rope(k, grid)[0, 0].T

    def token(row, col):
        return row * grid[1] + col

    # the token pairs (0,0)-(1,2) and (2,3)-(3,5) have the same offset (1, 2); (0,0)-(2,1) another
    a, b = scores[token(0, 0), token(1, 2)], scores[token(2, 3), token(3, 5)]
    assert not torch.isclose(a, scores[token(0, 0), token(2, 1)])
    assert abs(a - b) < 1e-5 * abs(a) + 1e-6


def test_grid_positions_are_row_major_raw_integers():
    pos = grid_positions(2, 3)
    assert pos.dtype == torch.int64
    assert pos.tolist() == [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2]]


@pytest.mark.parametrize("H,W", [(48, 64), (80, 32), (16, 16)])
def test_outputs_have_the_documented_shapes_and_ranges(tiny, H, W):
    feat = tiny.encode(images(2, H, W, seed=H + W))
    assert feat.shape == (2, H * W // 256, 64) and feat.dtype == torch.float32
    for out in tiny.decode(feat[:1], feat[1:], (H, W)):
        assert out.X.shape == (1, H, W, 3) and out.C.shape == (1, H, W)
        assert out.D.shape == (1, H, W, 24) and out.Q.shape == (1, H, W)
        assert all(t.dtype == torch.float32 and torch.isfinite(t).all() for t in out)
        assert (out.C >= 1).all() and (out.Q > 0).all()
        torch.testing.assert_close(out.D.norm(dim=-1), torch.ones(1, H, W), rtol=0, atol=1e-5)


def test_mono_is_the_first_view_of_a_self_pair(tiny):
    feat = tiny.encode(images(1, 32, 48, seed=3))
    X, C = tiny.mono(feat, (32, 48))
    first, _ = tiny.decode(feat, feat, (32, 48))
    assert torch.equal(X, first.X) and torch.equal(C, first.C)


def test_second_output_is_the_second_view_in_a_mirrored_model(tiny):
    """With both stacks and both heads sharing weights, decode(i, j)[1] must equal decode(j, i)[0]:
    this holds only if output 2 is view j's and both stacks read the other's *previous* layer."""
    with torch.device("meta"):
        mirrored = Mast3r(TINY, precision="fp32").eval()
    state = dict(tiny.state_dict())
    for k in list(state):
        if k.startswith("dec_blocks2."):
            state[k] = state["dec_blocks." + k[len("dec_blocks2."):]]
        if k.startswith("downstream_head2."):
            state[k] = state["downstream_head1." + k[len("downstream_head2."):]]
    mirrored.load_state_dict(state, assign=True)
    fi, fj = mirrored.encode(images(2, 32, 48, seed=4)).split(1)
    _, second = mirrored.decode(fi, fj, (32, 48))
    first_swapped, _ = mirrored.decode(fj, fi, (32, 48))
    for a, b in zip(second, first_swapped):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    # and the trained-style (asymmetric) model does distinguish the two views
    _, second_tiny = tiny.decode(fi, fj, (32, 48))
    first_tiny, _ = tiny.decode(fj, fi, (32, 48))
    assert not torch.allclose(second_tiny.X, first_tiny.X, rtol=1e-3, atol=1e-5)


def test_symmetric_batch_equals_two_decodes_per_pair(tiny):
    feat = tiny.encode(images(4, 32, 48, seed=5))
    fi, fj = feat[:2], feat[2:]
    ii, ji, jj, ij = tiny.decode_symmetric(fi, fj, (32, 48))
    for b in range(2):
        o_i, o_j = tiny.decode(fi[b:b + 1], fj[b:b + 1], (32, 48))
        o_j2, o_i2 = tiny.decode(fj[b:b + 1], fi[b:b + 1], (32, 48))
        for batched, single in ((ii, o_i), (ji, o_j), (jj, o_j2), (ij, o_i2)):
            for t_b, t_s in zip(batched, single):
                torch.testing.assert_close(t_b[b:b + 1], t_s, rtol=1e-4, atol=1e-5)


def test_bf16_autocast_keeps_float32_heads_close(tiny):
    """The reduced-precision path (``--precision fp16/bf16`` on CUDA) exercised on CPU with bf16."""
    x = images(2, 32, 48, seed=6)
    ref = tiny.decode(*tiny.encode(x).split(1), (32, 48))
    tiny.precision = "bf16"
    try:
        assert tiny.amp_dtype() == torch.bfloat16
        feat = tiny.encode(x)
        low = tiny.decode(*feat.split(1), (32, 48))
    finally:
        tiny.precision = "fp32"
    assert feat.dtype == torch.float32
    for a, b in zip(low, ref):
        assert all(t.dtype == torch.float32 for t in a)
        assert (a.C >= 1).all() and (a.Q > 0).all()
        # bf16 keeps 8 mantissa bits: agreement to a few percent, not bitwise
        assert ((a.X - b.X).norm(dim=-1) <= 0.1 * b.X.norm(dim=-1) + 1e-3).float().mean() > 0.95


@pytest.mark.parametrize("precision,cuda,cpu", [("auto", "tf32", "fp32"), ("tf32", "tf32", "fp32"),
                                                ("fp32", "fp32", "fp32"), ("fp16", "fp16", "fp16"),
                                                ("bf16", "bf16", "bf16")])
def test_precision_resolves_per_device(precision, cuda, cpu):
    """The CUDA default is float32 with TF32 matmuls, as MASt3R-SLAM (no autocast); fp16/bf16 are options."""
    assert (resolve_precision(precision, "cuda"), resolve_precision(precision, "cpu")) == (cuda, cpu)


def test_tf32_is_switched_on_for_cuda_only_and_restored():
    before = torch.get_float32_matmul_precision()
    with float32_matmuls("tf32", "cuda"):
        assert torch.get_float32_matmul_precision() == "high" and torch.backends.cudnn.allow_tf32
    with float32_matmuls("fp32", "cuda"):
        assert torch.get_float32_matmul_precision() == "highest" and not torch.backends.cudnn.allow_tf32
    with float32_matmuls("tf32", "cpu"):
        assert torch.get_float32_matmul_precision() == before
    assert torch.get_float32_matmul_precision() == before


def test_auto_precision_is_float32_on_cpu_and_bad_inputs_are_refused(tiny):
    assert Mast3r(TINY).amp_dtype() is None and Mast3r(TINY).resolved_precision == "fp32"
    with pytest.raises(ValueError, match="precision"):
        Mast3r(TINY, precision="fp8")
    with pytest.raises(ValueError, match="multiples of 16"):
        tiny.encode(torch.zeros(1, 3, 40, 64))
    feat = tiny.encode(images(1, 32, 32, seed=7))
    with pytest.raises(ValueError, match="feat_j"):
        tiny.decode(feat, feat[:, :2], (32, 32))
    with pytest.raises(ValueError, match="dec_depth"):
        Mast3rConfig(dec_depth=8)
    with pytest.raises(ValueError, match="head dimension"):
        Mast3rConfig(enc_embed_dim=60, enc_num_heads=2)
