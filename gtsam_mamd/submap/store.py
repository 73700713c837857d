"""Storage behind submaps and outputs: local paths or fsspec URLs, with atomic single-file writes."""

from __future__ import annotations

import io
import os
import uuid
from typing import Optional, Union

import fsspec
import numpy as np
from fsspec.implementations.local import LocalFileSystem


class Store:
    """A folder on any fsspec filesystem (``/path``, ``file://``, ``s3://``, ``memory://`` ...).

    Args:
        url: the folder's location.
    """

    def __init__(self, url: Union[str, os.PathLike]):
        self.url = os.fspath(url)
        self.fs, self.root = fsspec.core.url_to_fs(self.url)
        self.local = isinstance(self.fs, LocalFileSystem)

    def path(self, rel: str) -> str:
        """The filesystem path of ``rel`` (what ``fs`` takes)."""
        return f"{self.root.rstrip('/')}/{rel}" if rel else self.root

    def url_of(self, rel: str) -> str:
        """The URL of ``rel`` as the user gave the folder (for messages and reports)."""
        return f"{self.url.rstrip('/')}/{rel}" if rel else self.url

    def exists(self, rel: str = "") -> bool:
        return bool(self.fs.exists(self.path(rel)))

    def read_bytes(self, rel: str, max_bytes: Optional[int] = None) -> bytes:
        """The file's bytes; with ``max_bytes``, at most ``max_bytes + 1`` of them (so longer is detectable)."""
        with self.fs.open(self.path(rel), "rb") as f:
            return f.read() if max_bytes is None else f.read(max_bytes + 1)

    def write_bytes(self, rel: str, data: bytes) -> None:
        """Write one file atomically: temporary name + rename locally, one PUT on object stores."""
        target = self.path(rel)
        parent = target.rsplit("/", 1)[0]
        if parent:
            self.fs.makedirs(parent, exist_ok=True)
        if not self.local:
            self.fs.pipe_file(target, data)
            return
        tmp = f"{target}.tmp-{uuid.uuid4().hex[:8]}"
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)

    def listdir(self, rel: str = "") -> list[str]:
        """Names (not paths) of the entries of a sub-folder; empty if it does not exist."""
        if not self.exists(rel):
            return []
        return sorted(p.rstrip("/").rsplit("/", 1)[-1] for p in self.fs.ls(self.path(rel), detail=False))

    def remove(self, rel: str) -> None:
        if self.exists(rel):
            self.fs.rm(self.path(rel), recursive=True)

    def child(self, rel: str) -> "Store":
        return Store(self.url.rstrip("/") + "/" + rel)


def npz_bytes(arrays: dict[str, np.ndarray], compress: bool = True) -> bytes:
    """An ``.npz`` archive in memory."""
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, **arrays)
    return buf.getvalue()
