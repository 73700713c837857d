"""Keyframe retrieval over the keyframes of several agents, by two methods behind one API.

- :class:`KeyframeIndex` (``trainingfree-fallback``): any (T, dim) float descriptors per keyframe, a
  FAISS shortlist by mean descriptor re-ranked by a selective match kernel, scores in [0, 1]
  (:mod:`retrieval.scoring`).
- :class:`AsmkIndex` (``asmk``): MASt3R-SfM's ASMK over a visual-word :class:`Codebook`, with FAISS
  assigning descriptors to words, scores in [0, 1] on the ASMK scale (:mod:`retrieval.asmk`).

Both answer ``add(keyframe_id, agent_id, descriptors)``, ``query(descriptors, k, min_score, exclude,
agents)`` with :class:`Hit` objects, and ``save(path)``; :func:`load_index` reads either back. This
package depends only on numpy and faiss.
"""

from pathlib import Path
from typing import Optional, Union

from . import storage
from .asmk import FORMAT as ASMK_FORMAT
from .asmk import AsmkIndex, Codebook
from .descriptors import unpack_binary
from .errors import IndexFileError
from .index import KeyframeIndex
from .query import Hit


def load_index(path: Union[str, Path], codebook: Optional[Codebook] = None) -> Union[KeyframeIndex, AsmkIndex]:
    """Read an index saved by either class; an ASMK index needs the ``codebook`` it was built with.

    Raises:
        IndexFileError: as the classes' ``load``, or an ASMK index and no codebook.
    """
    fmt = storage.read_meta(Path(path)).get("format")
    if fmt == ASMK_FORMAT:
        if codebook is None:
            raise IndexFileError(f"retrieval index {path}: an ASMK index; loading it needs its codebook")
        return AsmkIndex.load(path, codebook)
    return KeyframeIndex.load(path)


__all__ = ["AsmkIndex", "Codebook", "Hit", "IndexFileError", "KeyframeIndex", "load_index", "unpack_binary"]
