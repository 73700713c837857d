"""A pair cache that survives the server: every decoded pair is also written to a folder.

``fuse --watch`` keeps its decoded keyframe pairs in ``<out>/pair_cache/`` (or ``--cache``), one
``.npz`` per pair, each written atomically (:meth:`gtsam_mamd.submap.store.Store.write_bytes`), as
soon as its batch is matched. A watcher that is killed and started again loads them, so it decodes
no cached pair a second time. The folder also holds ``watch.json``: which submap payloads the last
*published* fusion used and its keyframe poses, written after that fusion's ``report.json``, so a
restarted watcher resumes from there (see :mod:`.watch`).
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from typing import Optional, Union

import numpy as np
import torch

from gtsam_mamd.errors import MamdError
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.server.buffer import KeyframeKey
from gtsam_mamd.server.loops import PairCache
from gtsam_mamd.submap.store import Store, npz_bytes

STATE = "watch.json"
_FIELDS = ("idx_i2j", "valid_j", "Q_j", "idx_j2i", "valid_i", "Q_i")


def pair_file(key_i: KeyframeKey, key_j: KeyframeKey) -> str:
    """The file name of a pair's matches (in a cache folder, or a map's ``pairs/``)."""
    return f"{key_i[0]}.{int(key_i[1])}--{key_j[0]}.{int(key_j[1])}.npz"


def pair_bytes(key_i: KeyframeKey, key_j: KeyframeKey, edge: Edge) -> bytes:
    """One pair's matches (``edge``: i is ``key_i``, j is ``key_j``) as an uncompressed ``.npz`` (about
    18 bytes per pixel; zlib saves 40 % at the cost of the writes' time)."""
    return npz_bytes({**edge.to_arrays(), "agent_i": np.array(key_i[0]), "kf_i": np.array(key_i[1]),
                      "agent_j": np.array(key_j[0]), "kf_j": np.array(key_j[1]), "kind": np.array(edge.kind)},
                     compress=False)


def read_pair(blob: bytes, device: Union[str, torch.device] = "cpu") -> tuple[KeyframeKey, KeyframeKey, Edge]:
    """The keys and matches of a :func:`pair_bytes` blob (node ids -1).

    Raises:
        ValueError: not such a blob.
    """
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            key_i = (str(z["agent_i"]), int(z["kf_i"]))
            key_j = (str(z["agent_j"]), int(z["kf_j"]))
            arrays = {k: torch.as_tensor(z[k], device=device) for k in _FIELDS}
            kind = str(z["kind"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"not a stored keyframe pair ({exc})") from None
    return key_i, key_j, Edge(-1, -1, **arrays, kind=kind)


class PersistentPairCache(PairCache):
    """A :class:`PairCache` backed by a folder (path or fsspec URL); loads what the folder holds.

    Args:
        url: the folder.
        device: where loaded matches are placed.
    """

    def __init__(self, url: Union[str, os.PathLike], device: Union[str, torch.device] = "cpu") -> None:
        super().__init__()
        self.store = Store(url)
        self.device = torch.device(device)
        self.loaded = 0
        for name in self.store.listdir():
            if name.endswith(".npz"):  # temporary files of a killed write end in .tmp-<id>
                self._load(name)

    def _load(self, name: str) -> None:
        try:
            key_i, key_j, edge = read_pair(self.store.read_bytes(name), self.device)
        except (OSError, ValueError):
            return  # unreadable: decoded again when needed
        super().put(key_i, key_j, edge)
        self.loaded += 1

    def put(self, key_i: KeyframeKey, key_j: KeyframeKey, edge: Edge) -> None:
        super().put(key_i, key_j, edge)
        self.store.write_bytes(pair_file(key_i, key_j), pair_bytes(key_i, key_j, edge))

    def read_state(self) -> Optional[dict]:
        """The watch state saved with the last published fusion, or None."""
        if not self.store.exists(STATE):
            return None
        try:
            return json.loads(self.store.read_bytes(STATE))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise MamdError(f"{self.store.url}/{STATE}: not valid JSON ({exc}); delete it to start afresh") from None

    def write_state(self, state: dict) -> None:
        self.store.write_bytes(STATE, json.dumps(state).encode())

