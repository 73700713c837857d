"""Typed configuration: YAML files in ``configs/`` mirrored by dataclasses, one per section.

A YAML file may name a parent with ``inherit: base.yaml`` (resolved relative to the file).
Overrides are dotted keys, ``tracking.huber=2.0``. Unknown sections or keys are errors that
name the file and the key, so that a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Optional, Union, get_args, get_origin, get_type_hints

import yaml

from gtsam_mamd import CONFIG_DIR
from gtsam_mamd.errors import ConfigError


@dataclass
class DatasetConfig:
    """Input handling (spec §1)."""

    subsample: int = 1
    max_frames: Optional[int] = None
    img_size: int = 512
    img_downsample: int = 1
    center_principle_point: bool = True


@dataclass
class MatchingConfig:
    """Iterative projective matching (spec §3)."""

    max_iter: int = 10
    lambda_init: float = 1e-8
    convergence_thresh: float = 1e-6
    dist_thresh: float = 0.1
    radius: int = 3
    dilation_max: int = 5


@dataclass
class TrackingConfig:
    """Frame-to-keyframe tracking, fusion and keyframe selection (spec §4-§6)."""

    min_match_frac: float = 0.05
    max_iters: int = 50
    C_conf: float = 0.0
    Q_conf: float = 1.5
    rel_error: float = 1e-3
    delta_norm: float = 1e-3
    huber: float = 1.345
    match_frac_thresh: float = 0.333
    sigma_ray: float = 0.003
    sigma_dist: float = 10.0
    sigma_pixel: float = 1.0
    sigma_depth: float = 10.0
    pixel_border: float = -10.0
    depth_eps: float = 1e-6
    filtering_mode: str = "weighted_pointmap"
    #: Re-matching rounds for priors whose cross-view prediction depends on the pose guess (rgbd).
    reassoc_iters: int = 4


@dataclass
class LocalOptConfig:
    """The agent's keyframe graph (spec §7-§8)."""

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
    delta_norm: float = 1e-8
    pixel_border: float = -10.0
    depth_eps: float = 1e-6
    #: Pixel stride of the matches that enter the graph (1 = every pixel, as MASt3R-SLAM).
    pixel_stride: int = 1
    #: Windowed solve: after a new keyframe only the last ``window`` keyframes and their loop
    #: neighbours are free, the keyframes they connect to are fixed, the rest left out (0: always
    #: the whole graph). Default from bench/agent.py --long.
    window: int = 12
    #: With a window, the whole graph is solved every ``full_every`` keyframes and at the end (0: only at the end).
    full_every: int = 25


@dataclass
class RetrievalConfig:
    """Keyframe retrieval for loop edges and relocalisation (spec §7.1-§7.2)."""

    k: int = 3
    min_thresh: Optional[float] = None


@dataclass
class RelocConfig:
    """Relocalisation after tracking loss (spec §6.2)."""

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


@dataclass
class Config:
    """The resolved configuration of one run; written into every manifest."""

    use_calib: bool = False
    #: Fix the scale (SE(3) tracking, unit-scale keyframes); None: when the prior is metric
    #: (``PointmapPrior.capabilities.metric``, e.g. the rgbd prior's depth in metres).
    fix_scale: Optional[bool] = None
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    local_opt: LocalOptConfig = field(default_factory=LocalOptConfig)
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    reloc: RelocConfig = field(default_factory=RelocConfig)
    server: ServerConfig = field(default_factory=ServerConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _coerce(value: Any, typ: Any, where: str) -> Any:
    """Convert a YAML scalar to the dataclass field's type, or raise ConfigError."""
    origin = get_origin(typ)
    if origin is Union:
        args = [a for a in get_args(typ) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], where)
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


def _apply(obj: Any, data: dict, where: str) -> None:
    """Write the mapping ``data`` into the dataclass ``obj`` recursively, checking names and types."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {data!r}")
    hints = get_type_hints(type(obj))
    for key, value in data.items():
        if key not in hints:
            known = ", ".join(sorted(hints))
            raise ConfigError(f"{where}: unknown key '{key}' (known: {known})")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            _apply(current, value, f"{where}.{key}")
        else:
            setattr(obj, key, _coerce(value, hints[key], f"{where}.{key}"))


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
        chain = _read_yaml(path.parent / parent, seen + (path,))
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


def apply_overrides(cfg: Any, overrides: Iterable[str]) -> None:
    """Apply dotted ``section.key=value`` overrides to a config dataclass in place."""
    for text in overrides:
        path, value = parse_override(text)
        nested: Any = value
        for name in reversed(path):
            nested = {name: nested}
        _apply(cfg, nested, f"override '{text}'")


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
        _apply(cfg, data, str(file))
    if calib:
        cfg.use_calib = True
    apply_overrides(cfg, overrides)
    return cfg
