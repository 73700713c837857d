"""Defences of the submap reader against untrusted submaps (shared storage written by other machines).

A manifest is input, not truth. Before a byte of payload is read:

- every file name it lists (and its payload folder) must be a plain relative path inside the submap:
  no ``..`` component, no absolute path, no drive letter, no URL scheme, no backslash;
- every file must be at most :attr:`ReaderLimits.max_payload_bytes` long, as listed, and is read
  with that cap (a file longer than listed is not read to its end);
- every ``.npz`` member is checked from its zip entry and its ``.npy`` header alone (no array data
  decompressed): a plain numeric dtype, an uncompressed size within the cap, a header whose shape
  accounts for exactly the member's uncompressed size, and, where the format fixes it, the shape
  implied by the manifest's keyframe and frame counts and its camera's size.

So a decompression bomb, a header claiming 10^12 elements or a name such as ``../other/data-x``
costs a few bytes of reading and ends in a :class:`~gtsam_mamd.errors.SubmapError` naming the
submap.
"""

from __future__ import annotations

import io
import re
import zipfile
from dataclasses import dataclass
from typing import BinaryIO, Callable, Mapping, Optional

import numpy as np

from gtsam_mamd.errors import SubmapError

#: Dtype kinds an array of a submap may have: bool, signed/unsigned integer, float, unicode (names).
_KINDS = set("biufU")
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


@dataclass(frozen=True)
class ReaderLimits:
    """Bounds on what one submap may make the reader load (``server.max_submap_keyframes`` etc.).

    Attributes:
        max_keyframes: keyframes per submap.
        max_payload_bytes: bytes per payload file, as stored and (for ``.npz``) each member uncompressed.
    """

    max_keyframes: int = 100_000
    max_payload_bytes: int = 2 ** 31


def check_name(where: str, rel: object) -> str:
    """``rel`` if it is a safe relative file name inside the submap, else SubmapError naming ``where``."""
    if not isinstance(rel, str) or not rel:
        raise SubmapError(f"{where}: file name {rel!r} in the manifest is not a non-empty string")
    parts = rel.split("/")
    if (rel.startswith("/") or "\\" in rel or "\x00" in rel or _SCHEME.match(rel)
            or any(p in ("", ".", "..") for p in parts)):
        raise SubmapError(f"{where}: refused file name {rel!r} in the manifest (only plain relative paths inside "
                          f"the submap are read: no '..', absolute path or URL scheme)")
    return rel


def _header(z: zipfile.ZipFile, info: zipfile.ZipInfo) -> tuple[tuple[int, ...], np.dtype, int, bool]:
    """(shape, dtype, header bytes, Fortran order) of one ``.npy`` member, reading only its header."""
    with z.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"npy format version {version}")
        return tuple(int(n) for n in shape), dtype, f.tell(), bool(fortran)


def check_members(z: zipfile.ZipFile, where: str, limits: ReaderLimits,
                  expected: Callable[[dict], Mapping[str, tuple[tuple[int, ...], Optional[str]]]] = lambda h: {}
                  ) -> dict[str, tuple[tuple[int, ...], np.dtype, zipfile.ZipInfo, int, bool]]:
    """Every member of an open ``.npz`` archive checked from its zip entry and npy header alone.

    Args:
        z: the open archive.
        where: the submap and file, for messages.
        limits: the per-payload byte cap.
        expected: given the headers (name -> (shape, dtype)), member name -> (shape, dtype string or
            None for any) it must have; other members may have any shape.

    Returns:
        member name -> (shape, dtype, zip entry, npy header bytes, Fortran order).

    Raises:
        SubmapError: an object or otherwise odd dtype, a header that does not match the member's
            size, a size over the cap, or a shape or dtype not as expected.
    """
    cap = int(limits.max_payload_bytes)
    infos = z.infolist()
    total = sum(i.file_size for i in infos)
    if total > cap:
        raise SubmapError(f"{where}: members would decompress to {total} bytes, over the limit of {cap} "
                          "(server.max_payload_bytes)")
    headers = {}
    for info in infos:
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        try:
            shape, dtype, header, fortran = _header(z, info)
        except Exception as exc:  # noqa: BLE001 -- any malformed header is the submap's fault
            raise SubmapError(f"{where}: member '{name}' has no valid npy header ({exc})") from None
        if dtype.kind not in _KINDS or dtype.hasobject or dtype.fields is not None:
            raise SubmapError(f"{where}: array '{name}' has unsupported dtype {dtype}")
        n = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if n > cap or header + n != info.file_size:
            raise SubmapError(f"{where}: array '{name}' header claims shape {shape} of {dtype} ({n} bytes), "
                              f"but the member holds {info.file_size - header} bytes (limit {cap})")
        headers[name] = (shape, dtype, info, header, fortran)
    for name, (want_shape, want_dtype) in expected({k: v[:2] for k, v in headers.items()}).items():
        if name not in headers:
            continue
        shape, dtype = headers[name][:2]
        if shape != tuple(want_shape) or (want_dtype is not None and dtype != np.dtype(want_dtype)):
            raise SubmapError(f"{where}: array '{name}' is {dtype}{list(shape)}, expected "
                              f"{want_dtype or dtype}{list(want_shape)}")
    return headers


def read_member(z: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, where: str) -> np.ndarray:
    """One checked member's whole array."""
    try:
        with z.open(info) as f:
            return np.lib.format.read_array(f, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001
        raise SubmapError(f"{where}: array '{name}' does not decode ({exc})") from None


def open_npz(file: BinaryIO, where: str) -> zipfile.ZipFile:
    """The archive in ``file`` (bytes in memory or an open, seekable file), or SubmapError."""
    try:
        return zipfile.ZipFile(file)
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise SubmapError(f"{where}: not an npz archive ({exc})") from None


def load_npz_checked(blob: bytes, where: str, limits: ReaderLimits,
                     expected: Callable[[dict], Mapping[str, tuple[tuple[int, ...], Optional[str]]]] = lambda h: {}
                     ) -> dict[str, np.ndarray]:
    """Arrays of an ``.npz`` payload after checking every member before decompressing it
    (:func:`check_members`).

    Raises:
        SubmapError: not a zip of ``.npy`` members, or a member :func:`check_members` refuses.
    """
    with open_npz(io.BytesIO(blob), where) as z:
        headers = check_members(z, where, limits, expected)
        return {name: read_member(z, h[2], name, where) for name, h in headers.items()}


def keyframe_shapes(K: int, H: int, W: int) -> dict[str, tuple[tuple[int, ...], Optional[str]]]:
    """Shapes and dtypes of ``keyframes.npz`` for K keyframes of H x W pixels (see the format)."""
    return {"kf_id": ((K,), None), "frame_index": ((K,), None), "timestamp": ((K,), None), "N": ((K,), None),
            "T_wc": ((K, 4, 4), "float64"), "X": ((K, H, W, 3), "float16"), "C": ((K, H, W), "float16"),
            "rgb": ((K, H, W, 3), "uint8")}


def frame_shapes(F: int) -> dict[str, tuple[tuple[int, ...], Optional[str]]]:
    """Shapes of ``frames.npz`` for F frames."""
    return {"frame_index": ((F,), None), "timestamp": ((F,), None), "kf": ((F,), None),
            "T_kf": ((F, 4, 4), "float64"), "status": ((F,), None)}
