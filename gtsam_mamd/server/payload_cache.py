"""The server's keyframes within a memory budget: decoded on demand, kept in a byte-bounded LRU cache.

The fusion needs a keyframe's dense payload (canonical pointmap, confidence, image, the prior's
encoding) only while it decodes, aligns, scores or solves an edge of that keyframe. The submaps
are read lazily (:func:`gtsam_mamd.submap.reader.read_submap` with ``lazy``), so the payloads stay
in the submap store, and :class:`KeyframeMap` rebuilds a keyframe from its rows when it is asked
for one, through a :class:`PayloadCache` that holds at most ``server.memory_budget`` megabytes of
decoded keyframes and evicts the least recently used. Poses and retrieval descriptors are small
and stay in memory, so the stages that only need those never decode a payload.

A keyframe is decoded again only after it was evicted; with a budget that holds every keyframe (or
none set) each one is decoded at most once per fusion. Decoding is deterministic, so a budgeted
fusion gives the same results as an unbounded one, bit for bit.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable, Iterator, MutableMapping, Optional, Union

import numpy as np

from gtsam_mamd.frontend.keyframes import Keyframe

#: Bytes per megabyte of ``server.memory_budget``.
MB = 10 ** 6


def budget_bytes(memory_budget_mb: Optional[float]) -> Optional[int]:
    """``server.memory_budget`` (megabytes; None or 0: unbounded) in bytes, or None when unbounded."""
    if not memory_budget_mb:
        return None
    return int(float(memory_budget_mb) * MB)


def keyframe_nbytes(kf: Keyframe) -> int:
    """Bytes of a keyframe's dense payload: pointmap, confidences, image and encoding arrays."""
    enc = kf.frame.encoding
    n = kf.pointmap.X.nbytes + kf.pointmap.C_sum.nbytes + np.asarray(kf.frame.rgb).nbytes
    if enc is not None:
        n += sum(int(getattr(a, "nbytes", 0)) for a in enc.arrays.values())
    return int(n)


class PayloadCache:
    """Decoded keyframes by global id, least recently used evicted first, within ``budget`` bytes.

    Args:
        budget: bytes the cache may hold (None: unbounded). A keyframe larger than the whole
            budget is handed out but not kept.

    Attributes:
        held: bytes held now; ``peak``: the most ever held (never above the budget).
        decoded: keyframes decoded (misses); ``hits``: lookups served from the cache;
            ``evicted``: keyframes dropped to stay within the budget.
        decodes: global id -> times decoded.
    """

    def __init__(self, budget: Optional[int] = None):
        self.budget = budget
        self._items: OrderedDict[int, tuple[Keyframe, int]] = OrderedDict()
        self.held = self.peak = 0
        self.decoded = self.hits = self.evicted = 0
        self.decodes: dict[int, int] = {}

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, gid: int) -> bool:
        return gid in self._items

    def get(self, gid: int, decode: Callable[[], Keyframe]) -> Keyframe:
        """Keyframe ``gid`` from the cache, or decoded by ``decode`` and kept while it fits."""
        if gid in self._items:
            self._items.move_to_end(gid)
            self.hits += 1
            return self._items[gid][0]
        kf = decode()
        self.decoded += 1
        self.decodes[gid] = self.decodes.get(gid, 0) + 1
        size = keyframe_nbytes(kf)
        if self.budget is not None and size > self.budget:
            return kf
        while self.budget is not None and self._items and self.held + size > self.budget:
            _, (_, old) = self._items.popitem(last=False)
            self.held -= old
            self.evicted += 1
        self._items[gid] = (kf, size)
        self.held += size
        self.peak = max(self.peak, self.held)
        return kf

    def stats(self) -> dict:
        """Budget, peak and current bytes, decodes, hits and evictions (for the fusion report)."""
        return {"budget_bytes": self.budget, "peak_bytes": self.peak, "held_bytes": self.held,
                "decoded": self.decoded, "hits": self.hits, "evicted": self.evicted,
                "max_decodes": max(self.decodes.values(), default=0)}


@dataclass(frozen=True)
class _Lazy:
    """A keyframe left in the store: how to decode it, and what stays in memory."""

    decode: Callable[[], Keyframe]
    T_wc: np.ndarray
    retrieval: np.ndarray


class KeyframeMap(MutableMapping[int, Keyframe]):
    """Global id -> keyframe, each either resident (set directly) or decoded on access through a cache.

    Args:
        cache: the cache of decoded keyframes (default: unbounded).
    """

    def __init__(self, cache: Optional[PayloadCache] = None):
        self.cache = PayloadCache() if cache is None else cache
        self._entries: dict[int, Union[Keyframe, _Lazy]] = {}

    def add_lazy(self, gid: int, decode: Callable[[], Keyframe], T_wc: np.ndarray, retrieval: np.ndarray) -> None:
        """Register keyframe ``gid``: ``decode`` rebuilds it; its pose and retrieval descriptors stay here."""
        self._entries[gid] = _Lazy(decode, np.asarray(T_wc, dtype=np.float64), retrieval)

    def pose(self, gid: int) -> np.ndarray:
        """Keyframe ``gid``'s (4, 4) camera-to-world pose in its agent's frame, without decoding it."""
        return self._entries[gid].T_wc

    def retrieval(self, gid: int) -> np.ndarray:
        """Keyframe ``gid``'s (T, d) retrieval descriptors, without decoding it."""
        e = self._entries[gid]
        return e.retrieval if isinstance(e, _Lazy) else e.frame.encoding.retrieval

    def __getitem__(self, gid: int) -> Keyframe:
        e = self._entries[gid]
        return self.cache.get(gid, e.decode) if isinstance(e, _Lazy) else e

    def __setitem__(self, gid: int, kf: Keyframe) -> None:
        self._entries[gid] = kf

    def __delitem__(self, gid: int) -> None:
        del self._entries[gid]

    def __contains__(self, gid: object) -> bool:
        return gid in self._entries

    def __iter__(self) -> Iterator[int]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)
