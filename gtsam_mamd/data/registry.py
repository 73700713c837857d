"""The sequence registry: ``--seq NAME`` resolved through ``configs/sequences.yaml``.

A name is looked up (case-insensitively) in the registry; anything else must be an existing
folder or video file, used with the given format or an auto-detected one. Registered paths are
relative to a root:

- ``root: data`` (the default): the data root, i.e. the ``data_root`` argument (the CLI's
  ``--data-root``), else ``$MAMD_DATA``, else ``./data``;
- ``root: shared``: the project's shared data folder, ``$MAMD_SHARED_DATA``, else
  ``<repository>/../shared/data``.

:func:`resolve_sequence` only resolves names and paths; :func:`open_sequence` checks that the
data is there and opens it lazily.
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional, Union

import yaml

from gtsam_mamd import CONFIG_DIR, REPO_ROOT
from gtsam_mamd.config import DatasetConfig
from gtsam_mamd.data.loaders import FORMATS, LoaderOptions, detect_format, open_source, parse_options
from gtsam_mamd.data.sequence import FrameSequence, Selection
from gtsam_mamd.errors import ConfigError, DataError

REGISTRY_PATH = CONFIG_DIR / "sequences.yaml"
DATA_ENV = "MAMD_DATA"
SHARED_DATA_ENV = "MAMD_SHARED_DATA"
DEFAULT_DATA_ROOT = Path("data")

_ENTRY_KEYS = {"format", "path", "root", "agent", "start", "stop", "max_frames", "options", "dataset"}


@dataclass(frozen=True)
class SequenceSpec:
    """A resolved sequence: where it is, how to read it, which frames to use.

    Attributes:
        name: the registry name, or the folder / file name of a direct path.
        format: a key of :data:`gtsam_mamd.data.loaders.FORMATS`.
        path: the sequence folder or video file.
        agent_id: 0-based agent id (``*_agent1`` is agent 0).
        start, stop: the frame range ``[start, stop)`` of the recording (stop None: to the end).
        max_frames: the dataset's frame limit within that range.
        options: loader options.
        registered: whether it came from the registry.
        dataset: the dataset's name, for messages.
        root_hint: how the root folder was chosen and how to change it, for messages.
    """

    name: str
    format: str
    path: Path
    agent_id: int = 0
    start: int = 0
    stop: Optional[int] = None
    max_frames: Optional[int] = None
    options: LoaderOptions = field(default_factory=LoaderOptions)
    registered: bool = False
    dataset: str = ""
    root_hint: str = ""


def find_data_root(explicit: Optional[Union[str, Path]] = None) -> tuple[Path, str]:
    """The data root and a sentence on where it came from: argument, ``$MAMD_DATA``, or ``./data``."""
    if explicit is not None:
        return Path(explicit).expanduser(), "given by --data-root"
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env).expanduser(), f"from ${DATA_ENV}"
    return DEFAULT_DATA_ROOT, f"the default ./data: no --data-root given and ${DATA_ENV} unset"


def find_shared_data_root() -> tuple[Path, str]:
    """The shared data folder: ``$MAMD_SHARED_DATA``, else ``<repository>/../shared/data``."""
    env = os.environ.get(SHARED_DATA_ENV)
    if env:
        return Path(env).expanduser(), f"from ${SHARED_DATA_ENV}"
    return (REPO_ROOT.parent / "shared" / "data").resolve(), \
        f"the default <repository>/../shared/data: ${SHARED_DATA_ENV} unset"


def _int(entry: Mapping, key: str, where: str, minimum: int) -> Optional[int]:
    value = entry.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{where}: '{key}' must be an integer >= {minimum}, got {value!r}")
    return value


def load_registry(path: Union[str, Path] = REGISTRY_PATH) -> dict[str, dict[str, Any]]:
    """The registry's entries by lower-case name, each checked for known keys and value types."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"sequence registry not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    seqs = data.get("sequences") if isinstance(data, dict) else None
    if not isinstance(seqs, dict):
        raise ConfigError(f"{path}: expected a top-level 'sequences' mapping")
    out: dict[str, dict[str, Any]] = {}
    for name, entry in seqs.items():
        where = f"{path}: sequence '{name}'"
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: expected a mapping")
        unknown = sorted(set(entry) - _ENTRY_KEYS)
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(_ENTRY_KEYS))})")
        if entry.get("format") not in FORMATS:
            raise ConfigError(f"{where}: 'format' must be one of {', '.join(FORMATS)}, got {entry.get('format')!r}")
        if not isinstance(entry.get("path"), str):
            raise ConfigError(f"{where}: 'path' must be a string")
        if entry.get("root", "data") not in ("data", "shared"):
            raise ConfigError(f"{where}: 'root' must be 'data' or 'shared', got {entry.get('root')!r}")
        for key, minimum in (("agent", 0), ("start", 0), ("stop", 1), ("max_frames", 1)):
            _int(entry, key, where, minimum)
        key = str(name).lower()
        if key in out:
            raise ConfigError(f"{where}: duplicate name (names are case-insensitive)")
        out[key] = {**entry, "name": str(name), "where": where}
    return out


def _from_registry(entry: dict[str, Any], root_arg: Optional[Union[str, Path]]) -> SequenceSpec:
    if entry.get("root", "data") == "shared":
        root, how = find_shared_data_root()
        hint = (f"the shared data folder is {root.resolve()} ({how}); set ${SHARED_DATA_ENV} to the "
                f"folder that holds '{Path(entry['path']).parts[0]}/'")
    else:
        root, how = find_data_root(root_arg)
        hint = (f"the data root is {root.resolve()} ({how}); pass --data-root DIR (or set ${DATA_ENV}) "
                f"to the folder that holds '{Path(entry['path']).parts[0]}/'")
    path = root / entry["path"]
    return SequenceSpec(
        name=entry["name"], format=entry["format"], path=path, agent_id=entry.get("agent", 0),
        start=entry.get("start") or 0, stop=entry.get("stop"), max_frames=entry.get("max_frames"),
        options=parse_options(entry.get("options"), entry["where"], base=path), registered=True,
        dataset=entry.get("dataset", Path(entry["path"]).parts[0]), root_hint=hint)


def resolve_sequence(name_or_path: Union[str, Path], data_root: Optional[Union[str, Path]] = None,
                     fmt: Optional[str] = None, options: Optional[Mapping[str, Any]] = None,
                     registry: Union[str, Path] = REGISTRY_PATH) -> SequenceSpec:
    """Resolve ``--seq``: a registered name, or an existing folder or video file.

    Args:
        name_or_path: a registry name (case-insensitive) or a path.
        data_root: the data root for registered sequences (``--data-root``); None: ``$MAMD_DATA``
            or ``./data``.
        fmt: the format of a direct path (None: auto-detect); for a registered name it must agree
            with the registry.
        options: loader options for a direct path (see :func:`~gtsam_mamd.data.loaders.parse_options`).
        registry: the registry file.

    Raises:
        DataError: an unknown name that is no existing path (close registered names are listed),
            or a format that cannot be detected.
    """
    text = str(name_or_path)
    entries = load_registry(registry)
    entry = entries.get(text.lower())
    if entry is not None:
        if fmt is not None and fmt != entry["format"]:
            raise DataError(f"sequence '{text}' is registered with format '{entry['format']}', not '{fmt}'")
        if options:
            raise DataError(f"sequence '{text}' is registered; give its options in {registry}")
        return _from_registry(entry, data_root)
    path = Path(text).expanduser()
    if not path.exists():
        close = difflib.get_close_matches(text.lower(), list(entries), n=5, cutoff=0.6)
        names = [entries[c]["name"] for c in close]
        hint = f" Close matches: {', '.join(names)}." if names else ""
        raise DataError(f"unknown sequence '{text}': not a name registered in {registry} nor an existing "
                        f"folder or video file.{hint}")
    fmt = fmt or detect_format(path)
    if fmt not in FORMATS:
        raise DataError(f"unknown dataset format '{fmt}' (known: {', '.join(FORMATS)})")
    return SequenceSpec(name=path.stem if path.is_file() else path.resolve().name, format=fmt, path=path,
                        options=parse_options(options, f"options for {path}", base=Path.cwd()),
                        dataset=path.name, root_hint="a path given directly")


def open_sequence(spec: SequenceSpec, cfg: Optional[DatasetConfig] = None) -> FrameSequence:
    """Open a resolved sequence lazily, applying the frame range, limit, ``subsample`` and ``max_frames``.

    Raises:
        DataError: for a registered sequence whose data is absent, the message says where it is
            expected and how to point the data root at it; for malformed data, it names the file.
    """
    cfg = cfg or DatasetConfig()
    if spec.registered and not spec.path.exists():
        raise DataError(f"sequence '{spec.name}' ({spec.dataset}, format {spec.format}): no data at "
                        f"{spec.path.resolve()}; {spec.root_hint}")
    source = open_source(spec.path, spec.format, spec.options)
    selection = Selection(start=spec.start, stop=spec.stop, limit=spec.max_frames,
                          stride=cfg.subsample, max_frames=cfg.max_frames)
    return FrameSequence(source, spec.name, spec.agent_id, selection)


def registered_sequences(registry: Union[str, Path] = REGISTRY_PATH) -> list[str]:
    """The registered sequence names, in registry order."""
    return [e["name"] for e in load_registry(registry).values()]
