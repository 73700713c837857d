"""MASt3R (``AsymmetricMASt3R``, head ``catmlp+dpt``, output ``pts3d+desc24``) in plain PyTorch.

Images are (B, 3, H, W) float RGB normalised to [-1, 1], H and W multiples of 16. The encoder
turns each image into ``feat`` (B, N, C_enc), N = HW/256 tokens in row-major patch order. The
decoder takes an ordered pair of encodings (i, j) and returns one ``ViewOutput`` per view, both
expressed in camera i: ``(X_ii, C_ii, D_ii, Q_ii)`` and ``(X_ji, C_ji, D_ji, Q_ji)``.

On CUDA the encoder and decoder run under autocast (fp16 by default, the precision MASt3R was
trained with); the heads always run in float32 with autocast off, as the reference does.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import get_args

import torch
from torch import nn

from gtsam_mamd.config import Precision
from gtsam_mamd.prior.mast3r.blocks import DecoderBlock, EncoderBlock, LayerNorm
from gtsam_mamd.prior.mast3r.heads import Mast3rHead, ViewOutput
from gtsam_mamd.prior.mast3r.rope import RoPE2D

PRECISIONS: tuple[str, ...] = get_args(Precision)


@dataclass(frozen=True)
class Mast3rConfig:
    """Architecture hyperparameters; the defaults are those of the released ViT-L checkpoint."""

    enc_embed_dim: int = 1024
    enc_depth: int = 24
    enc_num_heads: int = 16
    dec_embed_dim: int = 768
    dec_depth: int = 12
    dec_num_heads: int = 12
    mlp_ratio: float = 4.0
    patch_size: int = 16
    rope_base: float = 100.0
    desc_dim: int = 24

    def __post_init__(self):
        for name in ("enc", "dec"):
            dim, heads = getattr(self, f"{name}_embed_dim"), getattr(self, f"{name}_num_heads")
            if heads < 1 or dim % heads or (dim // heads) % 4:
                raise ValueError(f"{name}_embed_dim={dim} with {name}_num_heads={heads}: the head dimension "
                                 "must be an integer divisible by 4 (RoPE2D)")
        if self.enc_depth < 1:
            raise ValueError(f"enc_depth={self.enc_depth}: must be at least 1")
        if self.dec_depth < 10:
            raise ValueError(f"dec_depth={self.dec_depth}: the catmlp+dpt head needs at least 10 decoder blocks")
        if self.patch_size != 16:
            raise ValueError(f"patch_size={self.patch_size}: the DPT head supports patch size 16 only")
        if self.desc_dim < 1:
            raise ValueError(f"desc_dim={self.desc_dim}: must be positive")

    @property
    def hooks(self) -> tuple[int, int, int, int]:
        """Indices into the 1 + dec_depth token list that the DPT reads (0 = encoder output)."""
        L = self.dec_depth
        return (0, L * 2 // 4, L * 3 // 4, L)


class PatchEmbed(nn.Module):
    """16x16 patches -> tokens (B, N, C), row-major; no norm, no position embedding."""

    def __init__(self, patch_size: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, patch_size, stride=patch_size)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.proj(images).flatten(2).transpose(1, 2)


class Mast3r(nn.Module):
    """The MASt3R network with the frontend's API: ``encode``, ``decode``, ``decode_symmetric``, ``mono``.

    Module names reproduce the official state_dict exactly (including the unused ``mask_token``
    and the ``scratch.layer{1..4}_rn`` aliases), so official checkpoints load strictly.

    Args:
        config: architecture; the released checkpoint's by default.
        precision: autocast dtype of encoder and decoder: ``"fp16"``, ``"bf16"``, ``"fp32"``, or
            ``"auto"`` (fp16 on CUDA, fp32 elsewhere). Heads always run in float32.
    """

    def __init__(self, config: Mast3rConfig = Mast3rConfig(), precision: str = "auto"):
        super().__init__()
        c = config
        self.config = c
        self.precision = precision
        rope = RoPE2D(c.rope_base)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, c.dec_embed_dim))
        self.patch_embed = PatchEmbed(c.patch_size, c.enc_embed_dim)
        self.enc_blocks = nn.ModuleList(
            EncoderBlock(c.enc_embed_dim, c.enc_num_heads, c.mlp_ratio, rope) for _ in range(c.enc_depth))
        self.enc_norm = LayerNorm(c.enc_embed_dim)
        self.decoder_embed = nn.Linear(c.enc_embed_dim, c.dec_embed_dim)
        self.dec_blocks = nn.ModuleList(
            DecoderBlock(c.dec_embed_dim, c.dec_num_heads, c.mlp_ratio, rope) for _ in range(c.dec_depth))
        self.dec_blocks2 = nn.ModuleList(
            DecoderBlock(c.dec_embed_dim, c.dec_num_heads, c.mlp_ratio, rope) for _ in range(c.dec_depth))
        self.dec_norm = LayerNorm(c.dec_embed_dim)
        self.downstream_head1 = Mast3rHead(c.enc_embed_dim, c.dec_embed_dim, c.desc_dim, c.patch_size)
        self.downstream_head2 = Mast3rHead(c.enc_embed_dim, c.dec_embed_dim, c.desc_dim, c.patch_size)

    @property
    def precision(self) -> str:
        return self._precision

    @precision.setter
    def precision(self, value: str) -> None:
        if value not in PRECISIONS:
            raise ValueError(f"precision={value!r}: expected one of {', '.join(PRECISIONS)}")
        self._precision = value

    @property
    def device(self) -> torch.device:
        return self.mask_token.device

    def amp_dtype(self) -> torch.dtype | None:
        """The autocast dtype of the encoder and decoder on the current device (None = float32)."""
        if self.precision == "auto":
            return torch.float16 if self.device.type == "cuda" else None
        return {"fp32": None, "fp16": torch.float16, "bf16": torch.bfloat16}[self.precision]

    def _autocast(self) -> contextlib.AbstractContextManager:
        dtype = self.amp_dtype()
        if dtype is None or not torch.amp.is_autocast_available(self.device.type):
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=dtype)

    def grid(self, shape: tuple[int, int]) -> tuple[int, int]:
        """The (h, w) patch grid of an (H, W) image; H and W must be multiples of the patch size."""
        H, W = (int(s) for s in shape)
        p = self.config.patch_size
        if H <= 0 or W <= 0 or H % p or W % p:
            raise ValueError(f"image size {H}x{W} (HxW): both sides must be positive multiples of {p}")
        return H // p, W // p

    @torch.no_grad()
    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Encoder features ``feat`` (B, N, C_enc) float32 of images (B, 3, H, W) in [-1, 1]."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected (B, 3, H, W), got {tuple(images.shape)}")
        grid = self.grid(images.shape[-2:])
        with self._autocast():
            x = self.patch_embed(images.to(self.device, torch.float32))
            for blk in self.enc_blocks:
                x = blk(x, grid)
            return self.enc_norm(x).float()

    def _check_feat(self, feat: torch.Tensor, grid: tuple[int, int], name: str) -> None:
        n = grid[0] * grid[1]
        if feat.ndim != 3 or feat.shape[1:] != (n, self.config.enc_embed_dim):
            raise ValueError(f"{name}: expected (B, {n}, {self.config.enc_embed_dim}) for a {grid[0]}x{grid[1]} "
                             f"patch grid, got {tuple(feat.shape)}")

    @torch.no_grad()
    def decoder(self, f1: torch.Tensor, f2: torch.Tensor, grid: tuple[int, int]
                ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Both decoder stacks on (B, N, C_enc) features (Jacobi update: each block reads the
        other view's previous layer).

        Returns, per view, the four float32 (B, N, C) layers hooked by the heads: the encoder
        output first and the ``dec_norm``-ed last block last."""
        hooks = self.config.hooks
        f1 = f1.to(self.device, torch.float32)
        f2 = f2.to(self.device, torch.float32)
        keep1, keep2 = [f1], [f2]
        with self._autocast():
            a, b = self.decoder_embed(f1), self.decoder_embed(f2)
            for depth, (blk1, blk2) in enumerate(zip(self.dec_blocks, self.dec_blocks2), start=1):
                a, b = blk1(a, b, grid, grid), blk2(b, a, grid, grid)
                if depth == self.config.dec_depth:
                    a, b = self.dec_norm(a), self.dec_norm(b)
                if depth in hooks:
                    keep1.append(a.float())
                    keep2.append(b.float())
        return keep1, keep2

    @torch.no_grad()
    def head(self, view: int, tokens: list[torch.Tensor], grid: tuple[int, int]) -> ViewOutput:
        """Run view ``view``'s head (1 or 2) on its hooked tokens from ``decoder``, in float32."""
        head = self.downstream_head1 if view == 1 else self.downstream_head2
        device_type = self.device.type
        no_autocast = (torch.autocast(device_type=device_type, enabled=False)
                       if torch.amp.is_autocast_available(device_type) else contextlib.nullcontext())
        with no_autocast:
            return head(tokens, grid)

    @torch.no_grad()
    def decode(self, feat_i: torch.Tensor, feat_j: torch.Tensor, shape: tuple[int, int]
               ) -> tuple[ViewOutput, ViewOutput]:
        """Asymmetric prediction for the ordered pairs (feat_i[b], feat_j[b]).

        Args:
            feat_i, feat_j: (B, N, C_enc) encoder features of images of size ``shape`` = (H, W).

        Returns:
            ``(X_ii, C_ii, D_ii, Q_ii)`` and ``(X_ji, C_ji, D_ji, Q_ji)``, both in camera i,
            each tensor (B, H, W[, 3 | d]) float32.
        """
        grid = self.grid(shape)
        self._check_feat(feat_i, grid, "feat_i")
        self._check_feat(feat_j, grid, "feat_j")
        t1, t2 = self.decoder(feat_i, feat_j, grid)
        return self.head(1, t1, grid), self.head(2, t2, grid)

    @torch.no_grad()
    def decode_symmetric(self, feat_i: torch.Tensor, feat_j: torch.Tensor, shape: tuple[int, int]
                         ) -> tuple[ViewOutput, ViewOutput, ViewOutput, ViewOutput]:
        """Both orders of each pair in one batched decode.

        Returns ``(ii, ji, jj, ij)``: the outputs of ``decode(i, j)`` followed by those of
        ``decode(j, i)``; ``ij`` is view i's points in camera j.
        """
        B = feat_i.shape[0]
        out1, out2 = self.decode(torch.cat([feat_i, feat_j]), torch.cat([feat_j, feat_i]), shape)
        ii, jj = (ViewOutput(*(t[s] for t in out1)) for s in (slice(None, B), slice(B, None)))
        ji, ij = (ViewOutput(*(t[s] for t in out2)) for s in (slice(None, B), slice(B, None)))
        return ii, ji, jj, ij

    @torch.no_grad()
    def mono(self, feat: torch.Tensor, shape: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """Single-view points and confidence ``(X_ii (B, H, W, 3), C_ii (B, H, W))``: the image
        decoded against itself, first head only."""
        grid = self.grid(shape)
        self._check_feat(feat, grid, "feat")
        t1, _ = self.decoder(feat, feat, grid)
        out = self.head(1, t1, grid)
        return out.X, out.C
