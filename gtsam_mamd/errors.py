"""User-facing errors: the CLI prints their message and exits non-zero, with no traceback."""


class MamdError(Exception):
    """An error caused by the user's input (a path, a value, a file), with a message that names it."""


class DataError(MamdError):
    """A dataset, frame or file that is missing, malformed or inconsistent."""


class ConfigError(MamdError):
    """An unknown key, a bad value or an unreadable YAML file in the configuration."""


class CheckpointError(MamdError):
    """A model checkpoint that is missing, not a checkpoint, or of an unexpected architecture."""


class SubmapError(MamdError):
    """A submap directory that is missing, incomplete, of another format version or corrupted."""


class PayloadGoneError(SubmapError):
    """A submap payload that was removed while it was being read (its agent published a newer one)."""


class MapError(MamdError):
    """A map (fused folder) that is missing, changed, of another version, or made otherwise than the run."""
