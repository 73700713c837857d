"""Candidate edges of the global graph and their verification by the prior.

Candidates come from four sources, de-duplicated per unordered keyframe pair (the first source
wins, in this order):

- ``predecessor``: each keyframe and the one before it in its agent (always kept, as in the local
  graph);
- ``agent``: the agent's own edges (``edges.json``; the submap stores only which pairs, so they are
  decoded and matched again);
- ``retrieval``: one retrieval index over all keyframes (the submaps' method,
  gtsam_mamd/prior/retrieval_method.py); every keyframe queries
  its own agent (skipping itself and its ``intra_exclude`` neighbours) and, separately, all other
  agents;
- ``injected``: pairs the caller adds (tests inject wrong loops this way).

A candidate is verified like a loop edge of the local graph: the prior decodes the pair both ways,
the matcher matches both directions, and the edge is accepted when both match fractions reach
``server.min_match_frac`` (predecessor edges are kept regardless). A :class:`PairCache` keyed by
the two keyframes' (agent, keyframe id) remembers every decoded pair, so that nothing is decoded
twice, within a run or across runs that share the cache.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Iterable, Optional, Sequence

from factors import sim3
from gtsam_mamd.config import Config, RetrievalIndexConfig, ServerConfig
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.kinds import CandidateSource, EdgeKind
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.prior.retrieval_method import Retrieval
from gtsam_mamd.server.buffer import GlobalBuffer, KeyframeKey
from gtsam_mamd.server.parallel import EdgePool, edge_workers, match_pairs_parallel
from retrieval import AsmkIndex, KeyframeIndex

#: Candidate sources, in order of precedence.
SOURCES = tuple(CandidateSource)


@dataclass(frozen=True)
class Candidate:
    """A proposed edge between global nodes ``i < j``.

    Attributes:
        kind: sequential (consecutive keyframes of one agent), loop (same agent) or inter (two agents).
        source: where it came from.
    """

    i: int
    j: int
    kind: EdgeKind
    source: CandidateSource

    @property
    def key(self) -> tuple[int, int]:
        return (self.i, self.j)


@dataclass
class Verified:
    """A decoded candidate: its edge (node ids are global ids) and whether it was accepted."""

    candidate: Candidate
    edge: Edge
    accepted: bool


def _flipped(edge: Edge, i: int, j: int) -> Edge:
    """The same matches seen from the other side: an edge (i, j) from a stored (j, i)."""
    return Edge(i, j, edge.idx_j2i, edge.valid_i, edge.Q_i, edge.idx_i2j, edge.valid_j, edge.Q_j, edge.kind)


class PairCache:
    """Decoded and matched keyframe pairs, keyed by the two keyframes' (agent name, keyframe id).

    The matches of a pair depend only on the two frames (their stored encodings), not on poses
    or fused pointmaps, so a cache stays valid for an agent's later, extended submaps.
    Attributes ``decoded`` and ``hits`` count misses filled by the prior and lookups served.
    """

    def __init__(self) -> None:
        self._edges: dict[tuple[KeyframeKey, KeyframeKey], Edge] = {}
        self.decoded = 0
        self.hits = 0

    def __len__(self) -> int:
        return len(self._edges)

    @property
    def nbytes(self) -> int:
        """Bytes held by the cached matches."""
        return sum(sum(t.nbytes for t in (e.idx_i2j, e.valid_j, e.Q_j, e.idx_j2i, e.valid_i, e.Q_i))
                   for e in self._edges.values())

    def copy(self) -> "PairCache":
        """A cache with the same pairs (the edges are shared, not copied) and zeroed counters."""
        other = PairCache()
        other._edges = dict(self._edges)
        return other

    def __contains__(self, keys: tuple[KeyframeKey, KeyframeKey]) -> bool:
        a, b = keys
        return (a, b) in self._edges or (b, a) in self._edges

    def get(self, key_i: KeyframeKey, key_j: KeyframeKey, i: int, j: int, kind: EdgeKind) -> Optional[Edge]:
        """The cached edge of (key_i, key_j) with node ids (i, j), or None."""
        if (key_i, key_j) in self._edges:
            e = self._edges[(key_i, key_j)]
            return replace(e, i=i, j=j, kind=kind)
        if (key_j, key_i) in self._edges:
            return replace(_flipped(self._edges[(key_j, key_i)], i, j), kind=kind)
        return None

    def put(self, key_i: KeyframeKey, key_j: KeyframeKey, edge: Edge) -> None:
        """Store the matches of ``edge`` (its i is ``key_i``, its j ``key_j``)."""
        self._edges[(key_i, key_j)] = edge


def _kind(buf: GlobalBuffer, i: int, j: int) -> EdgeKind:
    a, b = buf.agent_of[i], buf.agent_of[j]
    if a != b:
        return EdgeKind.INTER
    gids = buf.agents[a].gids
    return EdgeKind.SEQUENTIAL if abs(gids.index(i) - gids.index(j)) == 1 else EdgeKind.LOOP


def build_index(buf: GlobalBuffer, cfg: RetrievalIndexConfig, setup: Optional[Retrieval] = None
                ) -> KeyframeIndex | AsmkIndex:
    """One retrieval index over all keyframes: keyframe id = global id, agent id = buffer index.

    Args:
        cfg: the fallback index's parameters.
        setup: the retrieval method (default: the fallback).
    """
    dims = {buf.retrieval(g).shape[1] for g in buf.keyframes}
    if len(dims) != 1:
        raise ConfigError(f"the submaps' retrieval descriptors differ in dimension ({sorted(dims)}); "
                          "fuse only submaps made with one prior")
    dim = dims.pop()
    index = KeyframeIndex(dim, **asdict(cfg)) if setup is None else setup.new_index(dim, cfg)
    for gid in buf.keyframes:
        index.add(gid, buf.agent_of[gid], buf.retrieval(gid))
    return index


def propose(buf: GlobalBuffer, cfg: ServerConfig, min_score: float, index: KeyframeIndex | AsmkIndex,
            extra: Iterable[tuple[KeyframeKey, KeyframeKey]] = (),
            new: Optional[set[int]] = None) -> list[Candidate]:
    """All candidate edges, de-duplicated per unordered pair, in a deterministic order.

    Args:
        buf: the global keyframe buffer.
        cfg: ``k_intra``, ``k_inter``, ``intra_exclude``, ``use_agent_edges``.
        min_score: retrieval hits must score above this (see ``server.min_score``).
        index: the global retrieval index (:func:`build_index`).
        extra: additional (agent, keyframe id) pairs to verify (``injected``); pairs naming an
            absent agent or keyframe are ignored.
        new: agents joining a map (buffer indices); with it only pairs with a keyframe of theirs
            are proposed (a join, :mod:`.join`): their own edges and retrieval queries, and the
            hits on their keyframes of each other agent's inter-agent query. Every query is the one
            a fusion of all agents makes, so a join proposes exactly that fusion's candidates that
            have a new keyframe.
    """
    found: dict[tuple[int, int], Candidate] = {}

    def add(i: int, j: int, source: CandidateSource) -> None:
        if i == j:
            return
        i, j = min(i, j), max(i, j)
        if (i, j) not in found:
            found[(i, j)] = Candidate(i, j, _kind(buf, i, j), source)

    fresh = [a for a in buf.agents if new is None or a.index in new]
    for agent in fresh:
        for a, b in zip(agent.gids, agent.gids[1:]):
            add(a, b, CandidateSource.PREDECESSOR)
    if cfg.use_agent_edges:
        for agent in fresh:
            for e in agent.data.edges:
                ki, kj = (agent.name, int(e["i"])), (agent.name, int(e["j"]))
                if ki in buf.gid_of and kj in buf.gid_of:
                    add(buf.gid_of[ki], buf.gid_of[kj], CandidateSource.AGENT)
    for agent in buf.agents:
        old = new is not None and agent.index not in new
        others = [b.index for b in buf.agents if b.index != agent.index]
        for row, gid in enumerate(agent.gids):
            desc = buf.retrieval(gid)
            lo, hi = max(0, row - cfg.intra_exclude), row + cfg.intra_exclude + 1
            near = [(agent.index, g) for g in agent.gids[lo:hi]]
            queries = [(0 if old else cfg.k_intra, [agent.index], near), (cfg.k_inter, others, [])]
            for k, agents, exclude in queries:
                if k <= 0 or not agents:
                    continue
                for hit in index.query(desc, k=k, min_score=min_score, exclude=exclude, agents=agents):
                    if not old or buf.agent_of[hit.keyframe_id] in new:
                        add(gid, hit.keyframe_id, CandidateSource.RETRIEVAL)
    for ki, kj in extra:
        if ki in buf.gid_of and kj in buf.gid_of:
            add(buf.gid_of[ki], buf.gid_of[kj], CandidateSource.INJECTED)
    return sorted(found.values(), key=lambda c: (SOURCES.index(c.source), c.i, c.j))


def verify(buf: GlobalBuffer, candidates: Sequence[Candidate], prior: PointmapPrior, cfg: Config,
           cache: Optional[PairCache] = None) -> list[Verified]:
    """Decode and match every candidate (cached pairs are not decoded again) and apply the rule.

    Args:
        cfg: ``server.min_match_frac``, ``server.batch``, ``server.edge_workers`` / ``edge_ray`` (see
            :mod:`gtsam_mamd.server.parallel`), ``local_opt.Q_conf``, ``matching``.
        cache: pairs decoded before; new pairs are added to it.

    Returns:
        one :class:`Verified` per candidate, in order; predecessor edges are always accepted.
    """
    cache = PairCache() if cache is None else cache
    edges: dict[tuple[int, int], Edge] = {}
    todo: list[Candidate] = []
    for c in candidates:
        hit = cache.get(buf.key_of[c.i], buf.key_of[c.j], c.i, c.j, c.kind)
        if hit is None:
            todo.append(c)
        else:
            cache.hits += 1
            edges[c.key] = hit
    guesses = None
    if prior.capabilities.needs_pose_guess:  # two keyframes of one agent share its frame; two agents do not
        guesses = [sim3.relative(buf.pose(c.i), buf.pose(c.j)) if c.kind != EdgeKind.INTER else None for c in todo]
    batch = max(1, cfg.server.batch)
    workers = edge_workers(cfg.server, len(todo), prior)
    step = batch * workers
    with EdgePool(prior, workers, cfg.server.edge_ray) as pool:
        for start in range(0, len(todo), step):  # into the cache chunk by chunk: a killed run keeps what it did
            chunk = todo[start:start + step]
            new = match_pairs_parallel(prior, [(buf.keyframes[c.i], buf.keyframes[c.j]) for c in chunk],
                                       cfg.local_opt.Q_conf, cfg.matching,
                                       None if guesses is None else guesses[start:start + step],
                                       [c.kind for c in chunk], batch, workers, cfg.server.edge_ray, pool=pool)
            for c, e in zip(chunk, new):
                cache.put(buf.key_of[c.i], buf.key_of[c.j], e)
                cache.decoded += 1
                edges[c.key] = e
    out = []
    for c in candidates:
        e = edges[c.key]
        ok = c.source == CandidateSource.PREDECESSOR or e.match_frac >= cfg.server.min_match_frac
        out.append(Verified(c, e, ok))
    return out
