"""A fused folder as a map: its state (``map.json``, :class:`~.format.MapState`) written by every
fusion, and read back, verified, by a join (:mod:`.join`).

The state names each fused submap by URL with the sha256 of its manifest (which lists every payload
file's checksum), the fused keyframe poses exactly, each agent's fused transform, the accepted edges
and, for each, the stored matches of its keyframe pair in ``pairs/`` (so that a join decodes none of
them again), what the map was made with (:data:`~.format.MADE_WITH`), whether it is final and its parent map.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence

import numpy as np

from gtsam_mamd.errors import DataError, MapError
from gtsam_mamd.server.buffer import GlobalBuffer
from gtsam_mamd.server.format import MAP_STATE, PAIRS_DIR, REPORT, MapEdge, MapState, MapSubmap
from gtsam_mamd.server.loops import PairCache, Verified
from gtsam_mamd.server.pair_store import pair_bytes, pair_file, read_pair
from gtsam_mamd.submap.format import MANIFEST, sha256
from gtsam_mamd.submap.store import Store


def absolute_url(url: str) -> str:
    """``url`` with a local path made absolute, so that a map's submaps resolve from anywhere."""
    return url if "://" in url else str(Path(url).resolve())


def manifest_sha256(url: str) -> str:
    """The sha256 of a submap's ``manifest.json``.

    Raises:
        MapError: the submap or its manifest is missing (the message names the file).
    """
    store = Store(url)
    if not store.exists(MANIFEST):
        raise MapError(f"{store.url_of(MANIFEST)}: missing; the map's submap is gone")
    return sha256(store.read_bytes(MANIFEST))


def state_of(buf: GlobalBuffer, poses: dict[int, np.ndarray], transforms: dict, components: list[list[str]],
             verified: list[Verified], made_with: dict, final: bool = False,
             parent: Optional[dict] = None) -> MapState:
    """The map state of a fusion: its agents, fused poses (global id -> (4, 4)), transforms.json's
    ``T_fused``, components, and every accepted verified candidate as an edge."""
    accepted = [v for v in verified if v.accepted]
    edges = [MapEdge(buf.key_of[v.candidate.i], buf.key_of[v.candidate.j], str(v.candidate.kind),
                     str(v.candidate.source)) for v in accepted]
    return MapState(
        made_with=made_with,
        submaps=[MapSubmap(a.name, absolute_url(a.url), manifest_sha256(a.url)) for a in buf.agents],
        poses={buf.key_of[g]: np.asarray(T, dtype=np.float64) for g, T in poses.items()},
        transforms={a: np.asarray(t["T_fused"], dtype=np.float64) for a, t in transforms["agents"].items()},
        components=components, edges=edges,
        pairs=[f"{PAIRS_DIR}/{pair_file(e.i, e.j)}" for e in edges], final=final, parent=parent)


def write_state(put: Callable[[str, bytes], None], state: MapState, verified: list[Verified],
                buf: GlobalBuffer) -> None:
    """Write the stored pairs of ``state``'s edges (from ``verified``) and then ``map.json`` through ``put``."""
    for v, rel in zip([v for v in verified if v.accepted], state.pairs):
        put(rel, pair_bytes(buf.key_of[v.candidate.i], buf.key_of[v.candidate.j], v.edge))
    put(MAP_STATE, state.to_json())


def check_outputs(store: Store, report: dict) -> None:
    """Raise MapError naming the first output of ``report`` that is missing or whose checksum differs."""
    outputs = report.get("outputs")
    if not isinstance(outputs, dict) or not outputs:
        raise MapError(f"{store.url_of(REPORT)}: lists no outputs; not a complete fused folder")
    for rel, digest in outputs.items():
        if not store.exists(rel):
            raise MapError(f"{store.url_of(rel)}: missing from the map")
        if sha256(store.read_bytes(rel)) != digest:
            raise MapError(f"{store.url_of(rel)}: checksum mismatch (the map's file was changed)")


def check_made_with(state: MapState, url: str, made_with: Mapping[str, object], what: str) -> None:
    """Raise MapError naming the field and the map's ``map.json`` when ``made_with`` differs from the map's.

    Args:
        made_with: :data:`~.format.MADE_WITH` fields of the run (a subset: those it knows).
        what: the run, as the message names it ("this run", "the agent").
    """
    where = Store(url).url_of(MAP_STATE)
    for name, ours in made_with.items():
        theirs = state.made_with.get(name)
        if theirs != ours:
            raise MapError(f"{where}: {name} is {theirs!r} in the map but {ours!r} in {what}; run it with "
                           f"the configuration the map was made with")


def check_loaded(url: str, state: MapState, submaps: Sequence[MapSubmap], buf: GlobalBuffer) -> None:
    """Check that the map's ``submaps``, read first and in this order into ``buf``, all loaded under the
    names the map gives them, and that the map has a pose for each of their keyframes.

    Raises:
        MapError: a submap was left out (missing, tampered: the reason names the file) or renamed, or
            ``map.json`` lacks a keyframe's pose.
    """
    mine = {absolute_url(s.url) for s in submaps}
    for skipped in buf.skipped:
        if absolute_url(skipped.url) in mine:
            raise MapError(f"map {url}: its submap cannot be read: {skipped.reason}")
    for agent, s in zip(buf.agents, submaps):
        if agent.name != s.agent or absolute_url(agent.url) != absolute_url(s.url):
            raise MapError(f"map {url}: submap {s.url} loaded as agent {agent.name!r}, the map names it {s.agent!r}")
    for g, key in buf.key_of.items():
        if buf.agent_of[g] < len(submaps) and key not in state.poses:
            raise MapError(f"{Store(url).url_of(MAP_STATE)}: no pose for keyframe {key}")


def open_map(url: str) -> tuple[MapState, dict, str]:
    """Read and verify a map: (state, report, sha256 of report.json).

    Verified: the report is there and every output it lists matches its checksum, ``map.json``
    parses at this version, and every submap's manifest is there with the recorded sha256.

    Raises:
        MapError: the folder, a file or a submap is missing, changed or malformed (named in the message).
    """
    store = Store(url)
    if not store.exists():
        raise MapError(f"map folder not found: {store.url}")
    if not store.exists(REPORT):
        raise MapError(f"{store.url_of(REPORT)}: missing; not a complete fused folder (a fusion killed before "
                       "its end leaves none)")
    blob = store.read_bytes(REPORT)
    try:
        report = json.loads(blob)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapError(f"{store.url_of(REPORT)}: not valid JSON ({exc})") from None
    if not isinstance(report, dict):
        raise MapError(f"{store.url_of(REPORT)}: expected a JSON object")
    if not store.exists(MAP_STATE):
        raise MapError(f"{store.url_of(MAP_STATE)}: missing; this fused folder was written before maps had a "
                       "state; fuse its submaps again to make it a map")
    check_outputs(store, report)
    try:
        state = MapState.from_json(store.read_bytes(MAP_STATE), store.url_of(MAP_STATE))
    except DataError as exc:
        raise MapError(str(exc)) from None
    for s in state.submaps:
        digest = manifest_sha256(s.url)
        if digest != s.manifest_sha256:
            raise MapError(f"{Store(s.url).url_of(MANIFEST)}: checksum mismatch: agent {s.agent}'s submap changed "
                           f"since the map {store.url} was fused")
    return state, report, sha256(blob)


def load_pairs(url: str, state: MapState, cache: PairCache) -> int:
    """Put the stored matches of ``state``'s edges into ``cache`` unless there (nothing is decoded);
    returns how many edges the state holds.

    Raises:
        MapError: a stored pair is unreadable or holds another pair than its edge (named).
    """
    store = Store(url)
    for e, rel in zip(state.edges, state.pairs):
        if (tuple(e.i), tuple(e.j)) in cache:
            continue
        try:
            key_i, key_j, edge = read_pair(store.read_bytes(rel))
        except (OSError, ValueError) as exc:
            raise MapError(f"{store.url_of(rel)}: {exc}") from None
        if (key_i, key_j) != (tuple(e.i), tuple(e.j)):
            raise MapError(f"{store.url_of(rel)}: holds the pair {key_i}-{key_j}, not the edge {e.i}-{e.j}")
        cache.put(key_i, key_j, edge)
    return len(state.edges)
