"""ASMK: the aggregated selective match kernel over binarised residuals of a visual-word codebook, on FAISS.

This is the retrieval of MASt3R-SfM that MASt3R-SLAM uses (its ``retrieval_database.py``). With a codebook of K visual
words ``c_w`` (K, d) and an image's local descriptors ``x_t`` (T, d):

1. **Assignment.** Each descriptor goes to its ``m`` nearest words by L2 distance (a FAISS
   ``IndexFlatL2`` over the centroids): ``m = 1`` when a keyframe is added, ``m = 5`` when querying.
2. **Aggregation.** For each word w the image uses, ``V_w = sum_{t assigned to w} (x_t - c_w)``,
   stored as its d sign bits ``b_w = [V_w > 0]`` (packed, d / 8 bytes).
3. **Similarity.** A query word and the same word of a keyframe match with
   ``s = 1 - 2 hamming(b_q, b_x) / d`` in [-1, 1]; the selective kernel is
   ``sigma(s) = s ** alpha`` for ``s >= tau``, else 0 (``alpha = 3``, ``tau = 0``).
4. **Score.** ``score(q, X) = sum_{w in W_q & W_X} sigma(s_w) / sqrt(|W_q| |W_X|)``, where ``W`` is the
   image's set of words; no IDF weighting. The score lies in [0, 1] and depends only on the two
   images and the codebook, so one threshold (MASt3R-SLAM's 5e-3) means the same for any database.

Keyframes sit in an inverted file (word -> the keyframes' aggregated bits for that word); a query
scores every keyframe that shares a word with it, restricted to the allowed agents and without the
excluded keyframes. Ids and filtering follow :class:`retrieval.KeyframeIndex`.
"""

from __future__ import annotations

import hashlib
from numbers import Real
from pathlib import Path
from typing import Any, Iterable, Optional, Union

import faiss
import numpy as np

from . import descriptors as desc
from . import ids, storage
from .errors import IndexFileError
from .query import Hit, KeyframeSet, agent_list, excluded_ids, finite_number, positive_int, ranked_hits

FORMAT = "retrieval-asmk-index"
VERSION = 1
_PARAMS = ("alpha", "similarity_threshold", "build_assignment", "query_assignment")
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


class Codebook:
    """K visual words (K, d) and the FAISS ``IndexFlatL2`` that assigns descriptors to them.

    Args:
        centroids: (K, d) finite float array (stored as float32).

    Raises:
        ValueError: naming the shape or dtype when ``centroids`` is not such an array.
    """

    def __init__(self, centroids: np.ndarray):
        array = np.asarray(centroids)
        if array.dtype.kind != "f" or array.ndim != 2 or array.shape[0] < 1 or array.shape[1] < 1:
            raise ValueError(f"codebook centroids must be a (K, d) float array, got {array.dtype} {array.shape}")
        self.centroids = np.ascontiguousarray(array, dtype=np.float32)
        if not np.isfinite(self.centroids).all():
            raise ValueError(f"codebook centroids {array.shape} contain NaN or infinite values")
        self.index = faiss.IndexFlatL2(self.dim)
        self.index.add(self.centroids)
        self.fingerprint = hashlib.sha256(self.centroids.tobytes()).hexdigest()[:16]

    @property
    def size(self) -> int:
        """Number of visual words K."""
        return int(self.centroids.shape[0])

    @property
    def dim(self) -> int:
        """Descriptor dimension d."""
        return int(self.centroids.shape[1])

    def assign(self, x: np.ndarray, m: int) -> np.ndarray:
        """(T, m) int64 ids of the ``m`` nearest words of each row of (T, d) float32 ``x``, nearest first."""
        _, words = self.index.search(np.ascontiguousarray(x, dtype=np.float32), min(m, self.size))
        return words.astype(np.int64)

    def describe(self) -> dict[str, Any]:
        """``{size, dim, fingerprint}``, stored with a saved index to check it is reloaded with this codebook."""
        return {"size": self.size, "dim": self.dim, "fingerprint": self.fingerprint}


def aggregate(codebook: Codebook, x: np.ndarray, words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An image's words (U,) int64, sorted, and their packed residual sign bits (U, ceil(d / 8)) uint8.

    Args:
        x: (T, d) descriptors.
        words: (T, m) word ids of each descriptor (:meth:`Codebook.assign`).
    """
    flat = words.reshape(-1)
    order = np.argsort(flat, kind="stable")
    unique, starts = np.unique(flat[order], return_index=True)
    tokens = np.repeat(np.arange(len(x)), words.shape[1])[order]
    residuals = x[tokens].astype(np.float64) - codebook.centroids[flat[order]]
    sums = np.add.reduceat(residuals, starts, axis=0)
    return unique, np.packbits(sums > 0, axis=1)


def _number(value: object, name: str, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not low <= float(value) <= high:
        raise ValueError(f"{name} must be a number in [{low}, {high}], got {value!r}")
    return float(value)


class AsmkIndex(KeyframeSet):
    """Incremental ASMK index over (T, d) float descriptor sets, one set per keyframe, for several agents.

    Args:
        codebook: the visual words (d is the codebook's dimension).
        alpha: exponent of the selective kernel.
        similarity_threshold: word similarities below this add nothing (``tau``).
        build_assignment: nearest words per descriptor of an added keyframe.
        query_assignment: nearest words per descriptor of a query.

    A keyframe added right after a query with the same descriptors reuses that query's nearest
    words instead of searching the codebook again. Not thread-safe.
    """

    def __init__(self, codebook: Codebook, *, alpha: float = 3.0, similarity_threshold: float = 0.0,
                 build_assignment: int = 1, query_assignment: int = 5):
        if not isinstance(codebook, Codebook):
            raise ValueError(f"codebook must be a retrieval.asmk.Codebook, got {type(codebook).__name__}")
        self.codebook = codebook
        self.alpha = _number(alpha, "alpha", 1e-6, 1e6)
        self.similarity_threshold = _number(similarity_threshold, "similarity_threshold", -1.0, 1.0)
        self.build_assignment = positive_int(build_assignment, "build_assignment")
        self.query_assignment = positive_int(query_assignment, "query_assignment")
        self._ids: list[int] = []
        self._rows: dict[int, int] = {}
        self._n_words: list[int] = []
        self._postings: dict[int, list[int]] = {}
        self._entry_words = np.zeros(0, dtype=np.int64)
        self._entry_rows = np.zeros(0, dtype=np.int64)
        self._entry_bits = np.zeros((0, self.bytes_per_word), dtype=np.uint8)
        self._n_entries = 0
        self._last_query: Optional[tuple[bytes, np.ndarray]] = None

    @property
    def dim(self) -> int:
        """Descriptor dimension d (the codebook's)."""
        return self.codebook.dim

    @property
    def bytes_per_word(self) -> int:
        """Bytes of one aggregated, binarised residual: ceil(d / 8)."""
        return (self.dim + 7) // 8

    @property
    def nbytes(self) -> int:
        """Bytes held by the inverted file (word id, keyframe row and bits per entry)."""
        n = self._n_entries
        return n * (self.bytes_per_word + 16)

    def _words(self, x: np.ndarray, m: int) -> np.ndarray:
        """(T, m) nearest words of validated descriptors, from the last query's assignment when it matches."""
        if self._last_query is not None and self._last_query[0] == _digest(x) and self._last_query[1].shape[1] >= m:
            return self._last_query[1][:, :m]
        return self.codebook.assign(x, m)

    def add(self, keyframe_id: int, agent_id: int, descriptors: Any) -> None:
        """Insert a keyframe's (T, d) float descriptors (numpy or torch, any float dtype).

        Raises:
            ValueError: bad shape or dtype, ids out of range, or a keyframe already in the index.
        """
        fid = ids.pack_new(agent_id, keyframe_id, self._rows)
        x = desc.as_descriptors(descriptors, self.dim)
        words, bits = aggregate(self.codebook, x, self._words(x, self.build_assignment))
        row = len(self._ids)
        self._rows[fid] = row
        self._ids.append(fid)
        self._n_words.append(len(words))
        self._append(words, np.full(len(words), row, dtype=np.int64), bits)

    def _append(self, words: np.ndarray, rows: np.ndarray, bits: np.ndarray) -> None:
        """Add inverted-file entries (growing the arrays geometrically) and their postings."""
        n, new = self._n_entries, len(words)
        if n + new > len(self._entry_words):
            cap = max(n + new, 2 * len(self._entry_words), 1024)
            self._entry_words = np.resize(self._entry_words, cap)
            self._entry_rows = np.resize(self._entry_rows, cap)
            grown = np.zeros((cap, self.bytes_per_word), dtype=np.uint8)
            grown[:n] = self._entry_bits[:n]
            self._entry_bits = grown
        self._entry_words[n:n + new] = words
        self._entry_rows[n:n + new] = rows
        self._entry_bits[n:n + new] = bits
        for e, w in enumerate(words.tolist(), start=n):
            self._postings.setdefault(w, []).append(e)
        self._n_entries = n + new

    def scores(self, descriptors: Any) -> np.ndarray:
        """(n,) float64 ASMK scores of (T, d) query descriptors against every keyframe, in insertion order."""
        x = desc.as_descriptors(descriptors, self.dim)
        assigned = self.codebook.assign(x, self.query_assignment)
        self._last_query = (_digest(x), assigned)
        words, bits = aggregate(self.codebook, x, assigned)
        out = np.zeros(len(self), dtype=np.float64)
        lists = [(u, self._postings[w]) for u, w in enumerate(words.tolist()) if w in self._postings]
        if not lists:
            return out
        q = np.repeat(np.array([u for u, _ in lists]), [len(e) for _, e in lists])
        entries = np.concatenate([np.asarray(e, dtype=np.int64) for _, e in lists])
        hamming = _POPCOUNT[bits[q] ^ self._entry_bits[entries]].sum(axis=1, dtype=np.int64)
        sim = 1.0 - 2.0 * hamming / self.dim
        keep = sim >= self.similarity_threshold
        kernel = sim[keep] ** self.alpha
        out += np.bincount(self._entry_rows[entries[keep]], weights=kernel, minlength=len(self))
        return out / np.sqrt(np.asarray(self._n_words, dtype=np.float64) * len(words))

    def query(
        self,
        descriptors: Any,
        k: int = 3,
        min_score: float = 0.0,
        exclude: Iterable[tuple[int, int]] = (),
        agents: Optional[Iterable[int]] = None,
    ) -> list[Hit]:
        """The best ``k`` keyframes for (T, d) query descriptors, best first, each with score > min_score.

        Arguments as :meth:`retrieval.KeyframeIndex.query`; scores are on the ASMK scale of this module
        (MASt3R-SLAM keeps hits above 5e-3). Ties are broken by agent id, then keyframe id.
        """
        k = positive_int(k, "k")
        min_score = finite_number(min_score, "min_score")
        excluded = excluded_ids(exclude)
        agents = agent_list(agents)
        values = self.scores(descriptors)
        if len(self) == 0 or agents == []:
            return []
        fids = np.array(self._ids, dtype=np.int64)
        allowed = ~np.isin(fids, excluded)
        if agents is not None:
            allowed &= np.isin(fids >> ids.AGENT_SHIFT, np.array(agents, dtype=np.int64))
        return ranked_hits(fids[allowed], values[allowed], k, min_score)

    def save(self, path: Union[str, Path]) -> Path:
        """Write the index to directory ``path`` atomically (the codebook is not stored, only its fingerprint)."""
        n = self._n_entries
        arrays = {
            "ids": np.array(self._ids, dtype=np.int64),
            "n_words": np.array(self._n_words, dtype=np.int64),
            "entry_words": self._entry_words[:n].copy(),
            "entry_rows": self._entry_rows[:n].copy(),
            "entry_bits": self._entry_bits[:n].copy(),
        }
        meta = {"format": FORMAT, "version": VERSION, "keyframes": len(self), "codebook": self.codebook.describe(),
                **{name: getattr(self, name) for name in _PARAMS}}
        return storage.write(Path(path), meta, arrays)

    @classmethod
    def load(cls, path: Union[str, Path], codebook: Codebook) -> "AsmkIndex":
        """Read an index written by :meth:`save`; ``codebook`` must be the one it was built with.

        Raises:
            IndexFileError: missing, incomplete, corrupt, of another format version or another codebook.
        """
        path = Path(path)
        meta, arrays, _ = storage.read(path, with_global=False)

        def fail(what: str) -> IndexFileError:
            return IndexFileError(f"retrieval index {path}: {what}")

        if meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise fail(f"format {meta.get('format')!r} version {meta.get('version')!r}, expected {FORMAT!r} version {VERSION}")
        if meta.get("codebook") != codebook.describe():
            raise fail(f"built with codebook {meta.get('codebook')!r}, but the codebook given is {codebook.describe()}")
        try:
            self = cls(codebook, **{name: meta[name] for name in _PARAMS})
        except (KeyError, TypeError, ValueError) as e:
            raise fail(f"bad parameters in {storage.META} ({e})") from None
        n = meta.get("keyframes")
        expected = {"ids", "n_words", "entry_words", "entry_rows", "entry_bits"}
        if set(arrays) != expected or isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise fail(f"{storage.ARRAYS} holds {sorted(arrays)} for {n!r} keyframes, expected {sorted(expected)}")
        fids, n_words = arrays["ids"], arrays["n_words"]
        words, rows, bits = arrays["entry_words"], arrays["entry_rows"], arrays["entry_bits"]
        e = len(words)
        ok = (
            fids.dtype == np.int64 and fids.shape == (n,) and len(np.unique(fids)) == n and bool(np.all(fids >= 0))
            and n_words.dtype == np.int64 and n_words.shape == (n,) and bool(np.all(n_words >= 1))
            and words.dtype == np.int64 and rows.dtype == np.int64 and rows.shape == (e,)
            and bits.dtype == np.uint8 and bits.shape == (e, self.bytes_per_word)
            and bool(np.all((words >= 0) & (words < codebook.size))) and bool(np.all((rows >= 0) & (rows < n)))
            and np.array_equal(np.bincount(rows, minlength=n), n_words)
        )
        if not ok:
            raise fail(f"inconsistent arrays in {storage.ARRAYS} for {n} keyframes")
        self._ids = [int(i) for i in fids]
        self._rows = {fid: row for row, fid in enumerate(self._ids)}
        self._n_words = [int(c) for c in n_words]
        self._append(words, rows, bits)
        return self


def _digest(x: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(x).tobytes(), digest_size=16).digest() + str(x.shape).encode()
