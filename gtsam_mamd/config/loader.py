"""Loading a run configuration: YAML files with ``inherit``, then dotted ``section.key=value`` overrides."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Optional, Union

import yaml

from gtsam_mamd import CONFIG_DIR
from gtsam_mamd.config.fields import merge
from gtsam_mamd.config.run import Config
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.kernels import set_backend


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
        cfg = merge(cfg, nested, f"override '{text}'")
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
        cfg = merge(cfg, data, str(file))
    if calib:
        cfg.use_calib = True
    cfg = apply_overrides(cfg, overrides)
    set_backend(cfg.kernels.backend)  # validates the name; the dense loops read it per call
    return cfg
