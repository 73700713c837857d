"""Index directories on disk: ``meta.json``, ``arrays.npz`` and ``global.faiss``, written atomically.

:func:`write` builds the directory under a temporary name beside ``path`` and renames it into place,
so a reader never sees a half-written index. When ``path`` already holds an index, the old directory
is first renamed aside and removed after the new one is in place (a crash between those two renames
leaves the previous index under ``.<name>.*.old``). :func:`read` checks that the three files exist and
parse, raising :class:`~retrieval.errors.IndexFileError` naming the directory and file otherwise.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import faiss
import numpy as np

from .errors import IndexFileError

META = "meta.json"
ARRAYS = "arrays.npz"
GLOBAL = "global.faiss"


def _write_synced(path: Path, write: Any) -> None:
    with open(path, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())


def write(path: Path, meta: dict, arrays: dict[str, np.ndarray], index: faiss.Index) -> Path:
    """Write an index directory at ``path`` atomically; returns ``path``.

    Raises:
        IndexFileError: ``path`` exists and is not an index directory (it is never overwritten).
    """
    path = Path(path)
    if path.exists() and not (path.is_dir() and (path / META).is_file()):
        raise IndexFileError(f"{path} exists and is not a retrieval index directory; not overwriting it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        _write_synced(tmp / ARRAYS, lambda f: np.savez(f, **arrays))
        faiss.write_index(index, str(tmp / GLOBAL))
        _write_synced(tmp / META, lambda f: f.write(json.dumps(meta, indent=2).encode()))
        if path.exists():
            old = tmp.with_suffix(".old")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def read(path: Path) -> tuple[dict, dict[str, np.ndarray], faiss.Index]:
    """``(meta, arrays, faiss index)`` of the index directory at ``path``.

    Raises:
        IndexFileError: the directory or one of its files is missing or does not parse.
    """
    path = Path(path)
    if not path.is_dir():
        raise IndexFileError(f"retrieval index {path}: no such directory")
    for name in (META, ARRAYS, GLOBAL):
        if not (path / name).is_file():
            raise IndexFileError(f"retrieval index {path}: missing {name}")
    try:
        meta = json.loads((path / META).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise IndexFileError(f"retrieval index {path}: unreadable {META} ({e})") from None
    if not isinstance(meta, dict):
        raise IndexFileError(f"retrieval index {path}: {META} is not a JSON object")
    try:
        with np.load(path / ARRAYS, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise IndexFileError(f"retrieval index {path}: corrupt {ARRAYS} ({e})") from None
    try:
        index = faiss.read_index(str(path / GLOBAL))
    except RuntimeError as e:
        reason = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise IndexFileError(f"retrieval index {path}: corrupt {GLOBAL} ({reason})") from None
    return meta, arrays, index
