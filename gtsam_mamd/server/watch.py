"""Incremental fusion (``gtsam-mamd fuse --watch``): fuse submaps as the agents publish them.

Agents run with ``--publish-every K`` republish their submap every K keyframes. The watcher
polls each submap's manifest; when one has a new payload it fuses everything published so far
and rewrites the outputs. Each round reuses every keyframe pair already decoded and matched (the
decoding depends only on the keyframes' encodings, which never change once published; the
residuals are re-evaluated on the current canonical pointmaps) and starts the global solve from
the previous round's poses, so a round costs the new keyframes' edges and a warm-started solve.
The watch ends once every submap is complete (its manifest says ``complete``) and fused, or at
the timeout. A round that finds a payload gone (on an object store, an agent that republished while
the round read its keyframes, :class:`~gtsam_mamd.errors.PayloadGoneError`) is run again at the
next poll.

With a :class:`~gtsam_mamd.server.pair_store.PersistentPairCache` (the CLI's default, in
``<out>/pair_cache/``), a watcher killed at any point and started again resumes: the pairs decoded
before the kill are loaded instead of decoded, and when the output folder holds a complete
publication (:func:`~gtsam_mamd.server.fuse.read_published`), the submap states it fused and its
poses (the warm start) are taken from the state saved beside the cache, so unchanged submaps are
not fused again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from gtsam_mamd.config import Config
from gtsam_mamd.errors import PayloadGoneError, SubmapError
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.server.fuse import FuseResult, fuse, read_published
from gtsam_mamd.server.join import Join
from gtsam_mamd.server.loops import PairCache
from gtsam_mamd.server.pair_store import PersistentPairCache
from gtsam_mamd.submap.reader import read_manifest

#: (payload folder, complete) of a published submap.
SubmapState = tuple[str, bool]


@dataclass
class WatchRound:
    """One fusion of the watch.

    Attributes:
        changed: submaps with a new payload since the previous round.
        keyframes: keyframes fused.
        decoded: keyframe pairs decoded in this round (the rest came from the cache).
        cache_hits: pairs reused from earlier rounds.
        seconds: wall time of the round.
    """

    changed: list[str]
    keyframes: int
    decoded: int
    cache_hits: int
    seconds: float
    complete: list[str] = field(default_factory=list)


def submap_state(url: str) -> Optional[SubmapState]:
    """The published state of a submap, or None while it has no readable manifest."""
    try:
        m = read_manifest(url)
    except SubmapError:
        return None
    return str(m.payload), m.complete


def watch(urls: Sequence[str], out: str, prior: PointmapPrior, cfg: Config, shared_origin: bool = False,
          poll_s: float = 2.0, timeout_s: Optional[float] = None,
          on_round: Optional[Callable[[WatchRound, FuseResult], None]] = None,
          sleep: Callable[[float], None] = time.sleep, cache: Optional[PairCache] = None,
          final: bool = False, join: Optional[Join] = None) -> list[WatchRound]:
    """Fuse the submaps at ``urls`` into ``out`` each time one of them is republished.

    Args:
        urls: submap locations; they may not exist yet.
        poll_s: seconds between polls.
        timeout_s: stop after this long even if some agent never completes (None: wait).
        on_round: called after each fusion with its round record and result.
        sleep: the wait between polls (tests pass a function that publishes the next submap).
        cache: decoded pairs to start from and extend (default: a new cache); a
            :class:`PersistentPairCache` also makes the watch resumable (see the module docstring).
        join: the map the submaps join (each round is a join, :mod:`~gtsam_mamd.server.join`).
        final: mark each published map final (see :func:`~gtsam_mamd.server.fuse.fuse`).

    Returns:
        the rounds, in order.
    """
    cache = PairCache() if cache is None else cache
    seen: dict[str, SubmapState] = {}
    warm: dict = {}
    persistent = isinstance(cache, PersistentPairCache)
    state = cache.read_state() if persistent else None
    if state is not None:
        warm = {(str(a), int(k)): np.array(T, dtype=np.float64).reshape(4, 4) for a, k, T in state["warm"]}
        if read_published(out) is not None:  # the last fusion was published: its inputs need no new round
            seen = {u: (str(p), bool(c)) for u, (p, c) in state["seen"].items()}
    rounds: list[WatchRound] = []
    t_start = time.monotonic()
    while True:
        states = {u: submap_state(u) for u in urls}
        changed = [u for u in urls if states[u] is not None and states[u] != seen.get(u)]
        if changed:
            t0 = time.perf_counter()
            decoded0, hits0 = cache.decoded, cache.hits
            published = [u for u in urls if states[u] is not None]
            try:
                result = fuse(published, out, prior, cfg, shared_origin=shared_origin, cache=cache, initial=warm,
                              final=final, join=join)
            except PayloadGoneError:  # a payload replaced while the round read it: again at the next poll
                if timeout_s is not None and time.monotonic() - t_start > timeout_s:
                    return rounds
                sleep(poll_s)
                continue
            warm = {result.buffer.key_of[g]: np.asarray(T) for g, T in result.poses.items()}
            seen.update({u: states[u] for u in changed})
            if persistent:
                cache.write_state({"seen": {u: list(v) for u, v in seen.items()},
                                   "warm": [[a, k, T.reshape(-1).tolist()] for (a, k), T in warm.items()]})
            rnd = WatchRound(changed, len(result.poses), cache.decoded - decoded0, cache.hits - hits0,
                             time.perf_counter() - t0, [u for u in published if states[u][1]])
            rounds.append(rnd)
            if on_round is not None:
                on_round(rnd, result)
        done = all(states[u] is not None and states[u][1] for u in urls) and not changed
        if done or (timeout_s is not None and time.monotonic() - t_start > timeout_s):
            return rounds
        sleep(poll_s)
