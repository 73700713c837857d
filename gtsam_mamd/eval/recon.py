"""Dense reconstruction metrics: accuracy, completion, Chamfer, precision/recall/F-score.

Protocol (MASt3R-SLAM's paper, Sec. 5 and its issues #84/#124; NICE-SLAM's ratios added). The
choices where a convention could differ are :class:`ReconProtocol` fields; their defaults are the
paper's, and ``ReconProtocol.ours()`` is this project's earlier protocol (docs/fidelity.md):

1. **Reference cloud**: the ground-truth depth of the keyframes back-projected with the
   ground-truth camera-to-world poses (:func:`backproject_depths`). Only what the keyframes saw is
   in it, so no further culling is needed.
2. **Alignment**: the estimate is mapped by the Sim(3) of the trajectory alignment
   (``AteResult.T_align``), then optionally refined by Open3D point-to-point ICP, coarse to fine
   (:func:`icp_refine`); the ICP fitness is reported. ``icp="gt_to_est"`` (the paper) registers the
   reference onto the estimate and applies the inverse; ``"est_to_gt"`` registers the estimate onto
   the reference.
3. **Voxelisation**: none in the paper (``voxel=None``); with ``voxel`` (metres) both clouds are
   voxel-downsampled first.
4. **Distances**: nearest neighbours both ways with a k-d tree, in metres, with a 0.5 m
   ``threshold``: ``beyond="clip"`` (the paper) clips farther distances to the threshold;
   ``"exclude"`` leaves them out of accuracy and completion. Either way the fraction beyond is
   reported as ``est_excluded`` / ``gt_excluded``.

Metrics (metres unless stated):

- ``accuracy``: RMSE of the est->GT distances (clipped, or those <= ``threshold``);
- ``completion``: RMSE of the GT->est distances (the same);
- ``chamfer``: ``(accuracy + completion) / 2``;
- ``accuracy_mean`` / ``completion_mean``: the means of the same distances (NICE-SLAM style);
- ``precision``: fraction of **all** estimated points within ``f_threshold`` (5 cm) of GT;
- ``recall``: fraction of **all** GT points within ``f_threshold`` of the estimate;
- ``fscore``: ``2 P R / (P + R)`` (0 when both are 0);
- ``completion_ratio``: ``100 * recall``, the % of GT within 5 cm (NICE-SLAM's name).

An RMSE with no distance under the threshold (``exclude``) is NaN (``None`` in JSON).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional, Sequence, Union

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from factors.sim3 import act, inverse
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.errors import DataError

#: Distances beyond this (metres) are clipped to it (or left out) in accuracy and completion.
DIST_THRESHOLD = 0.5
#: ``ReconProtocol.beyond`` and ``ReconProtocol.icp`` values.
BEYOND = ("clip", "exclude")
ICP_DIRECTIONS = ("gt_to_est", "est_to_gt")
#: Precision / recall / completion-ratio radius, metres.
F_THRESHOLD = 0.05
#: Default ICP schedule, coarse to fine: (max correspondence distance in metres, source points).
ICP_LEVELS: tuple[tuple[float, int], ...] = ((0.20, 10_000), (0.10, 30_000), (0.05, 100_000))


@dataclass(frozen=True)
class ReconProtocol:
    """The conventions of the comparison; the defaults are MASt3R-SLAM's paper's.

    Attributes:
        beyond: distances over the threshold are ``clip``-ped to it (paper) or ``exclude``-d.
        icp: ICP direction, ``gt_to_est`` (paper: the reference onto the estimate) or ``est_to_gt``.
        voxel: voxel size (metres) of both clouds before the comparison; None (paper): every point.
    """

    beyond: str = "clip"
    icp: str = "gt_to_est"
    voxel: Optional[float] = None

    def __post_init__(self):
        if self.beyond not in BEYOND:
            raise DataError(f"reconstruction: beyond='{self.beyond}'; choose one of {', '.join(BEYOND)}")
        if self.icp not in ICP_DIRECTIONS:
            raise DataError(f"reconstruction: icp='{self.icp}'; choose one of {', '.join(ICP_DIRECTIONS)}")
        if self.voxel is not None and not self.voxel > 0:
            raise DataError(f"reconstruction: voxel must be positive (metres) or None, got {self.voxel}")

    @classmethod
    def ours(cls) -> "ReconProtocol":
        """This project's earlier protocol: distances beyond excluded, estimate onto GT, 1 cm voxels."""
        return cls("exclude", "est_to_gt", 0.01)


def as_points(points: np.ndarray, what: str) -> np.ndarray:
    """Check a cloud and return it as (N, 3) float64; raises :class:`DataError` naming ``what``."""
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise DataError(f"{what}: expected an (N, 3) point array, got shape {P.shape}")
    if len(P) == 0:
        raise DataError(f"{what}: the point cloud is empty")
    bad = ~np.isfinite(P).all(axis=1)
    if bad.any():
        raise DataError(f"{what}: {int(bad.sum())} of {len(P)} points are not finite")
    return P


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Average the points of each ``voxel``-sized cube (metres); (N, 3) -> (M, 3) float64."""
    if voxel <= 0:
        raise DataError(f"voxel size must be positive, got {voxel}")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    return np.asarray(pc.voxel_down_sample(float(voxel)).points)


def backproject_depths(depths: Sequence[np.ndarray], cameras: Union[Camera, Sequence[Camera]],
                       poses_c2w: Sequence[np.ndarray], voxel: Optional[float] = 0.01,
                       max_depth: Optional[float] = None, stride: int = 1) -> np.ndarray:
    """The ground-truth cloud: keyframe depth maps back-projected into the world, downsampled.

    Args:
        depths: K (H, W) z-depth maps in metres; 0, negative or NaN marks an invalid pixel.
        cameras: one undistorted :class:`Camera` for all maps, or one per map.
        poses_c2w: K (4, 4) ground-truth camera-to-world poses.
        voxel: voxel size in metres for the downsampling (None keeps every point).
        max_depth: ignore pixels deeper than this (metres), e.g. a sensor's reliable range.
        stride: take every ``stride``-th pixel in both directions.

    Returns:
        (M, 3) float64 world points in metres.
    """
    cams = [cameras] * len(depths) if isinstance(cameras, Camera) else list(cameras)
    if len(cams) != len(depths) or len(poses_c2w) != len(depths):
        raise DataError(f"backproject_depths: {len(depths)} depth maps, {len(cams)} cameras and "
                        f"{len(poses_c2w)} poses; they must match")
    chunks = []
    for k, (depth, cam, T) in enumerate(zip(depths, cams, poses_c2w)):
        depth = np.asarray(depth)
        if depth.shape != (cam.height, cam.width):
            raise DataError(f"depth map {k}: shape {depth.shape} does not match its camera "
                            f"({cam.height}, {cam.width})")
        if cam.distorted:
            raise DataError(f"depth map {k}: its camera has distortion {cam.dist}; undistort the "
                            f"depth maps first")
        X = cam.backproject(depth)[::stride, ::stride].reshape(-1, 3).astype(np.float64)
        z = X[:, 2]
        valid = np.isfinite(z) & (z > 0)
        if max_depth is not None:
            valid &= z <= max_depth
        Xw = act(np.asarray(T, dtype=np.float64), X[valid])
        chunks.append(voxel_downsample(Xw, voxel) if voxel and len(Xw) else Xw)
    points = np.concatenate(chunks) if chunks else np.zeros((0, 3))
    if len(points) == 0:
        raise DataError("backproject_depths: no valid depth pixel in any of the depth maps")
    return voxel_downsample(points, voxel) if voxel else points


def nearest_distances(src: np.ndarray, dst: np.ndarray, upper_bound: float = np.inf) -> np.ndarray:
    """Distance (metres) from each of (N, 3) ``src`` to its nearest point of (M, 3) ``dst``.

    Distances beyond ``upper_bound`` come back as ``inf``, which makes the search much faster.
    """
    tree = cKDTree(dst, balanced_tree=False, compact_nodes=False)
    d, _ = tree.query(src, k=1, distance_upper_bound=upper_bound, workers=-1)
    return d


@dataclass(frozen=True)
class IcpResult:
    """A rigid (4, 4) refinement; fitness and inlier RMSE (metres) are those of the finest level."""

    T: np.ndarray
    fitness: float
    inlier_rmse: float


def icp_refine(src: np.ndarray, dst: np.ndarray, init: Optional[np.ndarray] = None,
               levels: Sequence[tuple[float, int]] = ICP_LEVELS, max_iterations: int = 30,
               seed: int = 0) -> IcpResult:
    """Point-to-point ICP of (N, 3) ``src`` onto (M, 3) ``dst``, coarse to fine.

    Args:
        init: (4, 4) initial rigid transform (identity by default).
        levels: (max correspondence distance in metres, source points) pairs, coarse first:
            each level runs ICP from the previous result with seeded random subsets of at
            most that many source points and five times as many target points (the search
            cost grows with the target density within the correspondence distance); clouds
            that were voxelised (as :func:`evaluate_reconstruction` does) stay spatially
            uniform under such subsets.
        max_iterations: ICP iterations per level.

    Returns:
        The rigid transform mapping src onto dst; ``fitness`` is the fraction of the finest
        level's source points with a dst point within its correspondence distance.
    """
    if not levels:
        raise DataError("icp_refine needs at least one (max distance, points) level")
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    reg = o3d.pipelines.registration
    rng = np.random.default_rng(seed)
    fitness, rmse = 0.0, float("nan")

    def subset(P: np.ndarray, n: int) -> o3d.geometry.PointCloud:
        P = P if len(P) <= n else P[rng.choice(len(P), n, replace=False)]
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(P, dtype=np.float64)))

    for max_dist, n_points in levels:
        source, target = subset(src, int(n_points)), subset(dst, 5 * int(n_points))
        res = reg.registration_icp(source, target, float(max_dist), T,
                                   reg.TransformationEstimationPointToPoint(),
                                   reg.ICPConvergenceCriteria(max_iteration=int(max_iterations)))
        T = np.asarray(res.transformation).copy()
        fitness, rmse = float(res.fitness), float(res.inlier_rmse)
    return IcpResult(T, fitness, rmse)


@dataclass(frozen=True)
class ReconMetrics:
    """Reconstruction quality of an estimated cloud against the reference (see module docstring)."""

    accuracy: float
    completion: float
    chamfer: float
    accuracy_mean: float
    completion_mean: float
    precision: float
    recall: float
    fscore: float
    completion_ratio: float
    est_excluded: float
    gt_excluded: float
    n_est: int
    n_gt: int
    threshold: float
    f_threshold: float
    T_est_to_gt: np.ndarray = field(repr=False)
    icp_fitness: Optional[float] = None
    icp_rmse: Optional[float] = None

    def to_dict(self) -> dict:
        """JSON-ready values (metres, fractions, % for ``completion_ratio``; NaN becomes None)."""
        out = {}
        for name in ("accuracy", "completion", "chamfer", "accuracy_mean", "completion_mean",
                     "precision", "recall", "fscore", "completion_ratio", "est_excluded",
                     "gt_excluded", "threshold", "f_threshold", "icp_fitness", "icp_rmse"):
            v = getattr(self, name)
            out[name] = None if v is None or not np.isfinite(v) else float(v)
        out["n_est"], out["n_gt"] = self.n_est, self.n_gt
        out["T_est_to_gt"] = self.T_est_to_gt.tolist()
        return out


def _rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(d ** 2))) if len(d) else float("nan")


def _mean(d: np.ndarray) -> float:
    return float(np.mean(d)) if len(d) else float("nan")


def reconstruction_metrics(est: np.ndarray, gt: np.ndarray, threshold: float = DIST_THRESHOLD,
                           f_threshold: float = F_THRESHOLD, T_est_to_gt: Optional[np.ndarray] = None,
                           beyond: str = "clip") -> ReconMetrics:
    """Metrics of (N, 3) ``est`` against (M, 3) ``gt``, both already in the GT frame (metres);
    ``beyond``: ``clip`` or ``exclude`` the distances over ``threshold`` (see the module docstring)."""
    est = as_points(est, "estimated cloud")
    gt = as_points(gt, "reference cloud")
    if not 0 < f_threshold <= threshold:
        raise DataError(f"need 0 < f_threshold ({f_threshold}) <= threshold ({threshold})")
    if beyond not in BEYOND:
        raise DataError(f"reconstruction: beyond='{beyond}'; choose one of {', '.join(BEYOND)}")
    d_est = nearest_distances(est, gt, threshold)
    d_gt = nearest_distances(gt, est, threshold)
    if beyond == "clip":
        acc_d, comp_d = np.minimum(d_est, threshold), np.minimum(d_gt, threshold)
    else:
        acc_d, comp_d = d_est[d_est <= threshold], d_gt[d_gt <= threshold]
    acc, comp = _rms(acc_d), _rms(comp_d)
    precision = float(np.mean(d_est <= f_threshold))
    recall = float(np.mean(d_gt <= f_threshold))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return ReconMetrics(
        accuracy=acc, completion=comp, chamfer=(acc + comp) / 2, accuracy_mean=_mean(acc_d),
        completion_mean=_mean(comp_d), precision=precision, recall=recall, fscore=fscore,
        completion_ratio=100.0 * recall, est_excluded=float(np.mean(d_est > threshold)),
        gt_excluded=float(np.mean(d_gt > threshold)), n_est=len(est), n_gt=len(gt),
        threshold=float(threshold), f_threshold=float(f_threshold),
        T_est_to_gt=np.eye(4) if T_est_to_gt is None else np.asarray(T_est_to_gt, dtype=np.float64))


def evaluate_reconstruction(est: np.ndarray, gt: np.ndarray, T_align: Optional[np.ndarray] = None,
                            icp: bool = True, icp_levels: Sequence[tuple[float, int]] = ICP_LEVELS,
                            threshold: float = DIST_THRESHOLD, f_threshold: float = F_THRESHOLD,
                            protocol: ReconProtocol = ReconProtocol()) -> ReconMetrics:
    """Align an estimated cloud to the reference and measure it.

    Args:
        est: (N, 3) estimated points in the estimate's world frame (any scale).
        gt: (M, 3) reference points in metres (e.g. from :func:`backproject_depths`), used as given.
        T_align: (4, 4) Sim(3) from the estimate's frame to the GT frame, e.g. the trajectory's
            ``AteResult.T_align``; identity when None.
        icp: refine with :func:`icp_refine` after ``T_align``, in ``protocol.icp``'s direction.
        icp_levels: the ICP schedule.
        threshold, f_threshold: see the module docstring.
        protocol: the conventions (:class:`ReconProtocol`); its ``voxel`` downsamples the estimate
            once it is in the GT frame, and ``gt`` (the caller voxelises the reference alike).

    Returns:
        The metrics, with ``T_est_to_gt`` the total transform and the ICP fitness when run.
    """
    est = as_points(est, "estimated cloud")
    gt = as_points(gt, "reference cloud")
    T = np.eye(4) if T_align is None else np.asarray(T_align, dtype=np.float64)
    est = act(T, est)
    if protocol.voxel:
        est = voxel_downsample(est, protocol.voxel)
    fitness = rmse = None
    if icp:
        if protocol.icp == "gt_to_est":
            res = icp_refine(gt, est, levels=icp_levels)
            T_refine = inverse(res.T)
        else:
            res = icp_refine(est, gt, levels=icp_levels)
            T_refine = res.T
        est = act(T_refine, est)
        T = T_refine @ T
        fitness, rmse = res.fitness, res.inlier_rmse
    m = reconstruction_metrics(est, gt, threshold, f_threshold, T, protocol.beyond)
    return replace(m, icp_fitness=fitness, icp_rmse=rmse)
