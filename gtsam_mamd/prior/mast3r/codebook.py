"""Loading the retrieval codebook (``..._retrieval_codebook.pkl``) with a restricted unpickler.

The file is a pickle of the asmk package's codebook state, ``{'type': 'Codebook', 'params': {'size':
K}, 'state': {'centroids': (K, d) float32}}``. Unpickling can run arbitrary code, so the unpickler
admits only what rebuilds numpy arrays (``ndarray``, ``dtype``, numpy's array reconstructors and
``_codecs.encode`` for bytes); plain containers, strings and numbers need no global. Anything else is
refused before it is called.
"""

from __future__ import annotations

import codecs
import pickle
from pathlib import Path
from typing import Any, Optional

import numpy as np

try:
    from numpy._core import multiarray, numeric
except ImportError:  # numpy < 2
    from numpy.core import multiarray, numeric

from gtsam_mamd.errors import CheckpointError

#: (module, name) of every global a codebook pickle may load, and what it resolves to.
ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {
    **{(module, "_reconstruct"): multiarray._reconstruct for module in ("numpy.core.multiarray", "numpy._core.multiarray")},
    **{(module, "scalar"): multiarray.scalar for module in ("numpy.core.multiarray", "numpy._core.multiarray")},
    **{(module, "_frombuffer"): numeric._frombuffer for module in ("numpy.core.numeric", "numpy._core.numeric")},
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("_codecs", "encode"): codecs.encode,  # bytes in protocol-2 pickles
}


class _Refused(pickle.UnpicklingError):
    """The pickle asks for something outside the allow-list."""


class _ArraysOnly(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        try:
            return ALLOWED_GLOBALS[(module, name)]
        except KeyError:
            raise _Refused(f"global {module}.{name} is not allowed (only numpy arrays and plain containers)") from None

    def persistent_load(self, pid: Any) -> Any:
        raise _Refused("persistent ids are not allowed")


def safe_unpickle(path: Path) -> Any:
    """The object pickled in ``path``, admitting only numpy arrays and plain containers.

    Raises:
        CheckpointError: naming the file, when it is unreadable, not a pickle, or needs another global.
    """
    try:
        with open(path, "rb") as f:
            return _ArraysOnly(f).load()
    except _Refused as exc:
        raise CheckpointError(f"{path}: refusing to unpickle: {exc}") from None
    except (pickle.UnpicklingError, OSError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
        raise CheckpointError(f"{path}: not a readable pickle ({type(exc).__name__}: {exc})") from None


def codebook_size(value: Any) -> Optional[int]:
    """A codebook size as asmk writes it (``65536`` or ``'64k'``), as an int; None if it is neither."""
    if isinstance(value, str) and value[:-1].isdigit() and value[-1:] in ("k", "M"):
        return int(value[:-1]) * {"k": 1024, "M": 1024 ** 2}[value[-1]]
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    return None


def load_codebook(path: str | Path) -> np.ndarray:
    """The (K, d) float32 centroids of an asmk codebook pickle, unpickled safely.

    Raises:
        CheckpointError: a missing file, an unsafe or unreadable pickle, or not an asmk codebook.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no codebook file (the retrieval checkpoint's codebook must sit beside it)")
    data = safe_unpickle(path)
    state = data.get("state") if isinstance(data, dict) else None
    centroids = state.get("centroids") if isinstance(state, dict) else None
    if not isinstance(data, dict) or data.get("type") != "Codebook" or not isinstance(centroids, np.ndarray):
        raise CheckpointError(f"{path}: not an asmk codebook: expected {{'type': 'Codebook', 'state': "
                              "{'centroids': array}}")
    if centroids.dtype.kind != "f" or centroids.ndim != 2 or min(centroids.shape) < 1:
        raise CheckpointError(f"{path}: codebook centroids must be a (K, d) float array, got "
                              f"{centroids.dtype} {centroids.shape}")
    params = data.get("params")
    size = codebook_size(params.get("size")) if isinstance(params, dict) else None
    if size is not None and size != len(centroids):
        raise CheckpointError(f"{path}: codebook says size {params.get('size')!r} but holds {len(centroids)} words")
    if not np.isfinite(centroids).all():
        raise CheckpointError(f"{path}: codebook centroids contain NaN or infinite values")
    return np.ascontiguousarray(centroids, dtype=np.float32)
