"""The ``prior`` section: which pointmap prior, and the parameters of the rgbd and simulated priors."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Optional

from gtsam_mamd.errors import ConfigError

#: The pointmap priors of :mod:`gtsam_mamd.prior` (``prior.name``).
PriorName = Literal["mast3r", "rgbd", "simulated"]
#: MASt3R's encoder/decoder precisions (``prior.precision``; ``auto``: float32 with TF32 matmuls on CUDA
#: as MASt3R-SLAM, float32 on the CPU; ``fp16``/``bf16`` autocast), see docs/fidelity.md.
Precision = Literal["auto", "tf32", "fp32", "fp16", "bf16"]

#: Pixels without a depth (rgbd) or a surface (simulated) are placed this far along their ray (metres).
FAR_DEPTH = 10.0


@dataclass(frozen=True)
class DepthNoise:
    """The rgbd prior's depth validity range, noise model ``sigma_z = a + b z^2`` and confidence scale.

    The match threshold the confidences are scaled against is not a copy here: it is
    ``tracking.Q_conf`` and ``local_opt.Q_conf``, checked by :meth:`check`.

    Attributes:
        a: noise at zero range, metres.
        b: quadratic growth, metres per square metre.
        min_depth, max_depth: valid depth range, metres (exclusive).
        edge_rel: a pixel is at a discontinuity when its 3x3 depth range exceeds ``edge_rel z``.
        C_floor, C_max: the confidence of valid pixels runs from ``C_max`` (z -> 0) to ``C_floor``.
        C_edge, Q_edge: confidences at depth discontinuities.
        Q_invalid: match confidence of pixels without depth (their ``C`` is 1, the minimum).
    """

    a: float = 0.001
    b: float = 0.002
    min_depth: float = 0.1
    max_depth: float = FAR_DEPTH
    edge_rel: float = 0.05
    C_floor: float = 3.0
    C_max: float = 10.0
    C_edge: float = 1.2
    Q_edge: float = 0.2
    Q_invalid: float = 0.1

    def __post_init__(self) -> None:
        if not (self.a > 0 and self.b >= 0 and 0 <= self.min_depth < self.max_depth <= FAR_DEPTH):
            raise ConfigError(f"rgbd depth noise: need a > 0, b >= 0 and 0 <= min_depth < max_depth <= {FAR_DEPTH}, "
                              f"got a={self.a}, b={self.b}, min_depth={self.min_depth}, max_depth={self.max_depth}")
        if not (1.0 <= self.C_edge < self.C_floor <= self.C_max):
            raise ConfigError(f"rgbd depth noise: need 1 <= C_edge < C_floor <= C_max, got C_edge={self.C_edge}, "
                              f"C_floor={self.C_floor}, C_max={self.C_max}")
        if not (0 < self.Q_invalid <= self.Q_edge):
            raise ConfigError(f"rgbd depth noise: need 0 < Q_invalid <= Q_edge, got Q_invalid={self.Q_invalid}, "
                              f"Q_edge={self.Q_edge}")

    def check(self, Q_conf: float, name: str = "Q_conf") -> None:
        """Raise ConfigError unless the match threshold ``Q_conf`` (the config key ``name``) separates
        valid pixels from edges and holes: ``C_edge < Q_conf < C_floor`` and ``Q_edge C_max < Q_conf^2``."""
        if not (self.C_edge < Q_conf < self.C_floor):
            raise ConfigError(f"rgbd depth noise: need C_edge < {name} < C_floor, got C_edge={self.C_edge}, "
                              f"{name}={Q_conf}, C_floor={self.C_floor}")
        if not self.Q_edge * self.C_max < Q_conf ** 2:
            raise ConfigError(f"rgbd depth noise: need Q_edge * C_max < {name}^2, got Q_edge={self.Q_edge}, "
                              f"C_max={self.C_max}, {name}={Q_conf}")

    def sigma(self, z):
        """Axial depth noise (metres) at depths z (metres, an array)."""
        return self.a + self.b * z * z


@dataclass(frozen=True)
class RegistrationParams:
    """The rgbd prior's feature registration of a pair without a pose guess.

    Attributes:
        max_features: SIFT keypoints kept per image (strongest first).
        contrast_threshold: SIFT's DoG contrast threshold; lower than OpenCV's 0.04 because
            network-resolution images (256 px) of soft real colour otherwise keep ~30 keypoints.
        retrieval_tokens: descriptors given to the retrieval index per image (the strongest).
        ratio: Lowe's ratio test on RootSIFT distances (mutual nearest neighbours only).
        inlier_rel: RANSAC inlier distance as a fraction of the point's range (depth noise grows with z).
        iterations: RANSAC minimal samples.
        min_inliers: fewest inliers for a successful registration.
        min_spread: the inliers' second principal standard deviation must reach this (metres):
            collinear inliers leave a rotation unconstrained.
    """

    max_features: int = 1000
    contrast_threshold: float = 0.01
    retrieval_tokens: int = 500
    ratio: float = 0.8
    inlier_rel: float = 0.02
    iterations: int = 500
    min_inliers: int = 12
    min_spread: float = 0.05


@dataclass(frozen=True)
class DenseAlignParams:
    """The rgbd prior's dense alignment that refines every pose guess (Open3D's hybrid RGB-D odometry).

    Attributes:
        iterations: Gauss-Newton iterations per pyramid level, coarsest level first (Open3D's order: at
            256x160 an iteration of the last, full-resolution level costs about 4.5 ms, of the first 0.3 ms).
        depth_diff_max: largest depth difference (metres) of a correspondence.
        min_overlap: a refinement is accepted when at least this fraction of frame j's valid pixels
            find a correspondence in frame i within ``depth_diff_max`` at the refined pose.
        consistency_rel, consistency_gray: a pixel of j is confirmed by i (see
            ``RGBDPrior.consistency``) within this relative depth and this intensity (on [0, 1]).
        good_consistency: a refined guess confirmed at least this much is taken without trying
            the feature registration as a second hypothesis.
        min_consistency: the best pose hypothesis must reach this, else the pair has no pose.
        refined_margin: a dense refinement scoring within this fraction of the best hypothesis wins.
    """

    iterations: tuple[int, ...] = (20, 10, 5)
    depth_diff_max: float = 0.07
    min_overlap: float = 0.2
    consistency_rel: float = 0.02
    consistency_gray: float = 0.1
    good_consistency: float = 0.6
    min_consistency: float = 0.1
    refined_margin: float = 0.03


@dataclass
class RGBDConfig:
    """The ``rgbd`` prior (gtsam_mamd/prior/rgbd.py): noise model, registration, dense alignment."""

    noise: DepthNoise = field(default_factory=DepthNoise)
    registration: RegistrationParams = field(default_factory=RegistrationParams)
    dense: DenseAlignParams = field(default_factory=DenseAlignParams)


@dataclass(frozen=True)
class SimulatedNoise:
    """Parameters of the simulated network's errors (the ``simulated`` test prior).

    Attributes:
        depth_noise: std of the multiplicative per-pixel depth error.
        scale_sigma: std of the log of the per-pair scale.
        outlier_frac: fraction of pixels with a gross error.
        desc_dim: dimension of the local descriptors ``D``.
        desc_length: length scale (m) of the descriptors' world-point features.
        desc_noise: std of the descriptor noise (before normalisation).
        retrieval_dim: dimension of the retrieval tokens (one per 16x16 patch).
        retrieval_length: length scale (m) of the retrieval tokens' features.
    """

    depth_noise: float = 0.003
    scale_sigma: float = 0.03
    outlier_frac: float = 0.02
    desc_dim: int = 24
    desc_length: float = 0.03
    desc_noise: float = 0.1
    retrieval_dim: int = 64
    retrieval_length: float = 0.5


@dataclass
class PriorConfig:
    """The pointmap prior (:func:`gtsam_mamd.prior.make_prior`) and its parameters."""

    name: PriorName = "mast3r"
    #: MASt3R checkpoint (``.pth`` or Hugging Face folder); None: ``$MAST3R_CHECKPOINT``.
    checkpoint: Optional[str] = None
    #: MASt3R's retrieval model (``..._retrieval_trainingfree.pth``, its codebook beside it) for the
    #: ``asmk`` retrieval; None: ``$MAST3R_RETRIEVAL_CHECKPOINT``, else none (``trainingfree-fallback``).
    retrieval_checkpoint: Optional[str] = None
    #: torch device; None: CUDA when available, else the CPU.
    device: Optional[str] = None
    #: MASt3R's encoder/decoder autocast precision.
    precision: Precision = "auto"
    #: MASt3R encoder tokens per keyframe kept for retrieval, largest L2 norm first (None: all).
    retrieval_tokens: Optional[int] = 300
    #: MASt3R pairs per batched decode (each pair decodes both orders).
    batch_size: int = 4
    #: Seed of the simulated prior's noise and of the rgbd prior's RANSAC.
    seed: int = 0
    rgbd: RGBDConfig = field(default_factory=RGBDConfig)
    simulated: SimulatedNoise = field(default_factory=SimulatedNoise)
