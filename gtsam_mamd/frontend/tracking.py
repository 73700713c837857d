"""Frame-to-keyframe tracking (MASt3R-SLAM's ``tracker.py``): prior pair, projective matching, IRLS Sim(3), fusion.

One call of :meth:`FrameTracker.track` processes frame f against the current keyframe k:

1. the prior predicts the pair (f, k) in f's camera: ``X_ff, C_ff, D_ff, Q_ff`` and
   ``X_kf, C_kf, D_kf, Q_kf`` (the keyframe's points seen from f);
2. projective matching gives, for every keyframe pixel n, the frame pixel ``idx_f2k[n]``;
3. the match confidence is ``q_n = sqrt(Q_ff[idx_f2k[n]] Q_kf[n])``;
4. ``T_kf`` (frame camera in keyframe camera) minimises the run's residual
   (:class:`~gtsam_mamd.frontend.residual.ResidualModel`: ray + distance, or pixel + log-depth when
   calibrated) of ``X_ff[idx_f2k]`` against the keyframe's fused ``X~_k``, over SE(3) only when the
   scale is fixed (metric priors);
5. the keyframe's canonical map fuses ``T_kf X_kf`` with confidence ``C_kf``;
6. the keyframe rule decides whether f becomes the next keyframe.

:meth:`FrameTracker.best_reference` tracks a frame against several existing keyframes without
fusing and keeps the best one that reaches a given overlap (``tracking.keyframe_rule: reuse``, and
localising in a fixed map).

Priors whose cross-view prediction depends on the pose guess (``rgbd``) repeat 1-4 with the
updated pose, up to ``tracking.reassoc_iters`` times (projective ICP). When such a prior also
returns the pose it placed ``X_kf`` with (``pred.T_ij``, its own checked alignment), step 4 starts
from that pose; a solve that ends more than :data:`MAX_PRIOR_DEV_T` / :data:`MAX_PRIOR_DEV_R`
away from it (a runaway on badly conditioned matches) is replaced by it, and one that ends within
:data:`PRIOR_AGREE_TOL` of it needs no further round (the matches came from the same pose).
One round is the default (``tracking.reassoc_iters: 1``), because with such a prior a later round
adds nothing but cost (measured on ``holo_agent1`` at 256 px, docs/benchmarks.md): re-aligning
from the solved pose converges back to the first alignment (frame ATE 1.61 cm with one round and
with four, the trajectories within 2.1 mm), and placing the pair at the solved pose without
re-aligning drifts (1.63 cm; 5.6 mm against 0.7 mm on a synthetic frame with 1 % depth noise).

Why the solve is held near the prior's pose (measured, issue 28): such a prior's matches are made
*from* the pose (``X_kf`` is the keyframe's depth moved by it), so re-associating and solving is a
fixed-point iteration whose gain exceeds 1 with point-to-point rows (ray + distance): on the
synthetic room at 128x96, matches made at a pose 1.24 cm / 0.69 deg off give a solve 1.49 cm /
1.22 deg off (4.4 cm / 1.9 deg with the distance rows alone), while matches made at the true pose
give 3 mm / 0.09 deg (0.1 mm with the distance rows alone). On ``holo_agent1`` (256 px, the
sensor's noise in the distance rows) the clamp does not bind: frame ATE 1.61 cm with it and without
it (unclamped, later rounds placing the pair at the solved pose). Letting the pipeline's residual
make the pose needs matches that do not come from the pose (appearance) or rows that ignore the
association's tangential error (point-to-plane).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch

from factors import sim3
from gtsam_mamd.config import MatchingConfig, TrackingConfig
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.frontend.geometry import pixel_grid
from gtsam_mamd.frontend.keyframes import (Keyframe, choose_reference, is_new_keyframe, keyframe_fractions,
                                           keyframe_overlap)
from gtsam_mamd.frontend.matching import match
from gtsam_mamd.frontend.pose import pixel_residual_fn, ray_residual_fn, solve_pose
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.timing import StageTimer

#: A re-association round stops once the pose moves less than this (GTSAM tangent norm).
REASSOC_TOL = 1e-4
#: Largest translation (metres) and rotation (radians) of a tracking solve away from the prior's own pose.
MAX_PRIOR_DEV_T = 0.05
MAX_PRIOR_DEV_R = np.radians(3.0)
#: A solve this close (GTSAM tangent norm) to the prior's own pose ends the re-association rounds.
PRIOR_AGREE_TOL = 2e-3


@dataclass
class TrackResult:
    """Outcome of tracking one frame.

    Attributes:
        ok: the pose was estimated; False means tracking is lost (see ``reason``).
        reason: why tracking failed, or "" on success.
        T_wf: (4, 4) frame pose (camera-to-world); the guess when tracking failed.
        T_kf: (4, 4) frame camera in the keyframe camera.
        match_frac: fraction of keyframe pixels used in the optimisation.
        unique_frac: fraction of frame pixels matched by a valid match.
        new_keyframe: the keyframe rule asks for this frame to become a keyframe.
        X_ff, C_ff: (H, W, 3), (H, W) the frame's own pointmap (a new keyframe's initial map).
        idx_f2k: (H*W,) the refined matches, reused as the next frame's initialisation.
        iterations: Gauss-Newton iterations of the last round.
        damped: iterations of the last round solved with damping (an ill-conditioned system).
        overlap: the keyframe rule's ``min(match_frac_k, unique_frac)``.
        fusion: the keyframe's points seen from the frame, in the keyframe's camera (H, W, 3), and
            their confidences (H, W), until :meth:`FrameTracker.fuse` has fused them (then None).
    """

    ok: bool
    reason: str
    T_wf: np.ndarray
    T_kf: np.ndarray
    match_frac: float = 0.0
    unique_frac: float = 0.0
    new_keyframe: bool = False
    X_ff: Optional[torch.Tensor] = None
    C_ff: Optional[torch.Tensor] = None
    idx_f2k: Optional[torch.Tensor] = None
    iterations: int = 0
    damped: int = 0
    overlap: float = 0.0
    fusion: Optional[tuple[torch.Tensor, torch.Tensor]] = None


class FrameTracker:
    """Tracks frames against the current keyframe with a :class:`PointmapPrior` and the run's residual model."""

    def __init__(self, prior: PointmapPrior, tracking: TrackingConfig, matching: MatchingConfig,
                 model: ResidualModel, timer: Optional[StageTimer] = None):
        self.prior = prior
        self.cfg = tracking
        self.matching = matching
        self.model = model
        self.timer = timer or StageTimer()
        self.idx_init: Optional[torch.Tensor] = None

    def reset_matches(self) -> None:
        """Forget the previous matches (after a new keyframe or a relocalisation)."""
        self.idx_init = None

    def track(self, frame: Frame, keyframe: Keyframe, T_wf_guess: np.ndarray, fuse: bool = True) -> TrackResult:
        """Track ``frame`` against ``keyframe`` from the pose guess (both camera-to-world); with ``fuse``
        the keyframe's canonical map fuses the frame's prediction (else :meth:`fuse` may do it later)."""
        cfg = self.cfg
        T_kf = sim3.inverse(keyframe.T_wc) @ np.asarray(T_wf_guess, dtype=np.float64)
        rounds = max(1, cfg.reassoc_iters) if self.prior.capabilities.needs_pose_guess else 1
        H, W = frame.shape
        for _ in range(rounds):
            with self.timer.stage("prior"):
                pred = self.prior.pair(frame, keyframe.frame, T_ij=sim3.inverse(T_kf))
            T_start = T_kf if pred.T_ij is None else sim3.inverse(pred.T_ij)
            with self.timer.stage("matching"):
                res = match(pred.X_ii[None], pred.X_ji[None],
                            None if pred.D_ii is None else pred.D_ii[None],
                            None if pred.D_ji is None else pred.D_ji[None],
                            self.idx_init, self.matching)
            idx, valid_match = res.idx[0], res.valid[0]
            self.idx_init = res.idx
            with self.timer.stage("weights"):
                X_ff = self.model.points(pred.X_ii, frame.camera.K).reshape(-1, 3)
                q = torch.sqrt(pred.Q_ii.reshape(-1)[idx] * pred.Q_ji.reshape(-1))
                C_f = pred.C_ii.reshape(-1)[idx]
                C_k = keyframe.pointmap.C_mean.reshape(-1)
                valid_kf = valid_match & (q > cfg.Q_conf)
                valid_opt = valid_kf & (C_f > cfg.C_conf) & (C_k > cfg.C_conf)
                match_frac = float(valid_opt.float().mean())
            if match_frac < cfg.min_match_frac:
                return TrackResult(False, f"match fraction {match_frac:.3f} < {cfg.min_match_frac}",
                                   keyframe.T_wc @ T_kf, T_kf, match_frac, idx_f2k=idx)
            with self.timer.stage("tracking"):
                sqrt_q = torch.where(valid_opt, torch.sqrt(q), torch.zeros_like(q))
                residual = self._residual(frame, keyframe, X_ff[idx], sqrt_q)
                sol = solve_pose(residual, T_start, cfg.huber, cfg.max_iters, cfg.rel_error, cfg.delta_norm,
                                 dtype=X_ff.dtype, device=X_ff.device, fix_scale=self.model.fix_scale,
                                 stop_cost=cfg.stop_cost)
            if not sol.ok:
                return TrackResult(False, sol.reason, keyframe.T_wc @ T_kf, T_kf, match_frac, idx_f2k=idx)
            T_new = sol.T if pred.T_ij is None or _near(sol.T, T_start) else T_start
            moved = float(np.linalg.norm(sim3.log(sim3.inverse(T_kf) @ T_new)))
            agrees = pred.T_ij is not None and float(np.linalg.norm(sim3.log(sim3.inverse(T_start) @ T_new))) \
                < PRIOR_AGREE_TOL
            T_kf = T_new
            if moved < REASSOC_TOL or agrees:
                break
        with self.timer.stage("keyframe test"):
            T_t = torch.as_tensor(T_kf, dtype=pred.X_ji.dtype, device=pred.X_ji.device)
            match_frac_k, unique_frac = keyframe_fractions(valid_kf, idx, valid_match, H * W)
            new_kf = is_new_keyframe(match_frac_k, unique_frac, cfg.match_frac_thresh)
            out = TrackResult(True, "", keyframe.T_wc @ T_kf, T_kf, match_frac, unique_frac, new_kf,
                              pred.X_ii, pred.C_ii, idx, sol.iterations, sol.damped,
                              keyframe_overlap(match_frac_k, unique_frac), (sim3.act(T_t, pred.X_ji), pred.C_ji))
        if fuse:
            self.fuse(keyframe, out)
        return out

    def fuse(self, keyframe: Keyframe, res: TrackResult) -> None:
        """Fuse a successful result's prediction into the keyframe it was tracked against (once)."""
        if res.fusion is None:
            return
        with self.timer.stage("fusion"):
            keyframe.pointmap.update(*res.fusion, self.cfg.filtering_mode, self.cfg.filtering_score)
        res.fusion = None

    def best_reference(self, frame: Frame, candidates: Sequence[Keyframe], T_wf_guess: np.ndarray,
                       min_overlap: float) -> Optional[tuple[Keyframe, TrackResult]]:
        """Track ``frame`` against each candidate keyframe from the pose guess (camera-to-world), from
        fresh matches and without fusing, and keep the one of largest overlap that reaches
        ``min_overlap`` (at least the keyframe rule's threshold;
        :func:`~gtsam_mamd.frontend.keyframes.choose_reference`).

        Returns:
            (keyframe, result) of the chosen one, unfused, with the tracker's matches set to its
            own; None when none passes (the tracker's matches are then those it had before).
        """
        kept = self.idx_init
        results: dict[int, tuple[Keyframe, TrackResult, Optional[torch.Tensor]]] = {}
        for kf in candidates:
            self.idx_init = None
            res = self.track(frame, kf, T_wf_guess, fuse=False)
            if res.ok:
                results[kf.id] = (kf, res, self.idx_init)
        best = choose_reference({k: r.overlap for k, (_, r, _) in results.items()},
                                max(self.cfg.match_frac_thresh, min_overlap))
        if best is None:
            self.idx_init = kept
            return None
        kf, res, self.idx_init = results[best]
        return kf, res

    def _residual(self, frame: Frame, keyframe: Keyframe, X_f: torch.Tensor, sqrt_q: torch.Tensor):
        """Residual of the matched frame points ``X_f`` (N, 3) (on their rays when calibrated)."""
        cfg = self.cfg
        K = torch.as_tensor(frame.camera.K, dtype=X_f.dtype, device=X_f.device)
        X_k = self.model.points(keyframe.pointmap.X, K).reshape(-1, 3)
        if not self.model.calibrated:
            sigma = self.model.depth_sigma(X_k, X_f, sqrt_q * sqrt_q, cfg.sigma_dist)
            return ray_residual_fn(X_k, X_f, sqrt_q, cfg.sigma_ray, sigma)
        H, W = frame.shape
        z_k = X_k[:, 2]
        ok = z_k > cfg.depth_eps
        logz = torch.log(torch.where(ok, z_k, torch.ones_like(z_k)))
        uv_k = pixel_grid(H, W, X_f.dtype, X_f.device).reshape(-1, 2)
        sigma = self.model.depth_sigma(X_k, X_f, sqrt_q * sqrt_q, cfg.sigma_depth)
        return pixel_residual_fn(X_f, uv_k, logz, sqrt_q * ok, K, (W, H), cfg.sigma_pixel, sigma,
                                 cfg.pixel_border, cfg.depth_eps)


def _near(T: np.ndarray, T_ref: np.ndarray) -> bool:
    """T (4, 4) is within MAX_PRIOR_DEV_T metres and MAX_PRIOR_DEV_R radians of T_ref."""
    t = sim3.relative(T_ref, T)[:3, 3]
    return float(np.linalg.norm(t)) <= MAX_PRIOR_DEV_T and sim3.rotation_angle(T_ref, T) <= MAX_PRIOR_DEV_R
