"""Absolute trajectory error (ATE) per agent and jointly over agents, matching ``evo_ape``.

The ATE is evo's APE on the translation part: poses are paired by timestamp
(:mod:`gtsam_mamd.eval.associate`), the estimate's positions are aligned to the ground truth by
Umeyama (:func:`factors.align.umeyama`), and the statistics of ``|p_gt - T p_est|`` are
reported in metres. ``alignment="sim3"`` is ``evo_ape tum GT EST -as`` (the paper's tables,
MASt3R-SLAM's protocol), ``"se3"`` is ``-a`` and ``"none"`` is evo without alignment.

**Joint** alignment fits one transform to the concatenated pairs of all agents (each agent is
associated with its own ground truth first). It is the stricter number for a fused map: it is
small only when the agents agree with each other, and for monocular agents only when they share
one scale. Per-agent errors under the joint transform are reported beside the overall figure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Mapping, Optional, Sequence

import numpy as np

from factors.align import umeyama
from factors.sim3 import act, scale
from gtsam_mamd.data.tum import Trajectory
from gtsam_mamd.errors import DataError
from gtsam_mamd.eval.associate import associate

Alignment = Literal["sim3", "se3", "none"]
ALIGNMENTS: tuple[str, ...] = ("sim3", "se3", "none")
#: evo's default ``--t_max_diff``, in seconds.
MAX_DIFF = 0.01


@dataclass(frozen=True)
class ErrorStats:
    """evo's statistics of a set of position errors, in metres (``sse`` in m^2)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    n: int

    @classmethod
    def of(cls, errors: np.ndarray) -> "ErrorStats":
        e = np.asarray(errors, dtype=np.float64)
        return cls(rmse=float(np.sqrt(np.mean(e ** 2))), mean=float(np.mean(e)),
                   median=float(np.median(e)), std=float(np.std(e)), min=float(np.min(e)),
                   max=float(np.max(e)), sse=float(np.sum(e ** 2)), n=int(len(e)))

    def to_dict(self) -> dict:
        return {"rmse": self.rmse, "mean": self.mean, "median": self.median, "std": self.std,
                "min": self.min, "max": self.max, "sse": self.sse, "n": self.n}


@dataclass(frozen=True)
class AteResult:
    """The ATE of one estimate against its ground truth.

    Attributes:
        alignment: ``"sim3"``, ``"se3"`` or ``"none"``.
        stats: statistics of the position errors, metres.
        T_align: (4, 4) Sim(3) mapping the estimate's world frame onto the ground truth's.
        gt_positions: (K, 3) associated ground-truth positions.
        est_positions: (K, 3) associated estimated positions after ``T_align``.
        timestamps: (K,) stamps of the associated estimated poses, seconds.
    """

    alignment: str
    stats: ErrorStats
    T_align: np.ndarray
    gt_positions: np.ndarray
    est_positions: np.ndarray
    timestamps: np.ndarray

    @property
    def rmse(self) -> float:
        """ATE RMSE in metres."""
        return self.stats.rmse

    @property
    def errors(self) -> np.ndarray:
        """(K,) position errors in metres."""
        return np.linalg.norm(self.est_positions - self.gt_positions, axis=1)

    @property
    def scale(self) -> float:
        """Scale of ``T_align`` (1 for SE(3) and no alignment)."""
        return float(scale(self.T_align))

    def to_dict(self) -> dict:
        return {"alignment": self.alignment, **self.stats.to_dict(), "scale": self.scale,
                "T_align": self.T_align.tolist()}


@dataclass(frozen=True)
class JointAteResult:
    """One alignment for all agents: overall statistics and each agent's under the same transform."""

    alignment: str
    stats: ErrorStats
    T_align: np.ndarray
    per_agent: dict[str, ErrorStats]

    @property
    def rmse(self) -> float:
        return self.stats.rmse

    def to_dict(self) -> dict:
        return {"alignment": self.alignment, **self.stats.to_dict(), "scale": float(scale(self.T_align)),
                "T_align": self.T_align.tolist(),
                "per_agent": {k: v.to_dict() for k, v in self.per_agent.items()}}


def associated_positions(gt: Trajectory, est: Trajectory, max_diff: float = MAX_DIFF,
                         offset: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions of the poses paired by timestamp.

    Returns:
        (K, 3) ground-truth positions, (K, 3) estimated positions and (K,) estimate stamps.
    """
    idx_gt, idx_est = associate(gt.timestamps, est.timestamps, max_diff, offset,
                                what=f"{gt.name} vs {est.name}")
    return gt.positions[idx_gt], est.positions[idx_est], np.asarray(est.timestamps)[idx_est]


def fit_alignment(p_est: np.ndarray, p_gt: np.ndarray, alignment: str,
                  what: str = "trajectories") -> np.ndarray:
    """The (4, 4) transform that maps estimated positions (K, 3) onto ground-truth ones (K, 3).

    Raises:
        DataError: for an unknown alignment, fewer than 3 pairs, or positions on a line (the
            rotation is then undetermined, and evo refuses them too).
    """
    if alignment not in ALIGNMENTS:
        raise DataError(f"unknown trajectory alignment '{alignment}', expected one of {ALIGNMENTS}")
    if alignment == "none":
        return np.eye(4)
    if len(p_est) < 3:
        raise DataError(f"{what}: {len(p_est)} associated poses, at least 3 are needed for "
                        f"{alignment} alignment")
    xs = p_est - p_est.mean(axis=0)
    xd = p_gt - p_gt.mean(axis=0)
    d = np.linalg.svd(xd.T @ xs / len(p_est), compute_uv=False)
    if not d[1] > 1e-12 * max(d[0], np.finfo(float).tiny):
        raise DataError(f"{what}: the associated positions are (nearly) collinear or identical, "
                        f"so a {alignment} alignment is undetermined")
    return umeyama(p_est, p_gt, with_scale=(alignment == "sim3"))


def ate(gt: Trajectory, est: Trajectory, alignment: Alignment = "sim3", max_diff: float = MAX_DIFF,
        offset: float = 0.0) -> AteResult:
    """ATE of one estimate, as ``evo_ape tum GT EST`` with ``-as`` (sim3), ``-a`` (se3) or no flag.

    Args:
        gt, est: the ground truth and the estimate.
        alignment: ``"sim3"``, ``"se3"`` or ``"none"``.
        max_diff: association tolerance in seconds (evo's ``--t_max_diff``).
        offset: seconds added to the estimate's stamps (evo's ``--t_offset``).
    """
    p_gt, p_est, stamps = associated_positions(gt, est, max_diff, offset)
    T = fit_alignment(p_est, p_gt, alignment, what=f"{gt.name} vs {est.name}")
    aligned = act(T, p_est)
    return AteResult(alignment, ErrorStats.of(np.linalg.norm(aligned - p_gt, axis=1)), T, p_gt,
                     aligned, stamps)


def joint_ate(pairs: Mapping[str, tuple[Trajectory, Trajectory]], alignment: Alignment = "sim3",
              max_diff: float = MAX_DIFF, offset: float = 0.0) -> JointAteResult:
    """ATE of all agents under one alignment fitted to their concatenated associated positions.

    Args:
        pairs: agent id -> (ground truth, estimate); all estimates in one (fused) world frame.
        alignment, max_diff, offset: as in :func:`ate`.
    """
    if not pairs:
        raise DataError("joint ATE needs at least one agent")
    assoc = {k: associated_positions(gt, est, max_diff, offset) for k, (gt, est) in pairs.items()}
    p_gt = np.concatenate([a[0] for a in assoc.values()])
    p_est = np.concatenate([a[1] for a in assoc.values()])
    T = fit_alignment(p_est, p_gt, alignment, what="joint alignment of agents " + ", ".join(pairs))
    per_agent = {k: ErrorStats.of(np.linalg.norm(act(T, a[1]) - a[0], axis=1)) for k, a in assoc.items()}
    errors = np.linalg.norm(act(T, p_est) - p_gt, axis=1)
    return JointAteResult(alignment, ErrorStats.of(errors), T, per_agent)


def evaluate_agents(pairs: Mapping[str, tuple[Trajectory, Trajectory]],
                    alignments: Sequence[str] = ("sim3", "se3"), max_diff: float = MAX_DIFF,
                    offset: float = 0.0) -> dict:
    """Per-agent and joint ATE for each alignment, as a JSON-ready dict (metres).

    Returns:
        ``{"per_agent": {agent: {alignment: AteResult.to_dict()}},
        "joint": {alignment: JointAteResult.to_dict()}}``.
    """
    per_agent = {k: {a: ate(gt, est, a, max_diff, offset).to_dict() for a in alignments}
                 for k, (gt, est) in pairs.items()}
    joint = {a: joint_ate(pairs, a, max_diff, offset).to_dict() for a in alignments}
    return {"per_agent": per_agent, "joint": joint}


@dataclass(frozen=True)
class AgentTrajectoryFiles:
    """One agent's TUM files: ground truth, keyframe estimate and (optionally) all-frame estimate."""

    gt: Path
    keyframes: Path
    frames: Optional[Path] = None


def evaluate_trajectory_files(agents: Mapping[str, AgentTrajectoryFiles],
                              alignments: Sequence[str] = ("sim3", "se3"), max_diff: float = MAX_DIFF,
                              offset: float = 0.0) -> dict:
    """ATE of a multi-agent run on keyframes and, where every agent has one, on all frames.

    Returns:
        ``{"keyframes": evaluate_agents(...), "frames": evaluate_agents(...)}``, the latter only
        when every agent has an all-frame file; values in metres.
    """
    gts = {k: Trajectory.read(f.gt) for k, f in agents.items()}
    out = {"keyframes": evaluate_agents({k: (gts[k], Trajectory.read(f.keyframes)) for k, f in agents.items()},
                                        alignments, max_diff, offset)}
    if agents and all(f.frames is not None for f in agents.values()):
        out["frames"] = evaluate_agents({k: (gts[k], Trajectory.read(f.frames)) for k, f in agents.items()},
                                        alignments, max_diff, offset)
    return out
