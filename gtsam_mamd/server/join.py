"""A session joining a map: ``gtsam-mamd fuse --agents NEW/* --map OLD --out NEW_MAP``.

The old map (a fused folder, :mod:`.map_state`) is opened and verified, and must have been made
like the run (:data:`~.format.MADE_WITH`: prior, calibration, scale, retrieval method; refused by
field otherwise). Its submaps are read again, first and in its order, so that its agents keep
their names; the new submaps follow. :func:`~.loops.propose` then proposes only pairs with a new
keyframe: the new agents' own edges and retrieval, each new keyframe against every other agent and
the hits on new keyframes of each old keyframe's query against every other agent (exactly the
candidates with a new keyframe of a fusion of all agents from scratch). The old accepted edges are carried over with their
stored matches (the pair cache is filled from ``pairs/``), so no old pair is decoded again.

The old agents of the map's first component keep the map's fused transforms; each new agent is
placed by its alignment relative to them, except an agent that started in this very map
(``agent --map``; its manifest's ``map`` names the map's report checksum): its frame is the map's,
so it is placed at the identity whatever the alignment estimated. The solve starts from the old fused poses exactly. With
``map_fixed`` every old keyframe of that component is held fixed in all 7 DOF (and edges between two
of them, constant, are left out of the solve), so those poses come out bitwise unchanged; otherwise
the whole graph is refined, with the gauge of a fresh fusion (the reference's first keyframe, at its
old pose). The output is a new complete fused folder whose report and ``map.json`` name the parent;
the old folder is only read.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Sequence

import numpy as np

from factors import sim3
from gtsam_mamd.errors import MapError
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.kinds import CandidateSource, EdgeKind
from gtsam_mamd.server.align import Alignment
from gtsam_mamd.server.buffer import GlobalBuffer
from gtsam_mamd.server.format import MapState
from gtsam_mamd.server.loops import Candidate, PairCache
from gtsam_mamd.server.map_state import absolute_url, check_loaded, check_made_with, load_pairs, open_map
from gtsam_mamd.submap.store import Store


class Join:
    """The parent map of a fusion and how it is extended.

    Args:
        url: the old map (fused folder, path or fsspec URL).
        map_fixed: hold the old keyframes fixed; None: fixed when the map is marked final.

    Raises:
        MapError: the map is missing, changed, of another version or malformed (see :func:`open_map`).
    """

    def __init__(self, url: str, map_fixed: bool | None = None) -> None:
        self.url = str(url)
        self.state: MapState
        self.state, self.report, self.report_sha256 = open_map(self.url)
        self.map_fixed = self.state.final if map_fixed is None else bool(map_fixed)
        self.new: set[int] = set()
        self.anchored: set[int] = set()
        #: new agents that started in this map (``agent --map``): their frame is the map's
        self.known: set[int] = set()

    @property
    def parent(self) -> dict:
        """``{"url", "report_sha256"}`` of the old map, as the new map records it."""
        return {"url": absolute_url(self.url), "report_sha256": self.report_sha256}

    def check_output(self, out: str) -> None:
        """Refuse to write the new map into the old one."""
        if absolute_url(Store(out).url.rstrip("/")) == absolute_url(Store(self.url).url.rstrip("/")):
            raise MapError(f"{out}: the output folder is the map being extended; give another --out "
                           "(the old map is never written)")

    def check_made_with(self, made_with: Mapping[str, object]) -> None:
        """Raise MapError naming the field and ``map.json`` when the run differs from the map's.

        Args:
            made_with: the run's prior, ``use_calib``, ``fix_scale`` and retrieval method (a new
                submap of another image size than the map's is left out by the buffer, with the reason).
        """
        check_made_with(self.state, self.url, made_with, "this run")

    def submap_urls(self, new_urls: Sequence[str]) -> list[str]:
        """The old map's submaps (in its order), then the new ones."""
        return [s.url for s in self.state.submaps] + [str(u) for u in new_urls]

    def bind(self, buf: GlobalBuffer) -> None:
        """Check that every old submap loaded under its name in the map, and note the new agents.

        Raises:
            MapError: an old submap was left out (missing, tampered: the reason names the file) or renamed.
        """
        check_loaded(self.url, self.state, self.state.submaps, buf)
        n_old = len(self.state.submaps)
        self.new = {a.index for a in buf.agents[n_old:]}
        self.known = {a.index for a in buf.agents[n_old:]
                      if a.data.manifest.map is not None and a.data.manifest.map.report_sha256 == self.report_sha256}
        first = set(self.state.components[0]) if self.state.components else set()
        self.anchored = {a.index for a in buf.agents[:n_old] if a.name in first}

    def load_pairs(self, cache: PairCache) -> int:
        """Fill ``cache`` with the old edges' stored matches; returns how many."""
        return load_pairs(self.url, self.state, cache)

    def candidates(self, buf: GlobalBuffer, proposed: Sequence[Candidate]) -> list[Candidate]:
        """The old accepted edges first (their matches are cached), then the proposed pairs not among them."""
        out: dict[tuple[int, int], Candidate] = {}
        for e in self.state.edges:
            i, j = buf.gid_of[tuple(e.i)], buf.gid_of[tuple(e.j)]
            i, j = min(i, j), max(i, j)
            out[(i, j)] = Candidate(i, j, EdgeKind(e.kind), CandidateSource(e.source))
        for c in proposed:
            out.setdefault(c.key, c)
        return list(out.values())

    def anchor(self, buf: GlobalBuffer, alignment: Alignment) -> Alignment:
        """The alignment with the old agents of the map's first component at the map's fused transforms
        and the agents that started in the map (:attr:`known`) at the identity, and every other agent
        of their components moved with them along the spanning tree (whose fits are relative). The
        components holding a placed agent become one, the first."""
        if alignment.shared_origin or not (self.anchored or self.known):
            return alignment
        T = dict(alignment.transforms)
        placed = {a: self.state.transforms[buf.agents[a].name] for a in self.anchored if alignment.component[a] == 0}
        placed.update({a: np.eye(4) for a in self.known})
        T.update(placed)
        est = alignment.estimated
        links = list(alignment.tree) + [(c, p) for p, c in alignment.tree]
        reached = set(placed)
        grew = True
        while grew:
            grew = False
            for p, c in links:
                if p in reached and c not in reached:
                    T[c] = T[p] @ sim3.inverse(est[p]) @ est[c]
                    reached.add(c)
                    grew = True
        merged = {alignment.component[a] for a in reached} | {0}
        if merged == {0}:
            return dataclasses.replace(alignment, transforms=T)
        first = [a for k, comp in enumerate(alignment.components) if k in merged for a in comp]
        rest = [comp for k, comp in enumerate(alignment.components) if k not in merged]
        components = [first] + rest
        component = {a: k for k, comp in enumerate(components) for a in comp}
        return dataclasses.replace(alignment, transforms=T, components=components, component=component)

    def old_gids(self, buf: GlobalBuffer, alignment: Alignment) -> list[int]:
        """The old keyframes in the map's frame: those of anchored agents still in the first component."""
        return [g for a in sorted(self.anchored) if alignment.component[a] == 0 for g in buf.agents[a].gids]

    def start(self, buf: GlobalBuffer, alignment: Alignment, start: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """Initial poses with every old keyframe in the map's frame at its fused pose, exactly."""
        out = dict(start)
        for g in self.old_gids(buf, alignment):
            out[g] = self.state.poses[buf.key_of[g]].copy()
        return out

    def fixed(self, buf: GlobalBuffer, alignment: Alignment, gauge: list[int]) -> list[int]:
        """The gauge, plus every old keyframe in the map's frame under ``map_fixed``."""
        if not self.map_fixed:
            return gauge
        return sorted(set(gauge) | set(self.old_gids(buf, alignment)))

    def graph_edges(self, fixed: Sequence[int], edges: list[Edge]) -> list[Edge]:
        """``edges`` without those between two fixed keyframes (they cost a constant)."""
        held = set(fixed) if self.map_fixed else set()
        return [e for e in edges if not (e.i in held and e.j in held)]

    def poses(self, buf: GlobalBuffer, alignment: Alignment, poses: dict[int, np.ndarray],
              start: Mapping[int, np.ndarray]) -> dict[int, np.ndarray]:
        """Under ``map_fixed`` the old keyframes keep their map poses bitwise."""
        if not self.map_fixed:
            return poses
        out = dict(poses)
        for g in self.old_gids(buf, alignment):
            out[g] = start[g]
        return out

    def record(self, buf: GlobalBuffer) -> dict:
        """The report's ``join`` entry."""
        return {"parent": self.parent["url"], "map_fixed": self.map_fixed,
                "old_agents": [s.agent for s in self.state.submaps],
                "new_agents": [buf.agents[a].name for a in sorted(self.new)],
                "started_in_map": [buf.agents[a].name for a in sorted(self.known)],
                "carried_edges": len(self.state.edges)}
