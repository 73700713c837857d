"""Per-keyframe reads of a submap's payload arrays, straight from the store.

A submap's dense arrays (pointmaps, confidences, images, the prior's encodings) are ``.npy``
members of ``keyframes.npz`` and ``encodings.npz``, stacked over keyframes (or concatenated with
row offsets when their shapes differ). :class:`PayloadRows` reads one keyframe's rows of one
member on demand: for a member stored uncompressed (how :mod:`gtsam_mamd.submap.writer` writes
them), a seek to ``row * row bytes`` past the member's start and one read; for a compressed member
(older submaps), the member is decompressed from its start up to the row, in constant memory.

:class:`PayloadFile` is the open payload file the rows read from. On a local store it keeps one
file handle open for as long as the submap is in use, so a payload folder that its agent replaces
(and deletes) while the server is reading stays readable; on other stores every read opens the file,
and a payload gone meanwhile is a :class:`~gtsam_mamd.errors.PayloadGoneError` naming it (``fuse --watch``
then fuses again at its next poll).
"""

from __future__ import annotations

import struct
import zipfile
from typing import BinaryIO, Iterator, Optional, Sequence

import numpy as np

from gtsam_mamd.errors import PayloadGoneError, SubmapError
from gtsam_mamd.submap.store import Store

#: The fixed part of a zip local file header: signature, versions, flags, ..., name and extra lengths.
_LOCAL_HEADER = struct.Struct("<4s5H3L2H")


class PayloadFile:
    """One payload file of a submap, opened for reads of byte ranges.

    Args:
        store: the submap's folder.
        rel: the file's path inside it.
    """

    def __init__(self, store: Store, rel: str):
        self.store, self.rel = store, rel
        self.where = store.url_of(rel)
        self._kept: Optional[BinaryIO] = self._open() if store.local else None

    def _open(self) -> BinaryIO:
        try:
            return self.store.fs.open(self.store.path(self.rel), "rb")
        except FileNotFoundError:
            raise self.gone() from None

    def gone(self) -> PayloadGoneError:
        return PayloadGoneError(f"{self.where}: the payload is gone (its agent published a newer one while it was "
                                "being read); fuse again")

    def handle(self) -> BinaryIO:
        """A seekable handle: the kept one (local stores) or a new one, which the caller closes."""
        return self._kept if self._kept is not None else self._open()

    def release(self, f: BinaryIO) -> None:
        """End a read begun with :meth:`handle`."""
        if f is not self._kept:
            f.close()

    def close(self) -> None:
        if self._kept is not None:
            self._kept.close()
            self._kept = None


class PayloadRows(Sequence[np.ndarray]):
    """The per-keyframe rows of one checked ``.npy`` member, read on each access.

    Args:
        source: the payload file.
        info: the member's zip entry.
        header: bytes of its npy header.
        shape, dtype: the member's array (C order).
        offsets: (K + 1,) first-axis row offsets of ragged storage (row k is ``offsets[k]:offsets[k+1]``),
            or None: row k is ``array[k]``.
    """

    def __init__(self, source: PayloadFile, info: zipfile.ZipInfo, header: int, shape: tuple[int, ...],
                 dtype: np.dtype, offsets: Optional[np.ndarray] = None):
        self.source, self.info, self.header = source, info, int(header)
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)
        self.offsets = None if offsets is None else np.asarray(offsets, dtype=np.int64)
        self.row_bytes = int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize
        self._start: Optional[int] = None
        self.reads = 0

    def __len__(self) -> int:
        return self.shape[0] if self.offsets is None else len(self.offsets) - 1

    def _span(self, k: int) -> tuple[int, int]:
        """(first row, rows) of keyframe k along the first axis."""
        if self.offsets is None:
            return k, 1
        return int(self.offsets[k]), int(self.offsets[k + 1] - self.offsets[k])

    def _data_start(self, f: BinaryIO) -> int:
        """Where an uncompressed member's bytes begin in the file (after its local header)."""
        if self._start is None:
            f.seek(self.info.header_offset)
            fixed = f.read(_LOCAL_HEADER.size)
            if len(fixed) != _LOCAL_HEADER.size or fixed[:4] != b"PK\x03\x04":
                raise SubmapError(f"{self.source.where}: member '{self.info.filename}' has no local zip header")
            name_len, extra_len = _LOCAL_HEADER.unpack(fixed)[-2:]
            self._start = self.info.header_offset + _LOCAL_HEADER.size + name_len + extra_len
        return self._start

    def __getitem__(self, k):  # type: ignore[override]
        if not isinstance(k, (int, np.integer)):
            raise TypeError("payload rows are read one keyframe at a time")
        k = int(k) + (len(self) if k < 0 else 0)
        if not 0 <= k < len(self):
            raise IndexError(k)
        first, n = self._span(k)
        offset, size = self.header + first * self.row_bytes, n * self.row_bytes
        f = self.source.handle()
        try:
            if self.info.compress_type == zipfile.ZIP_STORED:
                f.seek(self._data_start(f) + offset)
                blob = f.read(size)
            else:
                with zipfile.ZipFile(f) as z, z.open(self.info.filename) as m:
                    m.seek(offset)
                    blob = m.read(size)
        except FileNotFoundError:
            raise self.source.gone() from None
        except (OSError, zipfile.BadZipFile, EOFError) as exc:
            raise SubmapError(f"{self.source.where}: cannot read keyframe {k} of '{self.info.filename}' ({exc})") from None
        finally:
            self.source.release(f)
        if len(blob) != size:
            raise SubmapError(f"{self.source.where}: '{self.info.filename}' is truncated at keyframe {k}")
        self.reads += 1
        row = np.frombuffer(bytearray(blob), dtype=self.dtype).reshape((n,) + self.shape[1:])
        return row if self.offsets is not None else row[0]

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[k] for k in range(len(self)))

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = np.stack(list(self)) if len(self) else np.zeros(self.shape, self.dtype)
        return out if dtype is None else out.astype(dtype)
