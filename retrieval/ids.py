"""FAISS ids for keyframes of several agents in one index, and the ID selectors that filter them.

A keyframe's FAISS id is ``agent_id << 40 | keyframe_id``: keyframe ids below 2**40 and agent ids
below 2**23 (so the id stays a non-negative int64). All keyframes of agent ``a`` lie in the id range
``[a << 40, (a + 1) << 40)``, which is what :func:`selector` filters on.
"""

from __future__ import annotations

from numbers import Integral
from typing import Iterable, Optional

import faiss
import numpy as np

AGENT_SHIFT = 40
MAX_KEYFRAME_ID = (1 << AGENT_SHIFT) - 1
MAX_AGENT_ID = (1 << (63 - AGENT_SHIFT)) - 1


def _check_int(value: object, name: str, maximum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not 0 <= int(value) <= maximum:
        raise ValueError(f"{name} must be in [0, {maximum}], got {int(value)}")
    return int(value)


def pack(agent_id: int, keyframe_id: int) -> int:
    """FAISS id of ``keyframe_id`` of ``agent_id``; ValueError if either is out of range."""
    agent = _check_int(agent_id, "agent_id", MAX_AGENT_ID)
    keyframe = _check_int(keyframe_id, "keyframe_id", MAX_KEYFRAME_ID)
    return agent << AGENT_SHIFT | keyframe


def pack_new(agent_id: int, keyframe_id: int, present) -> int:
    """:func:`pack`, refusing a keyframe already among ``present`` (the index's packed ids).

    Raises:
        ValueError: ids out of range, or the keyframe is already in the index.
    """
    fid = pack(agent_id, keyframe_id)
    if fid in present:
        raise ValueError(f"keyframe {keyframe_id} of agent {agent_id} is already in the index")
    return fid


def unpack(faiss_id: int) -> tuple[int, int]:
    """``(agent_id, keyframe_id)`` of a FAISS id made by :func:`pack`."""
    faiss_id = int(faiss_id)
    return faiss_id >> AGENT_SHIFT, faiss_id & MAX_KEYFRAME_ID


def _agent_ranges(agents: Iterable[int]) -> list[tuple[int, int]]:
    """Sorted agent ids merged into inclusive runs ``(first, last)`` of consecutive ids."""
    ordered = sorted({_check_int(a, "agent id in agents", MAX_AGENT_ID) for a in agents})
    runs: list[tuple[int, int]] = []
    for a in ordered:
        if runs and a == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], a)
        else:
            runs.append((a, a))
    return runs


def selector(agents: Optional[Iterable[int]], exclude: np.ndarray) -> Optional[faiss.IDSelector]:
    """The FAISS selector allowing the keyframes of ``agents`` (all agents if None) minus ``exclude``.

    Args:
        agents: agent ids to keep, or None for every agent; must not be empty (the caller
            answers an empty set without searching).
        exclude: (n,) int64 FAISS ids to skip.

    Returns:
        None when nothing is filtered, else an ``IDSelector`` (it keeps its parts alive itself).
    """
    allowed: Optional[faiss.IDSelector] = None
    if agents is not None:
        for first, last in _agent_ranges(agents):
            run = faiss.IDSelectorRange(first << AGENT_SHIFT, (last + 1) << AGENT_SHIFT)
            allowed = run if allowed is None else faiss.IDSelectorOr(allowed, run)
        if allowed is None:
            raise ValueError("agents must not be empty")
    if exclude.size == 0:
        return allowed
    kept = faiss.IDSelectorNot(faiss.IDSelectorBatch(np.ascontiguousarray(exclude, dtype=np.int64)))
    return kept if allowed is None else faiss.IDSelectorAnd(allowed, kept)
