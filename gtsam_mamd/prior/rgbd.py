"""The ``rgbd`` prior: pointmaps from a depth sensor instead of a network.

For RGB-D data the frame's own measured depth replaces MASt3R's pointmaps, with no network:

- ``X_ii`` is the back-projection of frame i's depth by its (network-resolution) camera;
- ``X_ji`` is frame j's back-projected depth moved into camera i by the relative pose ``T_ij``
  (``p_i = T_ij p_j``). The tracker passes its current guess and re-calls :meth:`RGBDPrior.pair`
  after every pose update, so the dense matches are re-associated as in projective ICP;
- without a guess (loop edges, relocalisation, the server's inter-agent edges) the pair is first
  registered with SIFT features matched across the two images and a RANSAC SE(3) alignment of
  their measured 3D points (:func:`factors.align.ransac_umeyama`; SE(3) because depth is metric).
  When registration fails, the prediction is flagged by minimal confidences so that it matches
  nothing (every match confidence stays below ``Q_conf``), never by an exception.

**Why SIFT rather than ORB.** SIFT's difference-of-Gaussian keypoints are localised to sub-pixel
accuracy in scale space, which is what the 3D-3D alignment needs (ORB's FAST corners are integer
pixels on a 1.2x pyramid); they hold up on the soft, JPEG-compressed colour of real RGB-D sensors;
and their 128-d float descriptors (as RootSIFT) feed the cosine-kernel retrieval index directly,
where unpacked ORB bits are far less discriminative. SIFT costs about 0.1 s per 512x336 image on one
CPU core, paid once per *encoded* frame (keyframes, relocalisation probes): tracking with a pose
guess never computes features.

**Depth-noise model and confidences.** A valid depth z (metres, ``min_depth < z < max_depth``) has
the axial noise of structured-light / time-of-flight sensors, ``sigma_z(z) = a + b z^2``
(``a = 1 mm``, ``b = 2 mm/m^2``: 3 mm at 1 m, 19 mm at 3 m). The confidences are scaled like
MASt3R's (``C >= 1``; matches need ``Q > Q_conf = 1.5``, the PLY export ``C > 1.5``):

- valid pixels: ``C = Q = C_floor + (C_max - C_floor) a / sigma_z(z)``, from ``C_max = 10`` near the
  sensor down towards ``C_floor = 3`` at range, always well above the thresholds;
- depth discontinuities (the depth range over the valid 3x3 neighbours exceeds ``edge_rel z``),
  where depth mixes foreground and background: ``C = C_edge = 1.2``, ``Q = Q_edge = 0.2``;
- invalid pixels (0, NaN, out of range): ``C = 1``, ``Q = Q_invalid = 0.1``, the point placed
  :data:`FAR_DEPTH` along its ray so that no NaN or inf ever leaves the prior.

A match's confidence is the geometric mean ``sqrt(Q_a Q_b)`` of its two pixels, so
``Q_edge C_max < Q_conf^2`` guarantees that no match touching an edge or a hole is ever used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np
import open3d as o3d
import torch

from factors import sim3
from factors.align import ransac_umeyama
from gtsam_mamd.config import FAR_DEPTH, DenseAlignParams, DepthNoise, RegistrationParams
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import DataError
from gtsam_mamd.prior.base import Encoding, PairPrediction, PointmapPrior, PriorCapabilities

#: Dimension of the SIFT descriptors.
SIFT_DIM = 128
#: Period (pixels) of the projective descriptors; their score falls monotonically out to half of it.
DESC_PERIOD = 64.0
#: The arrays of an encoding: what ``pair`` needs from a frame rebuilt from a submap.
ENCODING_ARRAYS = ("depth", "keypoints", "descriptors", "points")


@dataclass
class Registration:
    """A successful feature registration of the pair (i, j).

    Attributes:
        T_ij: (4, 4) float64 SE(3), camera j in camera i (``p_i = T_ij p_j``).
        matches: putative feature matches.
        inliers: RANSAC inliers among them.
        rmse: inlier RMSE, metres.
    """

    T_ij: np.ndarray
    matches: int
    inliers: int
    rmse: float


@dataclass
class DepthView:
    """One frame's measured pointmap on the prior's device.

    Attributes:
        X: (H, W, 3) float32 points in the frame's camera, metres (holes at ``FAR_DEPTH``).
        C: (H, W) float32 point confidence (>= 1).
        Q: (H, W) float32 match confidence (> 0).
    """

    X: torch.Tensor
    C: torch.Tensor
    Q: torch.Tensor


def _name(frame: Frame) -> str:
    return frame.source or f"frame {frame.index}"


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """(M, 128) SIFT descriptors as float32 RootSIFT: L1-normalised, square-rooted, so unit L2."""
    d = np.asarray(descriptors, dtype=np.float32)
    return np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12))


def mutual_ratio_matches(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours of two unit-norm descriptor sets that pass Lowe's ratio test.

    Args:
        desc_a: (A, d), desc_b: (B, d) unit-norm float32 descriptors, B >= 2.

    Returns:
        indices (K,) into a and (K,) into b of the matches.
    """
    d2 = np.maximum(2.0 - 2.0 * desc_a @ desc_b.T, 0.0)  # squared distances of unit vectors
    nn = np.argmin(d2, axis=1)
    two = np.partition(d2, 1, axis=1)[:, :2]
    ia = np.arange(len(desc_a))
    keep = (np.argmin(d2, axis=0)[nn] == ia) & (two[:, 0] < ratio ** 2 * two[:, 1])
    return ia[keep], nn[keep]


def projective_descriptors(X: torch.Tensor, camera: Camera) -> torch.Tensor:
    """(H, W, 4) unit descriptors of points (H, W, 3) in a camera: where they project in its image.

    ``[cos wu, sin wu, cos wv, sin wv] / sqrt(2)`` with ``w = 2 pi / DESC_PERIOD`` at the point's
    pixel ``(u, v)``, so two descriptors score ``(cos w du + cos w dv) / 2``: symmetric and
    decreasing in ``|du|, |dv|`` out to ``DESC_PERIOD / 2`` pixels. Matching refinement therefore
    moves each match to the frame pixel *nearest* to where the predicted point projects; the
    projective matcher alone floors its sub-pixel result, a systematic half-pixel bias that a
    metric prior's exact predictions would otherwise carry into every pose. Points at or behind
    the camera get the descriptor of a far-off pixel (finite, matching nothing nearby).
    """
    z = X[..., 2].clamp_min(1e-6)
    u = (camera.fx * X[..., 0] / z + camera.cx).clamp(-1e4, 1e4)
    v = (camera.fy * X[..., 1] / z + camera.cy).clamp(-1e4, 1e4)
    w = 2.0 * np.pi / DESC_PERIOD
    return torch.stack((torch.cos(w * u), torch.sin(w * u), torch.cos(w * v), torch.sin(w * v)), -1) / np.sqrt(2.0)


class RGBDPrior(PointmapPrior):
    """Pointmaps from measured depth (see the module docstring).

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
        self.Q_conf = float(Q_conf)
        self.registration = registration
        self.dense = dense
        self.seed = int(seed)
        self._sift = cv2.SIFT_create(registration.max_features, contrastThreshold=registration.contrast_threshold)
        #: the last feature registration, ``((frame_i, frame_j), result)``: the tracker's rounds re-ask for it
        self._last_registration: Optional[tuple[tuple[Frame, Frame], Optional[Registration]]] = None
        self._odometry = o3d.pipelines.odometry.OdometryOption(
            iteration_number_per_pyramid_level=o3d.utility.IntVector(list(dense.iterations)),
            depth_diff_max=dense.depth_diff_max, depth_min=noise.min_depth, depth_max=noise.max_depth)

    # ------------------------------------------------------------------ depth
    def _depth(self, frame: Frame) -> np.ndarray:
        """The frame's (H, W) float32 depth (from its encoding when rebuilt from a submap)."""
        if frame.encoding is not None and "depth" in frame.encoding.arrays:
            depth = frame.encoding.arrays["depth"]
        elif frame.depth is not None:
            depth = frame.depth
        else:
            raise DataError(f"{_name(frame)}: the rgbd prior needs depth, but this frame has none; "
                            "use an RGB-D sequence or --prior mast3r")
        depth = np.asarray(depth)
        if depth.shape != tuple(frame.shape) or depth.dtype.kind not in "fiu":
            raise DataError(f"{_name(frame)}: depth of shape {depth.shape} and dtype {depth.dtype} does not fit the "
                            f"{frame.shape[1]}x{frame.shape[0]} image (expected a float (H, W) map in metres)")
        return depth.astype(np.float32, copy=False)

    def _masks(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(z, valid, edge)``: depth with holes at FAR_DEPTH, the validity and discontinuity masks (H, W)."""
        nz = self.noise
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(depth) & (depth > nz.min_depth) & (depth < nz.max_depth)
        z = np.where(valid, depth, np.float32(FAR_DEPTH)).astype(np.float32)
        kernel = np.ones((3, 3), np.uint8)
        # the depth range over each pixel's *valid* 3x3 neighbours: holes (e.g. the one-pixel cracks
        # that reprojecting a sensor's depth leaves) do not make their neighbours edges
        z_max = cv2.dilate(np.where(valid, z, np.float32(0.0)), kernel)
        z_min = cv2.erode(z, kernel)
        edge = valid & (z_max - z_min > nz.edge_rel * z)
        return z, valid, edge

    def view(self, frame: Frame) -> DepthView:
        """The frame's measured pointmap ``X`` (its camera's back-projection) with ``C`` and ``Q``."""
        nz = self.noise
        z, valid, edge = self._masks(self._depth(frame))
        X = frame.camera.backproject(z)
        C = (nz.C_floor + (nz.C_max - nz.C_floor) * nz.a / nz.sigma(z.astype(np.float64))).astype(np.float32)
        Q = np.where(valid, np.where(edge, nz.Q_edge, C), nz.Q_invalid).astype(np.float32)
        C = np.where(valid, np.where(edge, nz.C_edge, C), 1.0).astype(np.float32)
        dev = self.device
        return DepthView(torch.from_numpy(X).to(dev), torch.from_numpy(C).to(dev), torch.from_numpy(Q).to(dev))

    # ------------------------------------------------------------------ encoding
    def _encode(self, frame: Frame) -> Encoding:
        depth = self._depth(frame)
        rgb = np.asarray(frame.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise DataError(f"{_name(frame)}: the rgbd prior needs an (H, W, 3) uint8 image, got {rgb.dtype} "
                            f"{rgb.shape}")
        keypoints, descriptors = self._sift.detectAndCompute(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), None)
        if descriptors is None or not keypoints:
            uv = np.zeros((0, 2), np.float32)
            desc = np.zeros((0, SIFT_DIM), np.uint8)
        else:
            order = np.argsort([-k.response for k in keypoints], kind="stable")
            uv = np.array([keypoints[k].pt for k in order], dtype=np.float32).reshape(-1, 2)
            desc = np.clip(np.rint(descriptors[order]), 0, 255).astype(np.uint8)
        retrieval = root_sift(desc[:self.registration.retrieval_tokens]) if len(desc) else \
            np.zeros((1, SIFT_DIM), np.float32)
        z, valid, edge = self._masks(depth)
        u = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, depth.shape[1] - 1)
        v = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, depth.shape[0] - 1)
        ok = valid[v, u] & ~edge[v, u]
        uv = uv[ok]
        cam = frame.camera
        zk = z[v[ok], u[ok]].astype(np.float32)  # a keypoint's point: its sub-pixel ray at its pixel's depth
        points = np.stack([(uv[:, 0] - cam.cx) / cam.fx * zk, (uv[:, 1] - cam.cy) / cam.fy * zk, zk],
                          -1).astype(np.float32).reshape(-1, 3)
        arrays = {"depth": depth, "keypoints": uv, "descriptors": desc[ok], "points": points}
        return self.encoding_from_arrays(arrays, retrieval)

    def encoding_from_arrays(self, arrays: dict[str, np.ndarray], retrieval: np.ndarray) -> Encoding:
        """Rebuild (and check) an encoding: ``depth`` (H, W) float32 metres, ``keypoints`` (M, 2)
        float32 pixels (u, v), ``descriptors`` (M, 128) uint8 SIFT, ``points`` (M, 3) float32 in the
        camera; ``retrieval`` (T, 128) float32 RootSIFT."""
        for key in ENCODING_ARRAYS:
            if key not in arrays:
                raise DataError(f"rgbd encoding: missing array '{key}' (has {', '.join(sorted(arrays)) or 'none'})")
        depth, kp, desc, pts = (np.asarray(arrays[k]) for k in ENCODING_ARRAYS)
        m = len(kp)
        if depth.ndim != 2 or kp.shape != (m, 2) or desc.shape != (m, SIFT_DIM) or pts.shape != (m, 3):
            raise DataError(f"rgbd encoding: inconsistent arrays: depth {depth.shape}, keypoints {kp.shape}, "
                            f"descriptors {desc.shape}, points {pts.shape} (expected (H, W), (M, 2), "
                            f"(M, {SIFT_DIM}), (M, 3))")
        retrieval = np.asarray(retrieval, dtype=np.float32)
        if retrieval.ndim != 2 or retrieval.shape[1] != SIFT_DIM or len(retrieval) < 1:
            raise DataError(f"rgbd encoding: retrieval descriptors must be (T >= 1, {SIFT_DIM}), got {retrieval.shape}")
        arrays = {"depth": depth.astype(np.float32, copy=False), "keypoints": kp.astype(np.float32, copy=False),
                  "descriptors": desc.astype(np.uint8, copy=False), "points": pts.astype(np.float32, copy=False)}
        return Encoding(arrays=arrays, retrieval=retrieval)

    # ------------------------------------------------------------------ registration
    def register(self, frame_i: Frame, frame_j: Frame) -> Optional[Registration]:
        """Camera j in camera i from SIFT matches and RANSAC on their 3D points; None when it fails."""
        last = self._last_registration
        if last is not None and last[0][0] is frame_i and last[0][1] is frame_j:
            return last[1]
        reg = self._register(frame_i, frame_j)
        self._last_registration = ((frame_i, frame_j), reg)
        return reg

    def _register(self, frame_i: Frame, frame_j: Frame) -> Optional[Registration]:
        a_i = self.encode(frame_i).arrays
        a_j = self.encode(frame_j).arrays
        p = self.registration
        if len(a_i["points"]) < 3 or len(a_j["points"]) < 3:
            return None
        m_i, m_j = mutual_ratio_matches(root_sift(a_i["descriptors"]), root_sift(a_j["descriptors"]), p.ratio)
        if len(m_i) < max(p.min_inliers, 3):
            return None
        P_i = a_i["points"][m_i].astype(np.float64)
        P_j = a_j["points"][m_j].astype(np.float64)
        res = ransac_umeyama(P_j, P_i, p.inlier_rel, with_scale=False, iterations=p.iterations,
                             min_inliers=p.min_inliers, seed=self.seed, relative_threshold=True)
        if res is None or int(res.inliers.sum()) < p.min_inliers:
            return None
        spread = np.linalg.svd(P_i[res.inliers] - P_i[res.inliers].mean(axis=0), compute_uv=False)
        if spread[1] / np.sqrt(res.inliers.sum()) < p.min_spread:
            return None
        return Registration(res.T, len(m_i), int(res.inliers.sum()), res.rmse)

    def refine(self, frame_i: Frame, frame_j: Frame, T_ij: np.ndarray) -> Optional[np.ndarray]:
        """Dense RGB-D alignment of camera j in camera i from the guess ``T_ij`` (4, 4).

        Open3D's multi-scale odometry (photometric + depth terms, Gauss-Newton on SE(3)); the guess's
        scale, if any, is dropped. Returns the refined (4, 4) SE(3), or None when the two frames'
        cameras differ or fewer than ``dense.min_overlap`` of j's valid pixels correspond.
        """
        if frame_i.camera != frame_j.camera:
            return None
        cam = frame_i.camera
        intrinsic = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
        R, t, _ = sim3.decompose(np.asarray(T_ij, dtype=np.float64))
        init = sim3.make(R, t)
        images = []
        for frame in (frame_j, frame_i):  # Open3D aligns source (j) to target (i): p_i = T p_j
            z, valid, _ = self._masks(self._depth(frame))
            depth = np.ascontiguousarray(np.where(valid, z, 0.0), dtype=np.float32)
            images.append(o3d.geometry.RGBDImage.create_from_color_and_depth(
                o3d.geometry.Image(np.ascontiguousarray(frame.rgb)), o3d.geometry.Image(depth), depth_scale=1.0,
                depth_trunc=self.noise.max_depth, convert_rgb_to_intensity=True))
            if frame is frame_j:
                n_valid = int(valid.sum())
        ok, T, info = o3d.pipelines.odometry.compute_rgbd_odometry(
            images[0], images[1], intrinsic, init, o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(),
            self._odometry)
        # the information matrix's translation block counts the correspondences at the final pose
        if not ok or n_valid == 0 or float(np.asarray(info)[5, 5]) < self.dense.min_overlap * n_valid:
            return None
        return np.asarray(T, dtype=np.float64)

    def consistency(self, frame_i: Frame, frame_j: Frame, T_ij: np.ndarray) -> float:
        """Fraction of frame j's valid pixels that frame i confirms at the pose ``T_ij`` (4, 4).

        A pixel of j is confirmed when its point, moved into camera i, projects inside i's image
        onto a valid, non-edge depth within ``dense.consistency_rel`` of its own depth (and at
        least three sigma of the depth noise), with an intensity within ``dense.consistency_gray``
        (on [0, 1]) of i's after a global gain (the ratio of the two frames' median intensities
        there, for auto-exposure). The photometric test rejects the poses that slide along a
        plane, which depth alone accepts.
        """
        nz, p = self.noise, self.dense
        z_i, valid_i, edge_i = self._masks(self._depth(frame_i))
        z_j, valid_j, _ = self._masks(self._depth(frame_j))
        n_valid = int(valid_j.sum())
        if n_valid == 0:
            return 0.0
        cam = frame_i.camera
        vj, uj = np.nonzero(valid_j)
        X = frame_j.camera.backproject(z_j)[vj, uj].astype(np.float64)
        T = np.asarray(T_ij, dtype=np.float64)
        Y = X @ T[:3, :3].T + T[:3, 3]
        z = Y[:, 2]
        front = z > nz.min_depth
        zc = np.where(front, z, 1.0)
        u = np.rint(cam.fx * Y[:, 0] / zc + cam.cx).astype(np.int64)
        v = np.rint(cam.fy * Y[:, 1] / zc + cam.cy).astype(np.int64)
        inside = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        u, v, z, k = u[inside], v[inside], z[inside], np.nonzero(inside)[0]
        ok = valid_i[v, u] & ~edge_i[v, u]
        tol = np.maximum(p.consistency_rel * z, 3.0 * nz.sigma(z))
        ok &= np.abs(z_i[v, u] - z) < tol
        if not ok.any():
            return 0.0
        g_i = cv2.cvtColor(np.asarray(frame_i.rgb), cv2.COLOR_RGB2GRAY)[v[ok], u[ok]].astype(np.float64) / 255.0
        g_j = cv2.cvtColor(np.asarray(frame_j.rgb), cv2.COLOR_RGB2GRAY)[vj[k[ok]], uj[k[ok]]].astype(np.float64) / 255.0
        gain = np.median(g_i) / max(float(np.median(g_j)), 1e-3)  # auto-exposure changes the brightness
        return float((np.abs(g_i - gain * g_j) < p.consistency_gray).sum()) / n_valid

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
        return v.X, v.C

    def _predict(self, v_i: DepthView, v_j: DepthView, T_ij: Optional[np.ndarray], camera_i: Camera
                 ) -> PairPrediction:
        """The pair (i, j) in camera i; ``T_ij`` None: registration failed, so nothing may match."""
        D_ii = projective_descriptors(v_i.X, camera_i)
        if T_ij is None:
            return PairPrediction(v_i.X, v_i.C, D_ii, v_i.Q, v_j.X, torch.ones_like(v_j.C), D_ii,
                                       torch.full_like(v_j.Q, self.noise.Q_invalid))
        X_ji = sim3.act(T_ij, v_j.X)
        return PairPrediction(v_i.X, v_i.C, D_ii, v_i.Q, X_ji, v_j.C, projective_descriptors(X_ji, camera_i),
                                   v_j.Q, T_ij=T_ij)

    def pair(self, frame_i: Frame, frame_j: Frame, T_ij: Optional[np.ndarray] = None) -> PairPrediction:
        T = self.relative_pose(frame_i, frame_j, T_ij)
        return self._predict(self.view(frame_i), self.view(frame_j), T, frame_i.camera)

    def pairs_symmetric(self, pairs: Sequence[tuple[Frame, Frame]],
                        T_ij: Optional[Sequence[Optional[np.ndarray]]] = None
                        ) -> list[tuple[PairPrediction, PairPrediction]]:
        """Both orders of each pair from one pose (one registration) and one view per frame."""
        guesses = list(T_ij) if T_ij is not None else [None] * len(pairs)
        out = []
        for (fi, fj), T in zip(pairs, guesses):
            T = self.relative_pose(fi, fj, T)
            v_i, v_j = self.view(fi), self.view(fj)
            out.append((self._predict(v_i, v_j, T, fi.camera),
                        self._predict(v_j, v_i, None if T is None else sim3.inverse(T), fj.camera)))
        return out
