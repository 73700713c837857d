"""Keyframe retrieval: a FAISS-backed index over per-keyframe local descriptors, for several agents.

``KeyframeIndex(dim)`` takes any (T, dim) float descriptors per keyframe, answers
``query(descriptors, k, min_score, exclude, agents)`` with :class:`Hit` objects scored in [0, 1], and
saves to / loads from a directory. This package depends only on numpy and faiss.
"""

from .descriptors import unpack_binary
from .errors import IndexFileError
from .index import Hit, KeyframeIndex

__all__ = ["Hit", "IndexFileError", "KeyframeIndex", "unpack_binary"]
