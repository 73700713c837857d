"""What both retrieval indexes share: the :class:`Hit` they return and the checks of query arguments."""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral, Real
from typing import Iterable, Optional

import numpy as np

from . import ids


@dataclass(frozen=True)
class Hit:
    """A retrieved keyframe and its similarity score (the index's own scale, in [0, 1])."""

    keyframe_id: int
    agent_id: int
    score: float


def positive_int(value: object, name: str) -> int:
    """``value`` as an int; ValueError naming ``name`` unless it is an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, Integral) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def finite_number(value: object, name: str) -> float:
    """``value`` as a float; ValueError naming ``name`` unless it is a finite real number."""
    if isinstance(value, bool) or not isinstance(value, Real) or not np.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _pair(value: object) -> tuple[int, int]:
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ValueError(f"exclude must hold (agent_id, keyframe_id) pairs, got {value!r}")
    return value[0], value[1]


def excluded_ids(exclude: Iterable[tuple[int, int]]) -> np.ndarray:
    """(n,) int64 FAISS ids of ``(agent_id, keyframe_id)`` pairs."""
    return np.array([ids.pack(*_pair(pair)) for pair in exclude], dtype=np.int64)


def agent_list(agents: object) -> Optional[list[int]]:
    """Validated agent ids of a query's ``agents`` argument (None: every agent)."""
    if agents is None:
        return None
    if isinstance(agents, (Integral, str, bytes)) or not isinstance(agents, Iterable):
        raise ValueError(f"agents must be an iterable of agent ids (e.g. [a]) or None, got {agents!r}")
    return [ids.pack(a, 0) >> ids.AGENT_SHIFT for a in agents]


def ranked_hits(fids: np.ndarray, values: np.ndarray, k: int, min_score: float) -> list[Hit]:
    """The best ``k`` of (n,) FAISS ids scored (n,), best first, ties by id, keeping score > min_score."""
    ranked = sorted(zip(fids.tolist(), values.tolist()), key=lambda hit: (-hit[1], hit[0]))
    hits = []
    for fid, value in ranked[:k]:
        if value > min_score:
            agent_id, keyframe_id = ids.unpack(fid)
            hits.append(Hit(keyframe_id=keyframe_id, agent_id=agent_id, score=float(value)))
    return hits


class KeyframeSet:
    """The keyframe bookkeeping both indexes share: FAISS ids ``_ids`` in insertion order, ``_rows`` id -> row."""

    _ids: list[int]
    _rows: dict[int, int]

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, key: tuple[int, int]) -> bool:
        """Whether ``(agent_id, keyframe_id)`` is in the index."""
        return ids.pack(*key) in self._rows

    def keyframes(self) -> list[tuple[int, int]]:
        """``(agent_id, keyframe_id)`` of every keyframe, in insertion order."""
        return [ids.unpack(i) for i in self._ids]
