"""The ``rgbd`` prior itself: pointmaps from measured depth, the pair's pose chosen among the guess, its
dense refinement and the feature registration (see :mod:`gtsam_mamd.prior.rgbd`)."""

from __future__ import annotations

from dataclasses import replace
from typing import Optional, Sequence

import cv2
import numpy as np
import torch

from factors import sim3
from gtsam_mamd.config import DenseAlignParams, DepthNoise, RegistrationParams
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.prior.base import Encoding, PairPrediction, PointmapPrior, PriorCapabilities
from gtsam_mamd.prior.rgbd.depth import DepthView, projective_descriptors
from gtsam_mamd.prior.rgbd.measured import Measured, MeasuredCache
from gtsam_mamd.prior.rgbd.odometry import consistency, dense_refine, odometry_option
from gtsam_mamd.prior.rgbd.registration import Registration, checked_encoding, register_encodings, sift_encoding


class RGBDPrior(PointmapPrior):
    """Pointmaps from measured depth (see :mod:`gtsam_mamd.prior.rgbd`).

    Args:
        device: torch device of the outputs.
        noise: the depth-noise model and confidence scale.
        registration: the feature registration used when a pair comes without a pose guess.
        dense: the dense alignment that refines every guess.
        seed: RANSAC seed, so registrations are reproducible.
        Q_conf: the downstream match threshold the confidences are checked against
            (:meth:`DepthNoise.check`; ``tracking.Q_conf`` and ``local_opt.Q_conf`` of the run).
    """

    name = "rgbd"
    capabilities = PriorCapabilities(descriptors=True, needs_pose_guess=True, simulated=False, metric=True)
    #: RootSIFT scores unrelated views at ~0.16 (bench/retrieval.py), higher than encoder tokens.
    retrieval_min_score = 0.2

    def __init__(self, device: Optional[torch.device | str] = None, noise: DepthNoise = DepthNoise(),
                 registration: RegistrationParams = RegistrationParams(),
                 dense: DenseAlignParams = DenseAlignParams(), seed: int = 0, Q_conf: float = 1.5):
        super().__init__(device)
        noise.check(Q_conf)
        self.noise = noise
        self.capabilities = replace(type(self).capabilities, depth_noise=noise)
        self.Q_conf = float(Q_conf)
        self.registration = registration
        self.dense = dense
        self.seed = int(seed)
        self._sift = cv2.SIFT_create(registration.max_features, contrastThreshold=registration.contrast_threshold)
        #: the last feature registration, ``((frame_i, frame_j), result)``: the tracker's rounds re-ask for it
        self._last_registration: Optional[tuple[tuple[Frame, Frame], Optional[Registration]]] = None
        self._odometry = odometry_option(noise, dense)
        self._measured = MeasuredCache(noise, self.device)

    def measured(self, frame: Frame) -> Measured:
        """The frame's measurements (depth masks, points, grey levels, Open3D image), computed once per frame."""
        return self._measured.get(frame)

    def view(self, frame: Frame) -> DepthView:
        """The frame's measured pointmap ``X`` (its camera's back-projection) with ``C`` and ``Q`` (shared
        tensors of the frame's cached measurements: not to be written to)."""
        return self.measured(frame).view

    # ------------------------------------------------------------------ encoding
    def _encode(self, frame: Frame) -> Encoding:
        return sift_encoding(self._sift, frame, self.noise, self.registration.retrieval_tokens)

    def encoding_from_arrays(self, arrays: dict[str, np.ndarray], retrieval: np.ndarray) -> Encoding:
        """Rebuild (and check) an encoding (see :func:`~gtsam_mamd.prior.rgbd.registration.checked_encoding`)."""
        return checked_encoding(arrays, retrieval)

    # ------------------------------------------------------------------ registration
    def register(self, frame_i: Frame, frame_j: Frame) -> Optional[Registration]:
        """Camera j in camera i from SIFT matches and RANSAC on their 3D points; None when it fails."""
        last = self._last_registration
        if last is not None and last[0][0] is frame_i and last[0][1] is frame_j:
            return last[1]
        reg = register_encodings(self.encode(frame_i).arrays, self.encode(frame_j).arrays, self.registration,
                                 self.seed)
        self._last_registration = ((frame_i, frame_j), reg)
        return reg

    def refine(self, frame_i: Frame, frame_j: Frame, T_ij: np.ndarray) -> Optional[np.ndarray]:
        """Dense RGB-D alignment of camera j in camera i from the guess ``T_ij`` (4, 4), or None
        (see :func:`~gtsam_mamd.prior.rgbd.odometry.dense_refine`); None also when the two frames' cameras differ."""
        if frame_i.camera != frame_j.camera:
            return None
        return dense_refine(self.measured(frame_i), self.measured(frame_j), frame_i.camera, T_ij, self.dense,
                            self._odometry)

    def consistency(self, frame_i: Frame, frame_j: Frame, T_ij: np.ndarray) -> float:
        """Fraction of frame j's valid pixels that frame i confirms at the pose ``T_ij`` (4, 4)
        (see :func:`~gtsam_mamd.prior.rgbd.odometry.consistency`)."""
        return consistency(self.measured(frame_i), self.measured(frame_j), frame_i.camera, T_ij, self.noise,
                           self.dense)

    def relative_pose(self, frame_i: Frame, frame_j: Frame, T_ij: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
        """The (4, 4) pose of camera j in camera i that :meth:`pair` uses, or None (no pose found).

        Pose hypotheses, each scored by :meth:`consistency`: the guess and its dense refinement;
        when there is no guess or neither reaches ``dense.good_consistency`` (large motion lets the
        dense alignment converge to a wrong minimum), also the feature registration and its
        refinement. The best score must reach ``dense.min_consistency``; a dense refinement within
        ``dense.refined_margin`` (relative) of it is preferred, because the score only separates
        wrong poses from right ones, not millimetres.
        """
        hyps: list[tuple[float, bool, np.ndarray]] = []  # (score, refined, pose)
        if T_ij is not None:
            T = np.asarray(T_ij, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError(f"rgbd prior: T_ij must be a finite (4, 4) pose, got shape {T.shape}")
            R, t, _ = sim3.decompose(T)
            hyps += self._scored(frame_i, frame_j, sim3.make(R, t))
        if max((h[0] for h in hyps), default=-1.0) < self.dense.good_consistency:
            reg = self.register(frame_i, frame_j)
            if reg is not None:
                hyps += self._scored(frame_i, frame_j, reg.T_ij)
        best = max((h[0] for h in hyps), default=-1.0)
        if best < self.dense.min_consistency:
            return None
        close = [h for h in hyps if h[0] >= (1.0 - self.dense.refined_margin) * best]
        return max(close, key=lambda h: (h[1], h[0]))[2]

    def _scored(self, frame_i: Frame, frame_j: Frame, T_ij: np.ndarray) -> list[tuple[float, bool, np.ndarray]]:
        """``(consistency, refined, pose)`` of a rigid pose hypothesis and of its dense refinement."""
        out = [(self.consistency(frame_i, frame_j, T_ij), False, T_ij)]
        refined = self.refine(frame_i, frame_j, T_ij)
        if refined is not None:
            out.append((self.consistency(frame_i, frame_j, refined), True, refined))
        return out

    # ------------------------------------------------------------------ predictions
    def mono(self, frame: Frame) -> tuple[torch.Tensor, torch.Tensor]:
        v = self.view(frame)
        return v.X.clone(), v.C.clone()

    def _predict(self, m_i: Measured, m_j: Measured, T_ij: Optional[np.ndarray], camera_i: Camera
                 ) -> PairPrediction:
        """The pair (i, j) in camera i from the two frames' measurements (fresh tensors, never the cached
        ones); ``T_ij`` None: registration failed, so nothing may match."""
        v_i, v_j = m_i.view, m_j.view
        X_ii, C_ii, D_ii, Q_ii = v_i.X.clone(), v_i.C.clone(), m_i.D.clone(), v_i.Q.clone()
        if T_ij is None:
            return PairPrediction(X_ii, C_ii, D_ii, Q_ii, v_j.X.clone(), torch.ones_like(v_j.C), D_ii.clone(),
                                  torch.full_like(v_j.Q, self.noise.Q_invalid))
        X_ji = sim3.act(T_ij, v_j.X)
        return PairPrediction(X_ii, C_ii, D_ii, Q_ii, X_ji, v_j.C.clone(), projective_descriptors(X_ji, camera_i),
                              v_j.Q.clone(), T_ij=T_ij)

    def pair(self, frame_i: Frame, frame_j: Frame, T_ij: Optional[np.ndarray] = None) -> PairPrediction:
        T = self.relative_pose(frame_i, frame_j, T_ij)
        return self._predict(self.measured(frame_i), self.measured(frame_j), T, frame_i.camera)

    def pairs_symmetric(self, pairs: Sequence[tuple[Frame, Frame]],
                        T_ij: Optional[Sequence[Optional[np.ndarray]]] = None
                        ) -> list[tuple[PairPrediction, PairPrediction]]:
        """Both orders of each pair from one pose (one registration) and one view per frame."""
        guesses = list(T_ij) if T_ij is not None else [None] * len(pairs)
        out = []
        for (fi, fj), T in zip(pairs, guesses):
            T = self.relative_pose(fi, fj, T)
            m_i, m_j = self.measured(fi), self.measured(fj)
            out.append((self._predict(m_i, m_j, T, fi.camera),
                        self._predict(m_j, m_i, None if T is None else sim3.inverse(T), fj.camera)))
        return out
