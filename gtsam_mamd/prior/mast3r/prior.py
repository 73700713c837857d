"""The ``mast3r`` pointmap prior: our MASt3R network behind the ``PointmapPrior`` interface.

Frames reach the prior at network resolution (H, W multiples of 16, e.g. 512x384). Each frame is
encoded once; the encoding holds the encoder tokens (float16 for submaps, float32 on the device
for decoding) and a subset of them for retrieval. Outputs follow ``PairPrediction``: every map is
(H, W[, 3 | 24]) float32 on the prior's device, in the camera of the first frame of the call.
"""

from __future__ import annotations

import os
from typing import Optional, Sequence

import numpy as np
import torch

from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import CheckpointError, DataError
from gtsam_mamd.prior.base import Encoding, PairPrediction, PointmapPrior, PriorCapabilities
from gtsam_mamd.prior.mast3r.checkpoint import CHECKPOINT_NAME, load_mast3r
from gtsam_mamd.prior.mast3r.heads import ViewOutput
from gtsam_mamd.prior.mast3r.model import Mast3r
from gtsam_mamd.prior.mast3r.retrieval import RetrievalModel, load_retrieval
from retrieval import Codebook

CHECKPOINT_ENV = "MAST3R_CHECKPOINT"
RETRIEVAL_CHECKPOINT_ENV = "MAST3R_RETRIEVAL_CHECKPOINT"


def resolve_checkpoint(checkpoint: Optional[str | os.PathLike]) -> str:
    """The checkpoint path from the argument, else ``$MAST3R_CHECKPOINT``.

    Raises:
        CheckpointError: neither is set.
    """
    path = checkpoint if checkpoint is not None else os.environ.get(CHECKPOINT_ENV) or None
    if path is None:
        raise CheckpointError(f"no MASt3R checkpoint given: pass --checkpoint PATH or set {CHECKPOINT_ENV} "
                              f"to the path of {CHECKPOINT_NAME}")
    return os.fspath(path)


def normalise_rgb(rgb: np.ndarray, device: torch.device) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (1, 3, H, W) float32 in [-1, 1], as ``(x / 255 - 0.5) / 0.5``."""
    img = torch.from_numpy(np.ascontiguousarray(rgb)).to(device).permute(2, 0, 1)[None].float() / 255.0
    return (img - 0.5) / 0.5


def _prediction(first: ViewOutput, second: ViewOutput, b: int) -> PairPrediction:
    return PairPrediction(X_ii=first.X[b], C_ii=first.C[b], D_ii=first.D[b], Q_ii=first.Q[b],
                          X_ji=second.X[b], C_ji=second.C[b], D_ji=second.D[b], Q_ji=second.Q[b])


#: Encoder tokens per keyframe kept for the fallback retrieval (largest L2 norm first).
RETRIEVAL_TOKENS = 300


class Mast3rPrior(PointmapPrior):
    """MASt3R pointmaps, confidences and 24-d descriptors.

    Args:
        checkpoint: the official ``.pth`` (or Hugging Face directory); defaults to ``$MAST3R_CHECKPOINT``.
        device: defaults to CUDA when available, else CPU.
        model: an already built network (e.g. shared by several agents); ``checkpoint`` is then unused.
        precision: encoder/decoder precision, see ``Mast3r`` (default ``"auto"``: float32 with TF32
            matmuls on CUDA as MASt3R-SLAM, float32 on CPU; a shared ``model`` keeps its own unless
            this is given).
        retrieval_tokens: for the ``trainingfree-fallback`` retrieval, how many encoder tokens, largest
            L2 norm first, go to ``Encoding.retrieval`` (None: all of them).
        batch_size: pairs per batched decode in ``pairs_symmetric`` (each pair decodes two orders).
        retrieval_checkpoint: MASt3R's retrieval head (``..._retrieval_trainingfree.pth``, its codebook
            beside it): ``Encoding.retrieval`` is then the head's output on the encoder tokens and the
            retrieval method is ``asmk``. None: the fallback (raw encoder tokens).
        retrieval: an already loaded retrieval head and codebook (shared); ``retrieval_checkpoint`` is then unused.
    """

    name = "mast3r"
    capabilities = PriorCapabilities(descriptors=True, needs_pose_guess=False)

    def __init__(self, checkpoint: Optional[str | os.PathLike] = None, device: Optional[torch.device | str] = None,
                 *, model: Optional[Mast3r] = None, precision: Optional[str] = None,
                 retrieval_tokens: Optional[int] = RETRIEVAL_TOKENS, batch_size: int = 4,
                 retrieval_checkpoint: Optional[str | os.PathLike] = None, retrieval: Optional[RetrievalModel] = None):
        if model is not None and device is None:
            device = model.device
        super().__init__(device)
        if model is None:
            model = load_mast3r(resolve_checkpoint(checkpoint), self.device, precision or "auto")
        else:
            model = model.to(self.device).eval()
            if precision is not None:
                model.precision = precision
        if retrieval_tokens is not None and retrieval_tokens < 1:
            raise ValueError(f"retrieval_tokens={retrieval_tokens}: must be positive or None")
        if batch_size < 1:
            raise ValueError(f"batch_size={batch_size}: must be positive")
        self.model = model
        self.retrieval_tokens = retrieval_tokens
        self.batch_size = batch_size
        if retrieval is None and retrieval_checkpoint is not None:
            retrieval = load_retrieval(retrieval_checkpoint, model.config.enc_embed_dim, self.device)
        elif retrieval is not None:
            retrieval.head.to(self.device)
        self.retrieval = retrieval
        self._codebook = None

    @property
    def retrieval_method(self) -> str:
        return "trainingfree-fallback" if self.retrieval is None else "asmk"

    @property
    def retrieval_codebook(self) -> Optional[Codebook]:
        """The ``retrieval.Codebook`` (FAISS index over the words) of the loaded retrieval model, built once."""
        if self.retrieval is not None and self._codebook is None:
            self._codebook = Codebook(self.retrieval.centroids)
        return self._codebook

    def _check_frame(self, frame: Frame) -> None:
        rgb = frame.rgb
        p = self.model.config.patch_size
        where = frame.source or f"frame {frame.index}"
        if not (isinstance(rgb, np.ndarray) and rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8):
            raise DataError(f"{where}: MASt3R needs an (H, W, 3) uint8 RGB image, got "
                            f"{getattr(rgb, 'shape', None)} {getattr(rgb, 'dtype', type(rgb).__name__)}")
        H, W = rgb.shape[:2]
        if H % p or W % p or H == 0 or W == 0:
            raise DataError(f"{where}: image is {W}x{H} (WxH); MASt3R needs both sides to be multiples of {p} "
                            "(resize and crop frames to the network size first)")

    def _encode(self, frame: Frame) -> Encoding:
        self._check_frame(frame)
        feat = self.model.encode(normalise_rgb(frame.rgb, self.device))[0]
        if self.retrieval is not None:
            tokens, _ = self.retrieval.head(feat)
            return Encoding(arrays={"feat": feat.half().cpu().numpy()}, retrieval=tokens.cpu().numpy(),
                            tensors={"feat": feat})
        rows = self._retrieval_rows(feat)
        return Encoding(arrays={"feat": feat.half().cpu().numpy()}, retrieval=feat[rows].float().cpu().numpy(),
                        retrieval_rows=("feat", rows.cpu().numpy().astype(np.int32)), tensors={"feat": feat})

    def _retrieval_rows(self, feat: torch.Tensor) -> torch.Tensor:
        """(T,) rows of the ``retrieval_tokens`` tokens with the largest L2 norm, largest first."""
        k = feat.shape[0] if self.retrieval_tokens is None else min(self.retrieval_tokens, feat.shape[0])
        return feat.norm(dim=-1).topk(k).indices

    def encoding_from_arrays(self, arrays: dict[str, np.ndarray], retrieval: np.ndarray) -> Encoding:
        feat = arrays.get("feat")
        dim = self.model.config.enc_embed_dim
        if not isinstance(feat, np.ndarray) or feat.ndim != 2 or feat.shape[1] != dim:
            raise DataError(f"MASt3R encoding: expected arrays['feat'] of shape (N, {dim}), got "
                            f"{getattr(feat, 'shape', None) if feat is not None else 'no such array'}")
        tensor = torch.from_numpy(np.ascontiguousarray(feat)).to(self.device, torch.float32)
        return Encoding(arrays=dict(arrays), retrieval=retrieval, tensors={"feat": tensor})

    def _feat(self, frame: Frame) -> torch.Tensor:
        """(N, C_enc) float32 device tokens of the frame, checked against its image size."""
        enc = self.encode(frame)
        if "feat" not in enc.tensors:
            enc.tensors.update(self.encoding_from_arrays(enc.arrays, enc.retrieval).tensors)
        feat = enc.tensors["feat"]
        H, W = frame.shape
        p = self.model.config.patch_size
        if feat.shape[0] != (H // p) * (W // p):
            raise DataError(f"{frame.source or f'frame {frame.index}'}: cached encoding has {feat.shape[0]} "
                            f"tokens, but a {W}x{H} image has {(H // p) * (W // p)}")
        return feat

    @staticmethod
    def _pair_shape(frame_i: Frame, frame_j: Frame) -> tuple[int, int]:
        if frame_i.shape != frame_j.shape:
            raise DataError(f"frames {frame_i.index} and {frame_j.index} differ in size "
                            f"({frame_i.shape} vs {frame_j.shape}); MASt3R pairs need one network size")
        return tuple(frame_i.shape)

    def mono(self, frame: Frame) -> tuple[torch.Tensor, torch.Tensor]:
        X, C = self.model.mono(self._feat(frame)[None], frame.shape)
        return X[0], C[0]

    def pair(self, frame_i: Frame, frame_j: Frame, T_ij: Optional[np.ndarray] = None) -> PairPrediction:
        shape = self._pair_shape(frame_i, frame_j)
        out_i, out_j = self.model.decode(self._feat(frame_i)[None], self._feat(frame_j)[None], shape)
        return _prediction(out_i, out_j, 0)

    def pairs_symmetric(self, pairs: Sequence[tuple[Frame, Frame]],
                        T_ij: Optional[Sequence[Optional[np.ndarray]]] = None
                        ) -> list[tuple[PairPrediction, PairPrediction]]:
        """``(pair(i, j), pair(j, i))`` per pair, decoded ``batch_size`` pairs (both orders) at a time.

        Pairs of different image sizes are batched separately; ``T_ij`` is unused (no pose guess).
        """
        results: list[Optional[tuple[PairPrediction, PairPrediction]]] = [None] * len(pairs)
        by_shape: dict[tuple[int, int], list[int]] = {}
        for n, (fi, fj) in enumerate(pairs):
            by_shape.setdefault(self._pair_shape(fi, fj), []).append(n)
        for shape, members in by_shape.items():
            for start in range(0, len(members), self.batch_size):
                chunk = members[start:start + self.batch_size]
                feat_i = torch.stack([self._feat(pairs[n][0]) for n in chunk])
                feat_j = torch.stack([self._feat(pairs[n][1]) for n in chunk])
                ii, ji, jj, ij = self.model.decode_symmetric(feat_i, feat_j, shape)
                for b, n in enumerate(chunk):
                    results[n] = (_prediction(ii, ji, b), _prediction(jj, ij, b))
        return results
