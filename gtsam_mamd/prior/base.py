"""The pointmap-prior interface: the only view of a prior that the frontend, agent and server have.

A prior turns network-resolution frames into pointmaps. Every tensor it returns is a torch
tensor on the prior's device, shaped (H, W, ...) at the frame's resolution, and expressed in
the camera of the *first* frame of the call (``X_ji`` is frame j's points in camera i).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import torch

from factors import sim3
from gtsam_mamd.config import DepthNoise
from gtsam_mamd.data.frame import Frame


@dataclass(frozen=True)
class PriorCapabilities:
    """What a prior provides.

    Attributes:
        descriptors: ``D``/``Q`` are real local descriptors, so matching refines with them.
        needs_pose_guess: ``pair`` uses the caller's relative-pose guess (the ``rgbd`` prior).
        simulated: outputs are fabricated from ground truth (the ``simulated`` test prior).
        metric: pointmaps are in metres (depth sensor), not up to an unknown per-pair scale.
        depth_noise: the per-pixel axial depth noise ``sigma_z(z)`` (metres) that a measuring prior
            declares (the ``rgbd`` prior's sensor model); the residual model then whitens every
            distance / log-depth row by it (:class:`~gtsam_mamd.frontend.residual.ResidualModel`).
            None: the configuration's fixed ``sigma_dist`` / ``sigma_depth`` (MASt3R's weak ones).
    """

    descriptors: bool
    needs_pose_guess: bool
    simulated: bool = False
    metric: bool = False
    depth_noise: Optional[DepthNoise] = None


@dataclass
class Encoding:
    """A frame's per-frame network state, computed once and cached on the frame.

    Attributes:
        arrays: prior-specific arrays that ``pair``/``mono`` need (e.g. MASt3R encoder tokens),
            stored in submaps so that the server can decode pairs without the original images.
        retrieval: (T, d) float32 local descriptors for the retrieval index.
        retrieval_rows: ``(name, rows)`` when ``retrieval`` is ``arrays[name][rows]`` (MASt3R's
            retrieval tokens are encoder tokens): submaps then store the (T,) rows, not a copy.
    """

    arrays: dict[str, np.ndarray]
    retrieval: np.ndarray
    retrieval_rows: Optional[tuple[str, np.ndarray]] = None
    tensors: dict[str, torch.Tensor] = field(default_factory=dict, repr=False)


@dataclass
class PairPrediction:
    """The prior's output for an ordered pair (i, j), all in camera i.

    Shapes: ``X_*`` (H, W, 3) metres (or prior units), ``C_*`` (H, W) >= 1,
    ``D_*`` (H, W, d) unit-norm or None, ``Q_*`` (H, W) > 0. ``T_ij`` is the (4, 4) pose of camera j
    in camera i that placed ``X_ji``, for priors that place it by a pose (``rgbd``); None otherwise.
    """

    X_ii: torch.Tensor
    C_ii: torch.Tensor
    D_ii: Optional[torch.Tensor]
    Q_ii: torch.Tensor
    X_ji: torch.Tensor
    C_ji: torch.Tensor
    D_ji: Optional[torch.Tensor]
    Q_ji: torch.Tensor
    simulated: bool = False
    T_ij: Optional[np.ndarray] = None


class PointmapPrior(ABC):
    """Base class of the ``mast3r``, ``rgbd`` and ``simulated`` priors."""

    name: str = "prior"
    capabilities: PriorCapabilities
    #: Retrieval score below which a keyframe is not a loop candidate (``retrieval.min_thresh: null``):
    #: token descriptors of unrelated views score ~0.03 and of overlapping views > 0.15 (bench/retrieval.py).
    retrieval_min_score: float = 0.1
    #: The retrieval its ``Encoding.retrieval`` descriptors are made for (gtsam_mamd/prior/retrieval.py):
    #: ``"asmk"`` when the prior carries MASt3R's retrieval head and codebook, else ``"trainingfree-fallback"``.
    retrieval_method: str = "trainingfree-fallback"
    #: The ``retrieval.Codebook`` of the ``asmk`` method; None for the fallback.
    retrieval_codebook = None

    def __init__(self, device: Optional[torch.device | str] = None):
        if device is None:
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)

    def fixes_scale(self, setting: Optional[bool] = None) -> bool:
        """Whether poses are solved in SE(3) (scale held at 1): ``setting`` (the config's
        ``fix_scale``) when given, else whether the prior is metric."""
        return self.capabilities.metric if setting is None else bool(setting)

    def retrieval_threshold(self, setting: Optional[float] = None) -> float:
        """The retrieval score below which a keyframe is no candidate: ``setting`` (the config's
        ``retrieval.min_thresh`` or ``server.min_score``) when given, else :attr:`retrieval_min_score`."""
        return self.retrieval_min_score if setting is None else float(setting)

    def encode(self, frame: Frame) -> Encoding:
        """The frame's encoding, computed on first use and cached on ``frame.encoding``."""
        if frame.encoding is None:
            frame.encoding = self._encode(frame)
        return frame.encoding

    @abstractmethod
    def _encode(self, frame: Frame) -> Encoding:
        """Compute the encoding of a network-resolution frame."""

    @abstractmethod
    def mono(self, frame: Frame) -> tuple[torch.Tensor, torch.Tensor]:
        """Single-view prediction ``(X_ii (H, W, 3), C_ii (H, W))`` in the frame's camera."""

    @abstractmethod
    def pair(self, frame_i: Frame, frame_j: Frame, T_ij: Optional[np.ndarray] = None) -> PairPrediction:
        """Asymmetric prediction for the ordered pair (i, j), in camera i.

        Args:
            T_ij: optional (4, 4) Sim(3) guess of camera j in camera i (``p_i = T_ij p_j``); used
                only by priors whose ``capabilities.needs_pose_guess`` is true.
        """

    def pairs_symmetric(self, pairs: Sequence[tuple[Frame, Frame]],
                        T_ij: Optional[Sequence[Optional[np.ndarray]]] = None
                        ) -> list[tuple[PairPrediction, PairPrediction]]:
        """Both orders ``(pair(i, j), pair(j, i))`` of each pair, batched where the prior can.

        Args:
            pairs: (frame_i, frame_j) pairs.
            T_ij: optional per-pair (4, 4) guesses of camera j in camera i (None entries: no guess),
                used only by priors that need a pose guess.
        """
        guesses = list(T_ij) if T_ij is not None else [None] * len(pairs)
        out = []
        for (fi, fj), T in zip(pairs, guesses):
            T_inv = None if T is None else sim3.inverse(np.asarray(T, dtype=np.float64))
            out.append((self.pair(fi, fj, T), self.pair(fj, fi, T_inv)))
        return out

    def encoding_from_arrays(self, arrays: dict[str, np.ndarray], retrieval: np.ndarray) -> Encoding:
        """Rebuild an encoding read back from a submap."""
        return Encoding(arrays=dict(arrays), retrieval=retrieval)
