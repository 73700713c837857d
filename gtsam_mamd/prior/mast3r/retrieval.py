"""MASt3R-SfM's training-free retrieval head on the encoder tokens, and loading its checkpoint and codebook.

The head maps a frame's encoder tokens ``feat`` (N, C) (after ``enc_norm``, as the frontend already
computes them, so the encoder runs once per frame) to its retrieval descriptors:

1. pre-whitening ``y = (feat - m) P`` with a learnt mean m (1, C) and matrix P (C, C), in float64
   (the identity when the checkpoint has none);
2. a projector MLP ``z = MLP(y)`` (``[Linear, LayerNorm, GELU] * (L - 1) + Linear`` for hidden sizes
   ``hdims`` of length L; the identity when ``hdims`` is empty), plus ``y`` when ``residual``;
3. attention ``a = ||z||_2`` per token;
4. post-whitening of z, as in step 1 (the identity when the checkpoint has none);
5. the ``nfeat`` tokens of largest attention, in decreasing order (``nfeat < 0``: that fraction of N).

The checkpoint ``MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric_retrieval_trainingfree.pth`` is a
``torch.save`` dict ``{'model': the head's state_dict, 'args': argparse.Namespace}``; its keys are
``prewhiten.{m,p}``, ``projector.<i>.{weight,bias}`` and ``postwhiten.{m,p}``, and ``args`` carries
``prewhiten``, ``hdims`` (sizes joined by ``_``), ``residual``, ``postwhiten``, ``featweights``,
``nfeat`` and ``nclusters``. The codebook sits beside it: the file name's last ``_``-separated part
replaced by ``codebook.pkl`` (see :mod:`gtsam_mamd.prior.mast3r.codebook`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from torch import nn

from gtsam_mamd.errors import CheckpointError
from gtsam_mamd.prior.mast3r.checkpoint import checkpoint_arg, read_pth_dict, state_dict_problems
from gtsam_mamd.prior.mast3r.codebook import codebook_size, load_codebook

RETRIEVAL_CHECKPOINT_NAME = "MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric_retrieval_trainingfree.pth"


@dataclass(frozen=True)
class RetrievalHeadConfig:
    """Architecture of the head: token dimension C, projector sizes, whitening stages, tokens kept."""

    dim: int = 1024
    hdims: tuple[int, ...] = ()
    residual: bool = False
    prewhiten: bool = True
    postwhiten: bool = False
    nfeat: float = 300

    def __post_init__(self):
        if self.residual and (not self.hdims or self.hdims[-1] != self.dim):
            raise ValueError(f"residual=True needs hdims ending in the token dimension {self.dim}, got {self.hdims}")
        if self.postwhiten and not self.hdims:
            raise ValueError("postwhiten needs a projector (non-empty hdims)")
        if not (self.nfeat >= 1 or -1 <= self.nfeat < 0):
            raise ValueError(f"nfeat={self.nfeat}: a token count >= 1, or a fraction in [-1, 0)")

    @property
    def out_dim(self) -> int:
        """Dimension of the retrieval descriptors: the projector's output, else C."""
        return self.hdims[-1] if self.hdims else self.dim

    def tokens_kept(self, n: int) -> int:
        """How many of n tokens the head keeps."""
        keep = int(-self.nfeat * n) if self.nfeat < 0 else int(self.nfeat)
        return max(1, min(keep, n))


class Whitening(nn.Module):
    """``y = (x - m) p`` in float64 with m (1, d) and p (d, d); returns the input's dtype."""

    def __init__(self, dim: int):
        super().__init__()
        self.m = nn.Parameter(torch.zeros(1, dim, dtype=torch.float64), requires_grad=False)
        self.p = nn.Parameter(torch.eye(dim, dtype=torch.float64), requires_grad=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x.to(torch.float64) - self.m) @ self.p).to(x.dtype)


def _projector(dim: int, hdims: tuple[int, ...]) -> nn.Module:
    if not hdims:
        return nn.Identity()
    layers: list[nn.Module] = []
    d = dim
    for h in hdims[:-1]:
        layers += [nn.Linear(d, h), nn.LayerNorm(h), nn.GELU()]
        d = h
    layers.append(nn.Linear(d, hdims[-1]))
    return nn.Sequential(*layers)


class RetrievalHead(nn.Module):
    """The training-free retrieval head (module docstring); module names match the checkpoint's keys."""

    def __init__(self, config: RetrievalHeadConfig = RetrievalHeadConfig()):
        super().__init__()
        self.config = config
        self.prewhiten = Whitening(config.dim) if config.prewhiten else nn.Identity()
        self.projector = _projector(config.dim, config.hdims)
        self.postwhiten = Whitening(config.out_dim) if config.postwhiten else nn.Identity()

    @torch.no_grad()
    def forward(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Retrieval descriptors (T, out_dim) float32 of encoder tokens (N, C), and their (T,) rows in ``feat``.

        Rows are in decreasing order of attention; autocast is off (the whitening runs in float64).
        """
        if feat.ndim != 2 or feat.shape[1] != self.config.dim:
            raise ValueError(f"feat: expected (N, {self.config.dim}) encoder tokens, got {tuple(feat.shape)}")
        device_type = feat.device.type if torch.amp.is_autocast_available(feat.device.type) else "cpu"
        with torch.autocast(device_type=device_type, enabled=False):
            y = self.prewhiten(feat.float())
            z = self.projector(y)
            if self.config.residual:
                z = z + y
            attention = z.norm(dim=-1)
            out = self.postwhiten(z)
            rows = attention.topk(self.config.tokens_kept(len(attention))).indices
            return out[rows].float(), rows


def config_from_args(args: Any, dim: int) -> RetrievalHeadConfig:
    """The head's architecture from a checkpoint's ``args``, for encoder tokens of dimension ``dim``.

    Raises:
        ValueError: an argument this implementation does not reproduce, naming it.
    """
    featweights = checkpoint_arg(args, "featweights", "l2norm")
    if featweights != "l2norm":
        raise ValueError(f"featweights={featweights!r}, but only 'l2norm' attention is implemented")
    hdims_arg = checkpoint_arg(args, "hdims", "")
    try:
        if isinstance(hdims_arg, str):
            hdims = tuple(int(h) for h in hdims_arg.split("_")) if hdims_arg else ()
        else:
            hdims = tuple(int(h) for h in hdims_arg)
    except (TypeError, ValueError):
        raise ValueError(f"hdims={hdims_arg!r}: expected sizes joined by '_', e.g. '1024_1024'") from None
    nfeat = checkpoint_arg(args, "nfeat", 300)
    if isinstance(nfeat, bool) or not isinstance(nfeat, (int, float)):
        raise ValueError(f"nfeat={nfeat!r}: expected a number")
    return RetrievalHeadConfig(dim=dim, hdims=hdims, residual=bool(checkpoint_arg(args, "residual", False)),
                               prewhiten=checkpoint_arg(args, "prewhiten") is not None,
                               postwhiten=checkpoint_arg(args, "postwhiten") is not None, nfeat=nfeat)


def codebook_path(checkpoint: Path) -> Path:
    """Where the codebook of a retrieval checkpoint sits: its name's last ``_`` part -> ``codebook.pkl``."""
    stem = checkpoint.name.split("_")
    return checkpoint.with_name("_".join(stem[:-1] + ["codebook.pkl"]) if len(stem) > 1 else "codebook.pkl")


@dataclass
class RetrievalModel:
    """A loaded retrieval head, its codebook centroids (K, out_dim) float32 and the files they came from."""

    head: RetrievalHead
    centroids: np.ndarray
    checkpoint: Path
    codebook: Path

    def describe(self) -> str:
        c = self.head.config
        return (f"MASt3R retrieval head {self.checkpoint.name} (nfeat {c.nfeat}, {c.out_dim}-d descriptors) and "
                f"codebook {self.codebook.name} ({len(self.centroids)} words)")


def load_retrieval(path: str | os.PathLike, dim: int, device: Optional[torch.device | str] = None) -> RetrievalModel:
    """Load the retrieval head for encoder tokens of dimension ``dim`` and the codebook beside it.

    Raises:
        CheckpointError: a missing file, not a retrieval checkpoint, another architecture, backbone
            weights in the file, or a codebook that is missing, unsafe or of another dimension.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise CheckpointError(f"{path}: no such retrieval checkpoint file")
    ckpt = read_pth_dict(path, "MASt3R retrieval")
    state = ckpt["model"]
    backbone = sorted(k for k in state if k.startswith("backbone."))
    if backbone:
        raise CheckpointError(f"{path}: the retrieval checkpoint carries backbone weights ({backbone[0]}, ...); "
                              "only a head trained on the frozen MASt3R encoder is supported")
    try:
        config = config_from_args(ckpt["args"], dim)
    except ValueError as exc:
        raise CheckpointError(f"{path}: unexpected retrieval head: {exc}") from None
    with torch.device("meta"):
        head = RetrievalHead(config)
    problems = state_dict_problems(head.state_dict(), state)
    if problems:
        raise CheckpointError(f"{path}: weights do not match the retrieval head in its arguments: " + "; ".join(problems))
    head.load_state_dict(state, strict=True, assign=True)
    for module in (head.prewhiten, head.postwhiten):
        if isinstance(module, Whitening):
            module.m.data, module.p.data = module.m.data.double(), module.p.data.double()
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    head = head.to(device).eval()
    book = codebook_path(path)
    centroids = load_codebook(book)
    if centroids.shape[1] != config.out_dim:
        raise CheckpointError(f"{book}: codebook words are {centroids.shape[1]}-d, but the retrieval head "
                              f"{path.name} gives {config.out_dim}-d descriptors")
    nclusters = codebook_size(checkpoint_arg(ckpt["args"], "nclusters"))
    if nclusters is not None and nclusters != len(centroids):
        raise CheckpointError(f"{book}: {len(centroids)} codebook words, but {path.name} says nclusters={nclusters}")
    return RetrievalModel(head=head, centroids=centroids, checkpoint=path, codebook=book)
