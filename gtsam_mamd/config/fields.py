"""Writing a mapping (YAML, an override, a manifest's ``config``) into a config dataclass, checking
every name and converting every value to its field's type."""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from gtsam_mamd.errors import ConfigError

#: Keys that earlier versions wrote and this one no longer has (dotted key: why). A recorded config
#: (a manifest's) drops them; a user's file or override naming one is an error that says so.
RETIRED_KEYS = {
    "dataset.img_downsample": "it was read but never used (the network resolution is dataset.img_size)",
}


def coerce(value: Any, typ: Any, where: str) -> Any:
    """Convert a YAML scalar (or list) to the dataclass field's type, or raise ConfigError."""
    origin = get_origin(typ)
    if origin is Union:
        args = [a for a in get_args(typ) if a is not type(None)]
        if value is None:
            return None
        return coerce(value, args[0], where)
    if origin is Literal:
        choices = get_args(typ)
        if value not in choices:
            raise ConfigError(f"{where}: expected one of {', '.join(map(str, choices))}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        item = get_args(typ)[0]
        return tuple(coerce(v, item, f"{where}[{k}]") for k, v in enumerate(value))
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


def merge(obj: Any, data: dict, where: str, path: str = "", recorded: bool = False) -> Any:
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
            changes[key] = merge(current, value, f"{where}.{key}", dotted, recorded)
        else:
            changes[key] = coerce(value, hints[key], f"{where}.{key}")
    try:
        return dataclasses.replace(obj, **changes)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
