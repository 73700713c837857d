"""Confidence-weighted fusion of tracked frames into a keyframe's canonical pointmap (spec §5)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import get_args

import torch

from gtsam_mamd.config import FilteringMode

FILTERING_MODES: tuple[str, ...] = get_args(FilteringMode)


def _to_spherical(X: torch.Tensor) -> torch.Tensor:
    r = torch.linalg.norm(X, dim=-1)
    phi = torch.atan2(X[..., 1], X[..., 0])
    theta = torch.acos((X[..., 2] / r.clamp_min(1e-12)).clamp(-1.0, 1.0))
    return torch.stack([r, phi, theta], dim=-1)


def _from_spherical(S: torch.Tensor) -> torch.Tensor:
    r, phi, theta = S.unbind(-1)
    return torch.stack([r * torch.sin(theta) * torch.cos(phi), r * torch.sin(theta) * torch.sin(phi),
                        r * torch.cos(theta)], dim=-1)


@dataclass
class CanonicalPointmap:
    """A keyframe's fused pointmap in its own camera frame.

    Attributes:
        X: (H, W, 3) fused points ``X~`` in the keyframe's camera.
        C_sum: (H, W) summed point confidences.
        N: number of fused observations (``C_mean = C_sum / N``).
        score: the stored score of ``best_score`` mode (median confidence of the kept map).
    """

    X: torch.Tensor
    C_sum: torch.Tensor
    N: int = 1
    score: float = 0.0

    @classmethod
    def first(cls, X: torch.Tensor, C: torch.Tensor) -> "CanonicalPointmap":
        """The state after the first observation: ``X~ = X``, ``C_sum = C``, ``N = 1``."""
        return cls(X=X.clone(), C_sum=C.clone(), N=1, score=float(C.median()))

    @property
    def C_mean(self) -> torch.Tensor:
        """(H, W) average confidence ``C_sum / N``, used for thresholds and graph validity."""
        return self.C_sum / self.N

    def update(self, X_new: torch.Tensor, C_new: torch.Tensor, mode: str = "weighted_pointmap") -> None:
        """Fuse one observation of the keyframe's points.

        Args:
            X_new: (H, W, 3) the keyframe's points predicted in a pair, moved into the keyframe's
                camera (``T_kf X_kf``).
            C_new: (H, W) their confidences.
            mode: one of :data:`FILTERING_MODES`; ``weighted_pointmap`` is
                ``X~ <- (C_sum X~ + C_new X_new) / (C_sum + C_new)``, ``C_sum += C_new``. The
                replacing modes keep ``C_mean`` equal to the confidence of the points they keep.
        """
        ok = torch.isfinite(X_new).all(-1) & torch.isfinite(C_new)
        C_new = torch.where(ok, C_new, torch.zeros_like(C_new))
        X_new = torch.where(ok[..., None], X_new, self.X)
        if mode == "weighted_pointmap":
            self.X = (self.C_sum[..., None] * self.X + C_new[..., None] * X_new) / (self.C_sum + C_new)[..., None]
            self.C_sum = self.C_sum + C_new
            self.N += 1
            return
        if mode == "weighted_spherical":
            S = self.C_sum[..., None] * _to_spherical(self.X) + C_new[..., None] * _to_spherical(X_new)
            self.X = _from_spherical(S / (self.C_sum + C_new)[..., None])
            self.C_sum = self.C_sum + C_new
            self.N += 1
            return
        kept_C = self.C_mean
        if mode == "recent":
            self.X, kept_C = X_new.clone(), C_new
        elif mode == "best_score":
            score = float(C_new.median())
            if score > self.score:
                self.X, kept_C, self.score = X_new.clone(), C_new, score
        elif mode == "indep_conf":
            better = C_new > kept_C
            self.X = torch.where(better[..., None], X_new, self.X)
            kept_C = torch.where(better, C_new, kept_C)
        elif mode != "first":
            raise ValueError(f"unknown filtering_mode '{mode}'; choose one of {', '.join(FILTERING_MODES)}")
        self.N += 1
        self.C_sum = kept_C * self.N
