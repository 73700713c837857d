"""Keyframe-graph edges: symmetric prior decoding and two-way projective matching (spec §7.3).

An edge (i, j) is computed once: the prior decodes (i, j) and (j, i), the matcher matches both
directions from the identity, and the edge stores for every pixel of j the matched pixel of i
(and vice versa) with its validity and confidence. The residuals are re-evaluated on the
keyframes' current fused pointmaps at every solve, but the matches are never recomputed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch

from gtsam_mamd.config import MatchingConfig
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.matching import match
from gtsam_mamd.kinds import EdgeKind
from gtsam_mamd.prior.base import PairPrediction, PointmapPrior


@dataclass
class Edge:
    """Two-way dense matches between keyframes i and j (node ids of the graph).

    Attributes:
        i, j: node ids (an agent's keyframe ids, or the server's global ids).
        idx_i2j: (H_j*W_j,) int32, for every pixel of j the matched pixel of i.
        valid_j: (H_j*W_j,) bool, the match is geometrically valid and ``Q_j > Q_conf``.
        Q_j: (H_j*W_j,) float32 match confidence ``sqrt(Q_ii[idx_i2j] Q_ji)``; float32, not float16,
            because MASt3R's confidences are unbounded and the most confident matches would
            overflow float16's 65504 to inf (and be dropped as non-finite by the factors).
        idx_j2i, valid_i, Q_i: the same from i's pixels into j.
        kind: what the edge connects.
    """

    i: int
    j: int
    idx_i2j: torch.Tensor
    valid_j: torch.Tensor
    Q_j: torch.Tensor
    idx_j2i: torch.Tensor
    valid_i: torch.Tensor
    Q_i: torch.Tensor
    kind: EdgeKind = EdgeKind.SEQUENTIAL

    @property
    def match_fracs(self) -> tuple[float, float]:
        """Fractions of valid matches (of j's pixels, of i's pixels)."""
        return float(self.valid_j.float().mean()), float(self.valid_i.float().mean())

    @property
    def match_frac(self) -> float:
        """The acceptance statistic ``min`` over both directions."""
        return min(self.match_fracs)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """CPU numpy arrays for storage (submaps)."""
        return {"idx_i2j": self.idx_i2j.cpu().numpy(), "valid_j": self.valid_j.cpu().numpy(),
                "Q_j": self.Q_j.cpu().numpy(), "idx_j2i": self.idx_j2i.cpu().numpy(),
                "valid_i": self.valid_i.cpu().numpy(), "Q_i": self.Q_i.cpu().numpy()}


def _directions(pred_ij: PairPrediction, pred_ji: PairPrediction):
    """Per direction: (X11, X21, D11, D21, Q11, Q21) for matching j into i, then i into j."""
    return [(pred_ij.X_ii, pred_ij.X_ji, pred_ij.D_ii, pred_ij.D_ji, pred_ij.Q_ii, pred_ij.Q_ji),
            (pred_ji.X_ii, pred_ji.X_ji, pred_ji.D_ii, pred_ji.D_ji, pred_ji.Q_ii, pred_ji.Q_ji)]


def match_pairs(prior: PointmapPrior, pairs: Sequence[tuple[Keyframe, Keyframe]], Q_conf: float,
                matching: MatchingConfig, guesses: Optional[Sequence[Optional[np.ndarray]]] = None,
                kinds: Optional[Sequence[EdgeKind]] = None, batch: int = 8) -> list[Edge]:
    """Decode and match keyframe pairs in batches.

    Args:
        pairs: (keyframe i, keyframe j) pairs; their ``id`` become the edge's node ids.
        Q_conf: minimum match confidence of a valid match.
        guesses: optional per-pair (4, 4) guesses of camera j in camera i, for priors that need one.
        kinds: per-pair edge kind (default sequential).
        batch: pairs decoded and matched per batch.

    Returns:
        one :class:`Edge` per pair, in order (acceptance is the caller's decision).
    """
    guesses = list(guesses) if guesses is not None else [None] * len(pairs)
    kinds = list(kinds) if kinds is not None else [EdgeKind.SEQUENTIAL] * len(pairs)
    edges: list[Edge] = []
    for start in range(0, len(pairs), batch):
        chunk = pairs[start:start + batch]
        preds = prior.pairs_symmetric([(ki.frame, kj.frame) for ki, kj in chunk], guesses[start:start + batch])
        for (ki, kj), (p_ij, p_ji), kind in zip(chunk, preds, kinds[start:start + batch]):
            dirs = _directions(p_ij, p_ji)
            same_shape = dirs[0][0].shape == dirs[1][0].shape
            results = _match_directions(dirs, matching) if same_shape else \
                [_match_directions([d], matching)[0] for d in dirs]
            (idx_i2j, vm_j, Q_j), (idx_j2i, vm_i, Q_i) = results
            edges.append(Edge(ki.id, kj.id, idx_i2j.int(), vm_j & (Q_j > Q_conf), Q_j.float(),
                              idx_j2i.int(), vm_i & (Q_i > Q_conf), Q_i.float(), kind))
    return edges


def _match_directions(dirs, matching: MatchingConfig) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Match the directions (all of one image size) in one batch; (idx, valid, q) per direction."""
    X11 = torch.stack([d[0] for d in dirs])
    X21 = torch.stack([d[1] for d in dirs])
    has_desc = all(d[2] is not None and d[3] is not None for d in dirs)
    D11 = torch.stack([d[2] for d in dirs]) if has_desc else None
    D21 = torch.stack([d[3] for d in dirs]) if has_desc else None
    res = match(X11, X21, D11, D21, None, matching)
    out = []
    for b, d in enumerate(dirs):
        idx = res.idx[b]
        q = torch.sqrt(d[4].reshape(-1)[idx] * d[5].reshape(-1))
        out.append((idx, res.valid[b], q))
    return out
