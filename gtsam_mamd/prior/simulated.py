"""The ``simulated`` prior: what an ideal pointmap network would output, fabricated from ground truth.

A **test tool** for synthetic data, never a default on real data: it needs each frame's
ground-truth depth and camera-to-world pose (the synthetic renderer provides both), and every
prediction it returns is flagged ``simulated``. It exercises the scale-ambiguous Sim(3) path of
the system end to end on the CPU, with a seeded noise model of MASt3R's outputs:

- **depth noise**: multiplicative, per pixel;
- **per-pair scale error**: both pointmaps of a pair share one random scale ``exp(N(0, scale_sigma))``
  (MASt3R's pairs are each up to scale), so consecutive pairs disagree in scale;
- **confidences** ``C`` and ``Q`` that fall with depth and at depth discontinuities;
- **gross outliers**: a fraction of pixels moved along their ray by a random factor;
- **descriptors** that identify surface points: random Fourier features of the pixel's
  ground-truth world point, plus noise, so that matching refinement and retrieval work as with a
  real network.

Noise is a deterministic function of the pair and the seed, so runs are reproducible. A frame is
known by its depth and timestamp (:func:`frame_uid`), never by its file's path, so the same
data gives the same noise wherever it lies.
"""

from __future__ import annotations

import zlib
from collections import OrderedDict
from typing import Optional

import numpy as np
import torch

from factors import sim3
from gtsam_mamd.config import FAR_DEPTH, SimulatedNoise
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import DataError
from gtsam_mamd.prior.base import Encoding, PairPrediction, PointmapPrior, PriorCapabilities


#: Bytes of noise-free descriptors :class:`SimulatedPrior` keeps (the most recently used frames'):
#: 2.4 MB per frame at 128x96, so about a hundred frames.
SURFACE_CACHE_BYTES = 256_000_000


def frame_uid(frame: Frame, depth: np.ndarray) -> int:
    """A 32-bit identity of ``frame`` from its timestamp [s] and its (H, W) float32 ``depth`` [m].

    Not from the colours: a JPEG decoder may round them otherwise on another machine, and the
    noise must not change with them."""
    return zlib.crc32(np.ascontiguousarray(depth).tobytes(), zlib.crc32(f"{frame.timestamp:.6f}".encode()))


class SimulatedPrior(PointmapPrior):
    """Fabricated MASt3R-like outputs from ground-truth depth and poses (see the module docstring).

    Args:
        device: torch device of the outputs.
        seed: seed of every random draw.
        noise: the error model.
    """

    name = "simulated"
    capabilities = PriorCapabilities(descriptors=True, needs_pose_guess=False, simulated=True, metric=False)

    def __init__(self, device: Optional[torch.device | str] = None, seed: int = 0,
                 noise: SimulatedNoise = SimulatedNoise()):
        super().__init__(device)
        self.seed = int(seed)
        self.noise = noise
        self._surface: OrderedDict[tuple[int, bytes], np.ndarray] = OrderedDict()
        rng = np.random.default_rng(self.seed)
        self._desc_B = rng.normal(size=(3, noise.desc_dim)) / noise.desc_length
        self._desc_b = rng.uniform(0, 2 * np.pi, noise.desc_dim)
        self._ret_B = rng.normal(size=(3, noise.retrieval_dim)) / noise.retrieval_length
        self._ret_b = rng.uniform(0, 2 * np.pi, noise.retrieval_dim)

    # ------------------------------------------------------------------ encoding
    def _encode(self, frame: Frame) -> Encoding:
        if frame.depth is None or frame.T_wc_gt is None:
            raise DataError(f"{frame.source or f'frame {frame.index}'}: the simulated prior needs ground-truth depth "
                            "and poses (synthetic data from `gtsam-mamd synth`); use --prior rgbd or mast3r")
        depth = np.asarray(frame.depth, dtype=np.float32)
        uid = frame_uid(frame, depth)
        arrays = {"depth": depth, "T_wc_gt": np.asarray(frame.T_wc_gt, dtype=np.float64),
                  "uid": np.array([uid], dtype=np.int64)}
        return self.encoding_from_arrays(arrays, self._retrieval_tokens(depth, frame.camera.K, arrays["T_wc_gt"], uid))

    def encoding_from_arrays(self, arrays: dict[str, np.ndarray], retrieval: np.ndarray) -> Encoding:
        for key in ("depth", "T_wc_gt", "uid"):
            if key not in arrays:
                raise DataError(f"simulated encoding: missing array '{key}'")
        return Encoding(arrays=dict(arrays), retrieval=retrieval)

    def _retrieval_tokens(self, depth: np.ndarray, K: np.ndarray, T_wc: np.ndarray, uid: int) -> np.ndarray:
        """(T, retrieval_dim) float32: one token per 16x16 patch, features of its world centre."""
        H, W = depth.shape
        p = 16
        vs, us = np.mgrid[p // 2:H:p, p // 2:W:p]
        z = depth[vs, us].astype(np.float64)
        ok = np.isfinite(z) & (z > 0)
        X = np.stack([(us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z], -1)[ok]
        Xw = sim3.act(T_wc, X)
        rng = np.random.default_rng([self.seed, uid, 7])
        tok = np.cos(Xw @ self._ret_B + self._ret_b) + rng.normal(size=(len(Xw), self.noise.retrieval_dim)) * 0.1
        if len(tok) == 0:
            tok = rng.normal(size=(1, self.noise.retrieval_dim))
        return tok.astype(np.float32)

    # ------------------------------------------------------------------ predictions
    def _descriptors(self, frame: Frame) -> np.ndarray:
        """(H, W, desc_dim) float64 noise-free descriptors of the frame's true surface points, made
        once per frame and kept within :data:`SURFACE_CACHE_BYTES`."""
        enc = self.encode(frame)
        key = (int(enc.arrays["uid"][0]), frame.camera.K.tobytes())
        if key in self._surface:
            self._surface.move_to_end(key)
            return self._surface[key]
        depth = enc.arrays["depth"].astype(np.float64)
        K = frame.camera.K
        H, W = depth.shape
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        X_w_true = sim3.act(enc.arrays["T_wc_gt"], np.stack([(u - K[0, 2]) / K[0, 0] * depth,
                                                             (v - K[1, 2]) / K[1, 1] * depth, depth], -1))
        D = np.cos(np.nan_to_num(X_w_true) @ self._desc_B + self._desc_b)
        self._surface[key] = D
        while len(self._surface) > 1 and sum(a.nbytes for a in self._surface.values()) > SURFACE_CACHE_BYTES:
            self._surface.popitem(last=False)
        return D

    def _view(self, frame: Frame, T_ci_wc: np.ndarray, scale: float, rng: np.random.Generator,
              descriptors: bool = True):
        """One view's (X, C, D, Q) in the camera with world-to-camera ``T_ci_wc`` (numpy float64);
        D is None without ``descriptors`` (the draws before it are the same either way)."""
        enc = self.encode(frame)
        depth = enc.arrays["depth"].astype(np.float64)
        T_wc = enc.arrays["T_wc_gt"]
        K = frame.camera.K
        H, W = depth.shape
        nz = self.noise
        valid = np.isfinite(depth) & (depth > 0)
        z = np.where(valid, depth, FAR_DEPTH)
        z = z * (1.0 + nz.depth_noise * rng.standard_normal((H, W)))
        outlier = rng.random((H, W)) < nz.outlier_frac
        z = np.where(outlier, z * np.exp(rng.uniform(-0.7, 0.7, (H, W))), z)
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        X_c = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
        X = scale * sim3.act(T_ci_wc @ T_wc, X_c)
        gy, gx = np.gradient(np.where(valid, depth, FAR_DEPTH))
        edge = np.hypot(gx, gy) / np.maximum(z, 1e-3) > 0.05
        C = 1.0 + 4.0 * np.exp(-z / 4.0) * (1.0 + 0.1 * rng.standard_normal((H, W)))
        C = np.where(edge, 1.2, C)
        C = np.where(valid, np.maximum(C, 1.05), 1.01)
        Q = np.where(valid & ~edge, C, 0.5)
        dev = self.device
        X_t, C_t, Q_t = (torch.tensor(a, dtype=torch.float32, device=dev) for a in (X, C, Q))
        if not descriptors:
            return X_t, C_t, None, Q_t
        D = self._descriptors(frame)
        D = D + nz.desc_noise * rng.standard_normal(D.shape)
        D /= np.linalg.norm(D, axis=-1, keepdims=True)
        return X_t, C_t, torch.tensor(D, dtype=torch.float32, device=dev), Q_t

    def _rng(self, frame_i: Frame, frame_j: Frame, view: int) -> np.random.Generator:
        ui = int(self.encode(frame_i).arrays["uid"][0])
        uj = int(self.encode(frame_j).arrays["uid"][0])
        return np.random.default_rng([self.seed, ui, uj, view])

    def _pair_scale(self, frame_i: Frame, frame_j: Frame) -> float:
        return float(np.exp(self.noise.scale_sigma * self._rng(frame_i, frame_j, 0).standard_normal()))

    def mono(self, frame: Frame) -> tuple[torch.Tensor, torch.Tensor]:
        T_cw = sim3.inverse(self.encode(frame).arrays["T_wc_gt"])
        X, C, _, _ = self._view(frame, T_cw, self._pair_scale(frame, frame), self._rng(frame, frame, 1),
                                descriptors=False)
        return X, C

    def pair(self, frame_i: Frame, frame_j: Frame, T_ij: Optional[np.ndarray] = None) -> PairPrediction:
        T_cw = sim3.inverse(self.encode(frame_i).arrays["T_wc_gt"])
        s = self._pair_scale(frame_i, frame_j)
        X_ii, C_ii, D_ii, Q_ii = self._view(frame_i, T_cw, s, self._rng(frame_i, frame_j, 1))
        X_ji, C_ji, D_ji, Q_ji = self._view(frame_j, T_cw, s, self._rng(frame_i, frame_j, 2))
        return PairPrediction(X_ii, C_ii, D_ii, Q_ii, X_ji, C_ji, D_ji, Q_ji, simulated=True)
