"""A keyframe retrieval index over the keyframes of one or several agents.

Two stages answer a query:

1. **Global shortlist (FAISS).** Each keyframe's mean descriptor, centred and L2-normalised, sits in
   an ``IndexIDMap2(IndexFlatIP)`` under the id ``agent << 40 | keyframe`` (:mod:`retrieval.ids`).
   A query searches it for the ``shortlist`` best keyframes among those its ``agents`` and ``exclude``
   arguments allow; that filtering is done inside FAISS by an ID selector.
2. **Token re-ranking.** The shortlisted keyframes are scored exactly with the symmetric selective
   match kernel of :mod:`retrieval.scoring` over their stored tokens, in [0, 1].

Scores therefore depend only on the query and the keyframe. The global stage only decides which
keyframes get scored: while an allowed set holds no more than ``shortlist`` keyframes, all of them are.

The centre subtracted from mean descriptors in stage 1 is learnt lazily: until the index first
holds ``shortlist`` keyframes it is zero (and every allowed keyframe is re-ranked anyway). At that
point it is set to the mean of the stored mean descriptors, the FAISS index is rebuilt with it, and
it stays frozen from then on, saved with the index.
"""

from __future__ import annotations

from numbers import Integral, Real
from pathlib import Path
from typing import Any, Iterable, Optional, Union

import faiss
import numpy as np

from . import descriptors as desc
from . import ids, scoring, storage
from .errors import IndexFileError
from .query import Hit, KeyframeSet, agent_list, excluded_ids, finite_number, positive_int, ranked_hits

__all__ = ["Hit", "KeyframeIndex"]


class KeyframeIndex(KeyframeSet):
    """Incremental retrieval index over (T, dim) float descriptor sets, one set per keyframe.

    Args:
        dim: descriptor dimension d, fixed for the index.
        proj_dim: descriptors with d > proj_dim are randomly projected to proj_dim dimensions.
        max_tokens: tokens kept per keyframe and per query (the most distinctive ones).
        shortlist: keyframes re-ranked per query (at least ``k``).
        alpha: exponent of the match kernel (higher: stricter).
        seed: seed of the random projection.

    Not thread-safe: guard an index shared between threads with a lock.
    """

    def __init__(
        self,
        dim: int,
        *,
        proj_dim: int = 128,
        max_tokens: int = 256,
        shortlist: int = 32,
        alpha: float = 3.0,
        seed: int = 0,
    ):
        self._configure(dim=dim, proj_dim=proj_dim, max_tokens=max_tokens, shortlist=shortlist, alpha=alpha, seed=seed)
        self.projection = desc.random_projection(self.dim, self.proj_dim, self.seed)

    def _configure(self, dim: int, proj_dim: int, max_tokens: int, shortlist: int, alpha: float, seed: int) -> None:
        """Validate and set the parameters, and start empty (``projection`` is set by the caller)."""
        self.dim = positive_int(dim, "dim")
        self.proj_dim = positive_int(proj_dim, "proj_dim")
        self.max_tokens = positive_int(max_tokens, "max_tokens")
        self.shortlist = positive_int(shortlist, "shortlist")
        if isinstance(alpha, bool) or not isinstance(alpha, Real) or not np.isfinite(alpha) or alpha <= 0:
            raise ValueError(f"alpha must be a positive number, got {alpha!r}")
        self.alpha = float(alpha)
        if isinstance(seed, bool) or not isinstance(seed, Integral) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        self.projection: Optional[np.ndarray] = None
        self.centre: Optional[np.ndarray] = None
        self._ids: list[int] = []
        self._rows: dict[int, int] = {}
        self._pooled: list[np.ndarray] = []
        self._tokens: list[np.ndarray] = []
        self._global = faiss.IndexIDMap2(faiss.IndexFlatIP(self.reduced_dim))

    @property
    def nbytes(self) -> int:
        """Bytes held for the keyframes: float16 tokens, and the mean descriptors (stored and in FAISS)."""
        return sum(t.nbytes for t in self._tokens) + 2 * sum(p.nbytes for p in self._pooled)

    @property
    def reduced_dim(self) -> int:
        """Dimension d' of stored vectors: ``min(dim, proj_dim)``."""
        return min(self.dim, self.proj_dim)

    def add(self, keyframe_id: int, agent_id: int, descriptors: Any) -> None:
        """Insert a keyframe's (T, dim) float descriptors (numpy or torch, any float dtype).

        Raises:
            ValueError: bad shape or dtype, ids out of range, or a keyframe already in the index.
        """
        fid = ids.pack_new(agent_id, keyframe_id, self._rows)
        encoded = desc.encode(desc.as_descriptors(descriptors, self.dim), self.projection, self.max_tokens)
        self._rows[fid] = len(self._ids)
        self._ids.append(fid)
        self._pooled.append(encoded.pooled)
        self._tokens.append(encoded.tokens.astype(np.float16))
        if self.centre is None and len(self) >= self.shortlist:
            self.centre = np.mean(np.stack(self._pooled), axis=0, dtype=np.float64).astype(np.float32)
            self._global.reset()
            self._global.add_with_ids(self._global_vectors(np.stack(self._pooled)), np.array(self._ids, dtype=np.int64))
        else:
            self._global.add_with_ids(self._global_vectors(encoded.pooled[None]), np.array([fid], dtype=np.int64))

    def query(
        self,
        descriptors: Any,
        k: int = 3,
        min_score: float = 0.0,
        exclude: Iterable[tuple[int, int]] = (),
        agents: Optional[Iterable[int]] = None,
    ) -> list[Hit]:
        """The best ``k`` keyframes for (T, dim) query descriptors, best first, each with score > min_score.

        Args:
            k: number of hits at most; may exceed the number of keyframes.
            min_score: keep hits scoring strictly above this, on the [0, 1] scale of :mod:`retrieval.scoring`.
            exclude: ``(agent_id, keyframe_id)`` pairs to skip (e.g. the querying keyframe and its
                recent neighbours); pairs not in the index are ignored.
            agents: restrict to keyframes of these agents (``[a]`` intra-agent, all but ``a``
                inter-agent); None for all agents, empty for none.

        Ties are broken by agent id, then keyframe id, so results are deterministic.
        """
        k = positive_int(k, "k")
        min_score = finite_number(min_score, "min_score")
        query = desc.encode(desc.as_descriptors(descriptors, self.dim), self.projection, self.max_tokens)
        excluded = excluded_ids(exclude)
        agents = agent_list(agents)
        if len(self) == 0 or agents == []:
            return []
        selector = ids.selector(agents, excluded)
        params = None if selector is None else faiss.SearchParameters(sel=selector)
        n = min(max(self.shortlist, k), len(self))
        _, labels = self._global.search(self._global_vectors(query.pooled[None]), n, params=params)
        shortlisted = [int(i) for i in labels[0] if i >= 0]
        if not shortlisted:
            return []
        values = scoring.scores(query.tokens, [self._tokens[self._rows[i]] for i in shortlisted], self.alpha)
        return ranked_hits(np.array(shortlisted, dtype=np.int64), values, k, min_score)

    def _global_vectors(self, pooled: np.ndarray) -> np.ndarray:
        """(n, d') FAISS vectors of (n, d') mean descriptors: centred (once the centre is set), unit rows."""
        centred = pooled if self.centre is None else pooled - self.centre
        return np.ascontiguousarray(desc.normalise_rows(centred.astype(np.float32)))

    def save(self, path: Union[str, Path]) -> Path:
        """Write the index to directory ``path`` atomically (see :mod:`retrieval.storage`); returns it."""
        n = len(self)
        arrays = {
            "ids": np.array(self._ids, dtype=np.int64),
            "pooled": np.stack(self._pooled) if n else np.zeros((0, self.reduced_dim), np.float32),
            "token_counts": np.array([len(t) for t in self._tokens], dtype=np.int64),
            "tokens": np.concatenate(self._tokens) if n else np.zeros((0, self.reduced_dim), np.float16),
        }
        if self.projection is not None:
            arrays["projection"] = self.projection
        if self.centre is not None:
            arrays["centre"] = self.centre
        meta = {"format": FORMAT, "version": VERSION, "keyframes": n, **self._params()}
        return storage.write(Path(path), meta, arrays, self._global)

    @classmethod
    def load(cls, path: Union[str, Path]) -> "KeyframeIndex":
        """Read an index written by :meth:`save`.

        Raises:
            IndexFileError: the directory is missing, incomplete, corrupt or of another format version.
        """
        path = Path(path)
        meta, arrays, global_index = storage.read(path)

        def fail(what: str) -> IndexFileError:
            return IndexFileError(f"retrieval index {path}: {what}")

        if meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise fail(f"format {meta.get('format')!r} version {meta.get('version')!r}, expected {FORMAT!r} version {VERSION}")
        n = meta.get("keyframes")
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise fail(f"bad keyframe count {n!r} in {storage.META}")
        self = cls.__new__(cls)
        try:
            self._configure(**{name: meta[name] for name in _PARAMS})
        except (KeyError, TypeError, ValueError) as e:
            raise fail(f"bad parameters in {storage.META} ({e})") from None
        expected = {"ids", "pooled", "token_counts", "tokens"}
        expected |= {"projection"} if self.dim > self.proj_dim else set()
        expected |= {"centre"} if n >= self.shortlist else set()
        if set(arrays) != expected:
            raise fail(f"{storage.ARRAYS} holds {sorted(arrays)}, expected {sorted(expected)}")
        d = self.reduced_dim
        fids, pooled, counts, tokens = arrays["ids"], arrays["pooled"], arrays["token_counts"], arrays["tokens"]
        shapes_ok = (
            fids.dtype == np.int64 and fids.shape == (n,) and len(np.unique(fids)) == n and bool(np.all(fids >= 0))
            and pooled.dtype == np.float32 and pooled.shape == (n, d)
            and counts.dtype == np.int64 and counts.shape == (n,) and bool(np.all(counts >= 1))
            and tokens.dtype == np.float16 and tokens.shape == (int(counts.sum()), d)
            and all(
                arrays[name].dtype == np.float32 and arrays[name].shape == shape and bool(np.isfinite(arrays[name]).all())
                for name, shape in (("projection", (self.dim, d)), ("centre", (d,)))
                if name in arrays
            )
        )
        if not shapes_ok:
            raise fail(f"inconsistent arrays in {storage.ARRAYS} for {n} keyframes of dimension {d}")
        if not (
            isinstance(global_index, faiss.IndexIDMap2)
            and global_index.d == d
            and global_index.ntotal == n
            and np.array_equal(faiss.vector_to_array(global_index.id_map), fids)
        ):
            raise fail(f"{storage.GLOBAL} does not match {storage.ARRAYS}")
        self.projection = arrays.get("projection")
        self.centre = arrays.get("centre")
        self._ids = [int(i) for i in fids]
        self._rows = {fid: row for row, fid in enumerate(self._ids)}
        self._pooled = list(pooled)
        self._tokens = np.split(tokens, np.cumsum(counts)[:-1]) if n else []
        self._global = global_index
        return self

    def _params(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in _PARAMS}


FORMAT = "retrieval-keyframe-index"
VERSION = 1
_PARAMS = ("dim", "proj_dim", "max_tokens", "shortlist", "alpha", "seed")
