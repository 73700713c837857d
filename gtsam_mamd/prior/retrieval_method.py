"""Which keyframe retrieval a run uses (``retrieval.method``), its score threshold, and its index.

Two methods, one interface (``add`` / ``query`` / ``save`` of :mod:`retrieval`):

- ``asmk``: the paper's (MASt3R-SfM's training-free retrieval, spec §7.1). The ``mast3r`` prior runs
  MASt3R's retrieval head on the encoder tokens (gtsam_mamd/prior/mast3r/retrieval.py) and the index
  is :class:`retrieval.AsmkIndex` over the 64k-word codebook. Scores are ASMK similarities in [0, 1]
  (a keyframe queried against itself scores well below 1, as the query uses 5 words per token and
  the database 1); MASt3R-SLAM keeps hits above **5e-3**, the default here.
- ``trainingfree-fallback``: the prior's raw descriptors (the ``mast3r`` prior's 300 encoder tokens of
  largest norm, RootSIFT, the simulated prior's tokens) in :class:`retrieval.KeyframeIndex`: a FAISS
  shortlist re-ranked by a selective match kernel, scores in [0, 1] (retrieval/scoring.py), with the
  prior's own default threshold (``PointmapPrior.retrieval_min_score``, 0.1 for encoder tokens).

The method is ``asmk`` when the prior carries the retrieval model (a retrieval checkpoint was given),
else the fallback, unless ``retrieval.method`` names one. Scores of the two methods are not
comparable, so submaps record their method and the server refuses to mix them.
"""

from __future__ import annotations

import logging
import os
from dataclasses import asdict, dataclass
from typing import Optional, Union

from gtsam_mamd.config import RetrievalIndexConfig
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.prior.base import PointmapPrior
from retrieval import AsmkIndex, Codebook, KeyframeIndex

ASMK = "asmk"
FALLBACK = "trainingfree-fallback"
METHODS = (ASMK, FALLBACK)
#: MASt3R-SLAM's ``retrieval.min_thresh`` on the ASMK scale.
ASMK_MIN_SCORE = 5e-3
RETRIEVAL_CHECKPOINT_ENV = "MAST3R_RETRIEVAL_CHECKPOINT"

log = logging.getLogger("gtsam_mamd.retrieval")


def check_method(method: Optional[str], where: str = "retrieval.method") -> Optional[str]:
    """``method`` if it is None or one of :data:`METHODS`; ConfigError naming ``where`` otherwise."""
    if method is not None and method not in METHODS:
        raise ConfigError(f"{where}: unknown retrieval method {method!r}; choose one of {', '.join(METHODS)}")
    return method


def retrieval_checkpoint(path: Optional[Union[str, os.PathLike]], method: Optional[str]) -> Optional[str]:
    """The retrieval checkpoint a run loads: ``path``, else ``$MAST3R_RETRIEVAL_CHECKPOINT``; None for the fallback.

    Raises:
        ConfigError: ``method`` is ``asmk`` and neither is set, or ``method`` is unknown.
    """
    if check_method(method) == FALLBACK:
        return None
    found = path if path is not None else os.environ.get(RETRIEVAL_CHECKPOINT_ENV) or None
    if found is None and method == ASMK:
        raise ConfigError(f"retrieval.method=asmk needs MASt3R's retrieval model: pass --retrieval-checkpoint PATH "
                          f"or set {RETRIEVAL_CHECKPOINT_ENV} (its codebook .pkl beside it)")
    return None if found is None else os.fspath(found)


@dataclass(frozen=True)
class Retrieval:
    """The retrieval of a run: its method, its threshold on that method's scale, and the ASMK codebook."""

    method: str
    min_score: float
    codebook: Optional[Codebook] = None

    def new_index(self, dim: int, fallback: Optional[RetrievalIndexConfig] = None) -> Union[AsmkIndex, KeyframeIndex]:
        """An empty index for (T, dim) descriptors (``fallback``: the fallback index's parameters).

        Raises:
            ConfigError: ``asmk`` descriptors whose dimension is not the codebook's.
        """
        if self.method == FALLBACK:
            return KeyframeIndex(dim, **asdict(fallback or RetrievalIndexConfig()))
        if dim != self.codebook.dim:
            raise ConfigError(f"asmk retrieval: descriptors are {dim}-d but the codebook's words are {self.codebook.dim}-d")
        return AsmkIndex(self.codebook)

    def describe(self) -> str:
        if self.method == ASMK:
            return (f"retrieval: asmk (MASt3R retrieval head, {self.codebook.size}-word codebook), "
                    f"min score {self.min_score:g}")
        return (f"retrieval: trainingfree-fallback (raw descriptors, selective-kernel re-ranking; not the "
                f"paper's ASMK), min score {self.min_score:g}")


def choose(prior: PointmapPrior, method: Optional[str] = None, min_score: Optional[float] = None,
           encodes: bool = True) -> Retrieval:
    """The retrieval for ``prior``: ``method`` (default: the prior's) and ``min_score`` (default: the method's).

    Args:
        encodes: whether the prior's own encodings feed the index (agents); the server indexes the
            descriptors stored in submaps and only needs the codebook.

    Raises:
        ConfigError: an unknown method, ``asmk`` without the retrieval model, or, when ``encodes``, a
            prior whose descriptors are made for the other method.
    """
    method = check_method(method) or prior.retrieval_method
    codebook = prior.retrieval_codebook
    if method == ASMK and codebook is None:
        hint = (f"pass --retrieval-checkpoint PATH or set {RETRIEVAL_CHECKPOINT_ENV}" if prior.name == "mast3r"
                else f"the {prior.name} prior has no retrieval model; use the mast3r prior")
        raise ConfigError(f"retrieval method asmk needs MASt3R's retrieval head and codebook: {hint}")
    if encodes and method != prior.retrieval_method:
        raise ConfigError(f"retrieval method {method}, but the {prior.name} prior's descriptors are made for "
                          f"{prior.retrieval_method}; build it {'without' if method == FALLBACK else 'with'} a "
                          "retrieval checkpoint")
    default = ASMK_MIN_SCORE if method == ASMK else prior.retrieval_min_score
    return Retrieval(method, default if min_score is None else float(min_score), codebook if method == ASMK else None)


def announce(setup: Retrieval) -> None:
    """Log which retrieval runs (one line on stderr by default)."""
    log.warning(setup.describe())
