"""The ``retrieval`` section: keyframe retrieval for loop edges and relocalisation, and its indexes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

#: The keyframe retrieval of :mod:`retrieval` that every agent and the server use.
RETRIEVAL_METHOD = "trainingfree-fallback"


@dataclass
class RetrievalIndexConfig:
    """Parameters of every :class:`retrieval.KeyframeIndex` (the agents' and the server's)."""

    #: Descriptors of a larger dimension are randomly projected to this many.
    proj_dim: int = 128
    #: Tokens kept per keyframe and per query (the most distinctive ones).
    max_tokens: int = 256
    #: Keyframes re-ranked per query.
    shortlist: int = 32
    #: Exponent of the selective match kernel (higher: stricter).
    alpha: float = 3.0
    #: Seed of the random projection.
    seed: int = 0


@dataclass
class RetrievalConfig:
    """Keyframe retrieval for loop edges and relocalisation (MASt3R-SLAM's ``retrieval`` section)."""

    k: int = 3
    #: Score threshold on the method's scale; None: the method's default (ASMK: 5e-3, as MASt3R-SLAM;
    #: the fallback: the prior's ``PointmapPrior.retrieval_min_score``).
    min_thresh: Optional[float] = None
    index: RetrievalIndexConfig = field(default_factory=RetrievalIndexConfig)
    #: ``asmk`` (MASt3R's retrieval head and codebook, MASt3R-SLAM's ``retrieval_database.py``) or
    #: ``trainingfree-fallback`` (raw descriptors, gtsam_mamd/prior/retrieval_method.py); None: asmk when a
    #: retrieval checkpoint is given.
    #: Recorded in every manifest; the server refuses submaps of another method.
    method: Optional[str] = None
    #: Keep the predecessor out of the k retrieval slots (every keyframe then gets up to k loop
    #: candidates); False: the predecessor takes a slot when retrieved, as MASt3R-SLAM's ``main.py``.
    exclude_predecessor: bool = False
