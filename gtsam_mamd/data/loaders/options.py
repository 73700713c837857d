"""Per-sequence loader options: the ``options:`` of a ``configs/sequences.yaml`` entry."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional

from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.io import camera_from_mapping, read_calib_yaml
from gtsam_mamd.errors import ConfigError

#: Default cameras by dataset, from MAGiC-SLAM's dataset configs (github.com/VladimirYugay/MAGiC-SLAM):
#: ``configs/ReplicaMultiagent/replica_multiagent.yaml`` (the NICE-SLAM Replica camera, H 680, W 1200,
#: fx = fy = 600, cx 599.5, cy 339.5) and ``configs/AriaMultiagent/aria_multiagent.yaml`` (H = W = 512,
#: fx = fy = 280, cx = cy = 255.5).
CAMERA_PRESETS: dict[str, Camera] = {
    "replica": Camera(1200, 680, 600.0, 600.0, 599.5, 339.5),
    "aria": Camera(512, 512, 280.0, 280.0, 255.5, 255.5),
}
#: Presets whose square frames go to the network square (the paper runs Aria at 512x512).
SQUARE_PRESETS = ("aria",)

#: Frame rate (Hz) assumed for formats without timestamps, unless a rate is given.
DEFAULT_RATE = 30.0


@dataclass(frozen=True)
class LoaderOptions:
    """Optional overrides of what a loader reads or assumes.

    Attributes:
        camera: intrinsics that override everything the dataset provides.
        preset: a default camera by dataset name (``replica``, ``aria``); a ``camera.json`` beside
            the data overrides it.
        depth_scale: stored depth units per metre.
        rate: frame rate in Hz for formats whose timestamps are ``index / rate``.
        gt: a TUM ground-truth file (relative paths are relative to the sequence folder).
        square: square frames go to the network square (None: for the :data:`SQUARE_PRESETS`).
    """

    camera: Optional[Camera] = None
    preset: Optional[str] = None
    depth_scale: Optional[float] = None
    rate: Optional[float] = None
    gt: Optional[str] = None
    square: Optional[bool] = None

    def square_for(self, camera: Camera) -> bool:
        """Whether a sequence with this camera keeps square frames square: ``square`` when given,
        else for a :data:`SQUARE_PRESETS` preset or camera."""
        if self.square is not None:
            return self.square
        return self.preset in SQUARE_PRESETS or any(camera == CAMERA_PRESETS[p] for p in SQUARE_PRESETS)


def _positive(value: Any, key: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ConfigError(f"{where}: '{key}' must be a positive number, got {value!r}")
    return float(value)


def parse_options(data: Optional[Mapping[str, Any]], where: str, base: Optional[Path] = None) -> LoaderOptions:
    """Validate an ``options`` mapping.

    Args:
        data: the mapping (None for no options).
        where: names the file and entry in errors.
        base: folder against which a relative ``camera`` calibration-file path is resolved.

    ``camera`` is either a mapping ``{width, height, fx, fy, cx, cy[, dist]}`` or the path of a
    MASt3R-SLAM calibration YAML (``width``, ``height``, ``calibration: [fx, fy, cx, cy, ...]``).
    """
    if data is None:
        return LoaderOptions()
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: 'options' must be a mapping, got {data!r}")
    known = {"camera", "preset", "depth_scale", "rate", "gt", "square"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown option(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    camera = data.get("camera")
    if isinstance(camera, Mapping):
        camera = camera_from_mapping(dict(camera), f"{where}: camera")
    elif isinstance(camera, (str, Path)):
        path = Path(camera)
        camera = read_calib_yaml(path if path.is_absolute() or base is None else base / path)
    elif camera is not None and not isinstance(camera, Camera):
        raise ConfigError(f"{where}: 'camera' must be a mapping or a calibration file, got {camera!r}")
    preset = data.get("preset")
    if preset is not None and preset not in CAMERA_PRESETS:
        raise ConfigError(f"{where}: unknown camera preset '{preset}' (known: {', '.join(CAMERA_PRESETS)})")
    gt = data.get("gt")
    if gt is not None and not isinstance(gt, (str, Path)):
        raise ConfigError(f"{where}: 'gt' must be a file path, got {gt!r}")
    square = data.get("square")
    if square is not None and not isinstance(square, bool):
        raise ConfigError(f"{where}: 'square' must be true or false, got {square!r}")
    return LoaderOptions(
        camera=camera,
        preset=preset,
        depth_scale=None if data.get("depth_scale") is None else _positive(data["depth_scale"], "depth_scale", where),
        rate=None if data.get("rate") is None else _positive(data["rate"], "rate", where),
        gt=None if gt is None else str(gt),
        square=square,
    )
