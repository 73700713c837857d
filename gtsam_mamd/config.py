"""Typed configuration: YAML files in ``configs/`` mirrored by dataclasses, one per section.

A YAML file may name a parent with ``inherit: base.yaml``, resolved relative to the file, else
among the packaged configurations (``gtsam_mamd.CONFIG_DIR``), so that a user's own file can
inherit ``base.yaml`` or ``calib.yaml`` of an installed package.
Overrides are dotted keys, ``tracking.huber=2.0``. Unknown sections or keys are errors that
name the file and the key, so that a typo never silently falls back to a default. ``Literal``
fields are checked when they are loaded. :meth:`Config.from_dict` rebuilds a configuration from
its :meth:`Config.to_dict` (a manifest's ``config``) with the same checks.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Literal, Optional, Union, get_args, get_origin, get_type_hints

import yaml

from gtsam_mamd import CONFIG_DIR
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.kernels import set_backend

#: The pointmap priors of :mod:`gtsam_mamd.prior` (``prior.name``).
PriorName = Literal["mast3r", "rgbd", "simulated"]
#: MASt3R's encoder/decoder precisions (``prior.precision``; ``auto``: float32 with TF32 matmuls on CUDA
#: as MASt3R-SLAM, float32 on the CPU; ``fp16``/``bf16`` autocast), see docs/fidelity.md.
Precision = Literal["auto", "tf32", "fp32", "fp16", "bf16"]
#: How a keyframe's canonical pointmap fuses new observations (``tracking.filtering_mode``, MASt3R-SLAM's
#: ``Frame.update_pointmap``).
FilteringMode = Literal["weighted_pointmap", "weighted_spherical", "best_score", "first", "recent", "indep_conf"]
#: The keyframe retrieval of :mod:`retrieval` that every agent and the server use.
RETRIEVAL_METHOD = "trainingfree-fallback"
#: Pixels without a depth (rgbd) or a surface (simulated) are placed this far along their ray (metres).
FAR_DEPTH = 10.0
#: Keys that earlier versions wrote and this one no longer has (dotted key: why). A recorded config
#: (a manifest's) drops them; a user's file or override naming one is an error that says so.
RETIRED_KEYS = {
    "dataset.img_downsample": "it was read but never used (the network resolution is dataset.img_size)",
}


@dataclass
class DatasetConfig:
    """Input handling (MASt3R-SLAM's ``dataset`` section; docs/fidelity.md)."""

    subsample: int = 1
    max_frames: Optional[int] = None
    img_size: int = 512
    center_principle_point: bool = True
    #: Square images to the network square (True) or cropped to 4:3 as MASt3R-SLAM's code (False);
    #: None: the sequence's default (square for Aria, as the paper runs it).
    square_ok: Optional[bool] = None


@dataclass
class MatchingConfig:
    """Iterative projective matching (MASt3R-SLAM's ``matching`` section)."""

    max_iter: int = 10
    lambda_init: float = 1e-8
    convergence_thresh: float = 1e-6
    dist_thresh: float = 0.1
    radius: int = 3
    dilation_max: int = 5


@dataclass
class TrackingConfig:
    """Frame-to-keyframe tracking, fusion and keyframe selection (MASt3R-SLAM's ``tracking`` section)."""

    min_match_frac: float = 0.05
    max_iters: int = 50
    C_conf: float = 0.0
    Q_conf: float = 1.5
    rel_error: float = 1e-3
    delta_norm: float = 1e-3
    #: Cost of the relative-cost stop: ``irls`` (1/2 sum w r^2, MASt3R-SLAM) or ``robust`` (sum rho(r)).
    stop_cost: str = "irls"
    huber: float = 1.345
    match_frac_thresh: float = 0.333
    sigma_ray: float = 0.003
    sigma_dist: float = 10.0
    sigma_pixel: float = 1.0
    sigma_depth: float = 10.0
    pixel_border: float = -10.0
    depth_eps: float = 1e-6
    filtering_mode: FilteringMode = "weighted_pointmap"
    #: ``best_score``'s score of a pointmap: ``median`` or ``mean`` of its confidences.
    filtering_score: str = "median"
    #: Re-matching rounds for priors whose cross-view prediction depends on the pose guess (rgbd).
    reassoc_iters: int = 4


@dataclass
class LocalOptConfig:
    """The agent's keyframe graph (MASt3R-SLAM's ``local_opt`` section; docs/fidelity.md)."""

    pin: int = 1
    C_conf: float = 0.0
    Q_conf: float = 1.5
    min_match_frac: float = 0.1
    max_iters: int = 10
    sigma_ray: float = 0.003
    sigma_dist: float = 10.0
    sigma_pixel: float = 1.0
    sigma_depth: float = 10.0
    huber: float = 1.345
    #: ``lm`` (GTSAM's Levenberg-Marquardt) or ``gn`` (undamped Gauss-Newton, MASt3R-SLAM).
    solver: str = "lm"
    #: A solve stops once a step's norm (all free poses' tangents stacked) is below this.
    delta_norm: float = 1e-8
    pixel_border: float = -10.0
    depth_eps: float = 1e-6
    #: Pixel stride of the matches that enter the graph (1 = every pixel, as MASt3R-SLAM).
    pixel_stride: int = 1
    #: Windowed solve: after a new keyframe only the last ``window`` keyframes and their loop
    #: neighbours are free, the keyframes they connect to are fixed, the rest left out (0: always
    #: the whole graph). Default from ``bench/agent.py --long`` (1200 frames, W 6/12 x M 0/25): W = 6
    #: halves the graph time of W = 12 with the same ATE; the solve time per keyframe levels off
    #: at 1.0 s against 3.5 s and rising for the whole graph at 137 keyframes.
    window: int = 6
    #: With a window, the whole graph is solved every ``full_every`` keyframes and at the end (0: only
    #: at the end). 25: the ATE while running is 1.01x the whole-graph one (1.08x with 0), at the
    #: price of memory that grows with the periodic solves (0 keeps it flattest).
    full_every: int = 25


@dataclass
class RetrievalIndexConfig:
    """Parameters of every :class:`retrieval.KeyframeIndex` (the agents' and the server's)."""

    #: Descriptors of a larger dimension are randomly projected to this many.
    proj_dim: int = 128
    #: Tokens kept per keyframe and per query (the most distinctive ones).
    max_tokens: int = 256
    #: Keyframes re-ranked per query.
    shortlist: int = 32
    #: Exponent of the selective match kernel (higher: stricter).
    alpha: float = 3.0
    #: Seed of the random projection.
    seed: int = 0


@dataclass
class RetrievalConfig:
    """Keyframe retrieval for loop edges and relocalisation (MASt3R-SLAM's ``retrieval`` section)."""

    k: int = 3
    #: Score threshold on the method's scale; None: the method's default (ASMK: 5e-3, as MASt3R-SLAM;
    #: the fallback: the prior's ``PointmapPrior.retrieval_min_score``).
    min_thresh: Optional[float] = None
    index: RetrievalIndexConfig = field(default_factory=RetrievalIndexConfig)
    #: ``asmk`` (MASt3R's retrieval head and codebook, MASt3R-SLAM's ``retrieval_database.py``) or
    #: ``trainingfree-fallback`` (raw descriptors, gtsam_mamd/prior/retrieval_method.py); None: asmk when a
    #: retrieval checkpoint is given.
    #: Recorded in every manifest; the server refuses submaps of another method.
    method: Optional[str] = None
    #: Keep the predecessor out of the k retrieval slots (every keyframe then gets up to k loop
    #: candidates); False: the predecessor takes a slot when retrieved, as MASt3R-SLAM's ``main.py``.
    exclude_predecessor: bool = False


@dataclass
class RelocConfig:
    """Relocalisation after tracking loss (MASt3R-SLAM's ``reloc`` section)."""

    min_match_frac: float = 0.3
    strict: bool = True


@dataclass
class ServerConfig:
    """The server's global fusion of submaps (``gtsam-mamd fuse``, gtsam_mamd/server)."""

    #: Retrieval hits per keyframe among the keyframes of its own agent (intra-agent loops).
    k_intra: int = 3
    #: Retrieval hits per keyframe among the keyframes of the other agents (inter-agent loops).
    k_inter: int = 3
    #: Retrieval score threshold, on the [0, 1] scale of retrieval/scoring.py; None: the prior's own
    #: (``PointmapPrior.retrieval_min_score``), as the agents use.
    min_score: Optional[float] = None
    #: Intra-agent queries skip keyframes within this many ids of the query (its neighbours).
    intra_exclude: int = 2
    #: A candidate edge is verified when both directions match at least this fraction of pixels.
    min_match_frac: float = 0.1
    #: Also re-match the agents' own edges (edges.json) as candidates.
    use_agent_edges: bool = True
    #: Pairs decoded and matched per prior call.
    batch: int = 8
    #: Processes that decode and match the candidates in parallel (1: serially, 0: one per core);
    #: each gets cores / edge_workers torch threads.
    edge_workers: int = 1
    #: Ray cluster address for the edge tasks instead of local processes (``auto``, ``local``), or null.
    edge_ray: Optional[str] = None
    #: Matched points sampled per inter-agent edge for the Sim(3) alignment.
    align_points: int = 300
    #: RANSAC inlier distance, as a fraction of the median depth of the matched points.
    align_inlier_rel: float = 0.05
    #: RANSAC minimal samples per agent pair.
    align_iterations: int = 300
    #: An inter-agent edge is rejected when fewer of its points fit its agent pair's consensus.
    align_min_inliers: float = 0.3
    #: Alignment hypotheses per agent pair, chosen jointly by the edges they explain (server/consistency.py,
    #: against consistent groups of false loops); 1: one RANSAC consensus per pair (server/align.py).
    align_hypotheses: int = 3
    #: Rounds of graduated down-weighting after the global solve.
    robust_iters: int = 4
    #: Loop/inter edges with a smaller consistency after a solve are outliers, whatever the others do.
    min_inlier_frac: float = 0.3
    #: Edges more than this many robust standard deviations (MAD) below the median consistency are outliers.
    mad_k: float = 3.0
    #: Levenberg-Marquardt iterations of each global solve.
    max_iters: int = 20
    #: Confidence threshold of the points in map.ply.
    map_conf: float = 1.5
    #: Pixel stride of the points in map.ply (1: every pixel).
    map_stride: int = 1
    #: Colour map.ply by agent instead of the images' colours.
    color_by_agent: bool = False
    #: Submaps are untrusted: one with more keyframes than this is refused.
    max_submap_keyframes: int = 100_000
    #: Submaps are untrusted: a payload file (or an npz member, uncompressed) larger than this is refused.
    max_payload_bytes: int = 2 ** 31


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
        iterations: Gauss-Newton iterations per pyramid level, coarsest level last.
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


@dataclass
class KernelsConfig:
    """Which implementation runs the dense loops (matching, refinement, tracking IRLS)."""

    #: ``auto``: the compiled CPU kernels (numba, the ``fast`` extra) on CPU tensors when numba
    #: is installed, torch otherwise; ``torch``: always the torch reference.
    backend: str = "auto"


@dataclass
class Config:
    """The resolved configuration of one run; written into every manifest."""

    use_calib: bool = False
    #: Fix the scale (SE(3) tracking, unit-scale keyframes); None: when the prior is metric
    #: (``PointmapPrior.capabilities.metric``, e.g. the rgbd prior's depth in metres).
    fix_scale: Optional[bool] = None
    prior: PriorConfig = field(default_factory=PriorConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    local_opt: LocalOptConfig = field(default_factory=LocalOptConfig)
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    reloc: RelocConfig = field(default_factory=RelocConfig)
    server: ServerConfig = field(default_factory=ServerConfig)
    kernels: KernelsConfig = field(default_factory=KernelsConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "config", recorded: bool = False) -> "Config":
        """The configuration that :meth:`to_dict` wrote (missing keys keep their defaults).

        Args:
            recorded: the mapping was written by a run (a manifest's ``config``), possibly by an
                earlier version: its :data:`RETIRED_KEYS` are dropped instead of refused.

        Raises:
            ConfigError: an unknown key or a bad value, named with ``where``.
        """
        return _apply(cls(), data, where, recorded=recorded)


def _coerce(value: Any, typ: Any, where: str) -> Any:
    """Convert a YAML scalar (or list) to the dataclass field's type, or raise ConfigError."""
    origin = get_origin(typ)
    if origin is Union:
        args = [a for a in get_args(typ) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], where)
    if origin is Literal:
        choices = get_args(typ)
        if value not in choices:
            raise ConfigError(f"{where}: expected one of {', '.join(map(str, choices))}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        item = get_args(typ)[0]
        return tuple(_coerce(v, item, f"{where}[{k}]") for k, v in enumerate(value))
    if typ is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if typ is float:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def _apply(obj: Any, data: dict, where: str, path: str = "", recorded: bool = False) -> Any:
    """A copy of the dataclass ``obj`` with the mapping ``data`` written in recursively, checking names
    and types (frozen sections are rebuilt, so their ``__post_init__`` checks run). ``path`` is the
    dotted key of ``obj`` in the whole config; ``recorded`` drops :data:`RETIRED_KEYS`."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {data!r}")
    hints = get_type_hints(type(obj))
    names = [f.name for f in dataclasses.fields(obj)]
    changes = {}
    for key, value in data.items():
        dotted = f"{path}.{key}" if path else key
        if key not in names and dotted in RETIRED_KEYS:
            if recorded:
                continue
            raise ConfigError(f"{where}: '{dotted}' was removed ({RETIRED_KEYS[dotted]}); delete it")
        if key not in names:
            raise ConfigError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(names))})")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _apply(current, value, f"{where}.{key}", dotted, recorded)
        else:
            changes[key] = _coerce(value, hints[key], f"{where}.{key}")
    try:
        return dataclasses.replace(obj, **changes)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _parent_file(path: Path, parent: str) -> Path:
    """The file named by ``inherit: parent`` in ``path``: beside it, else a packaged configuration."""
    beside = path.parent / parent
    if beside.is_file() or not (CONFIG_DIR / parent).is_file():
        return beside
    return CONFIG_DIR / parent


def _read_yaml(path: Path, seen: tuple[Path, ...] = ()) -> list[tuple[Path, dict]]:
    """The chain of (file, mapping) from the root parent to ``path``."""
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"{path}: circular 'inherit'")
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping")
    parent = data.pop("inherit", None)
    chain: list[tuple[Path, dict]] = []
    if parent is not None:
        chain = _read_yaml(_parent_file(path, str(parent)), seen + (path,))
    return chain + [(path, data)]


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b=value`` into (["a", "b"], parsed YAML value)."""
    if "=" not in text:
        raise ConfigError(f"override '{text}' must look like section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    return key.strip().split("."), value


def apply_overrides(cfg: Any, overrides: Iterable[str]) -> Any:
    """A copy of a config dataclass with dotted ``section.key=value`` overrides applied in order."""
    for text in overrides:
        path, value = parse_override(text)
        nested: Any = value
        for name in reversed(path):
            nested = {name: nested}
        cfg = _apply(cfg, nested, f"override '{text}'")
    return cfg


def prior_overrides(name: Optional[str] = None, checkpoint: Optional[str] = None, device: Optional[str] = None,
                    seed: Optional[int] = None, retrieval_checkpoint: Optional[str] = None) -> tuple[str, ...]:
    """The ``prior`` settings given (not None) as overrides, e.g. ``("prior.name=\"rgbd\"",)``
    (the ``--prior``, ``--checkpoint``, ``--device``, ``--seed`` and ``--retrieval-checkpoint`` flags)."""
    given = {"name": name, "checkpoint": checkpoint, "device": device, "seed": seed,
             "retrieval_checkpoint": retrieval_checkpoint}
    return tuple(f"prior.{key}={json.dumps(value)}" for key, value in given.items() if value is not None)


def load_config(path: Optional[Union[str, Path]] = None, overrides: Iterable[str] = (),
                calib: bool = False) -> Config:
    """Load a run configuration.

    Args:
        path: a YAML file; defaults to ``configs/calib.yaml`` when ``calib`` else ``configs/base.yaml``.
        overrides: dotted ``section.key=value`` strings applied last.
        calib: force calibrated mode (``use_calib: true``).
    """
    if path is None:
        path = CONFIG_DIR / ("calib.yaml" if calib else "base.yaml")
    cfg = Config()
    for file, data in _read_yaml(Path(path)):
        cfg = _apply(cfg, data, str(file))
    if calib:
        cfg.use_calib = True
    cfg = apply_overrides(cfg, overrides)
    set_backend(cfg.kernels.backend)  # validates the name; the dense loops read it per call
    return cfg
