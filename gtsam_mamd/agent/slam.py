"""One agent's local SLAM: tracking, keyframes, retrieval loop edges, the local graph, relocalisation.

The state machine follows MASt3R-SLAM (its ``main.py``, ``tracker.py`` and ``global_opt.py``;
docs/fidelity.md), single-threaded and deterministic:

- **INIT** (first frame): mono prediction, keyframe 0 at the identity, fixed in all 7 DOF.
- **TRACKING**: each frame is tracked against the current (reference) keyframe and fused into it.
  When the keyframe rule fires, with ``tracking.keyframe_rule: reuse`` the tracker first tries the
  existing keyframes near the frame's pose that retrieval and the covisibility graph propose
  (:meth:`AgentSLAM._reuse`) and switches its reference to the best one that reaches
  ``tracking.reuse_overlap``; a loop edge between the two references (when they have none), and
  every ``tracking.reuse_solve_every`` switches a whole-graph solve, then tell the graph of the revisit.
  Otherwise (always with ``new``, MASt3R-SLAM's rule) the frame becomes a keyframe with the
  pointmap of its tracking pass; it gets an edge to the reference it was tracked against (always
  kept) and to the keyframes retrieval proposes (kept when both directions reach
  ``local_opt.min_match_frac``; each keyframe keeps its ``local_opt.max_loop_edges`` strongest
  loop edges); then the graph is optimised by LM. As in
  MASt3R-SLAM's ``main.py`` the query returns the top ``retrieval.k`` keyframes and the
  predecessor may be one of them (``retrieval.exclude_predecessor`` keeps it out, so that every
  keyframe gets up to k loop candidates).
- **RELOC** (after tracking loss): each frame gets a mono prediction and is matched against the
  retrieved keyframes; it is accepted when every candidate (``reloc.strict``) or at least one reaches
  ``reloc.min_match_frac``. It then becomes a keyframe at the top candidate's pose, the graph is
  solved, and tracking resumes from the *new* keyframe with fresh matches (avoiding the original's
  stale-match and stale-pose bugs).
- **PLACE** (in a fused map, ``agent --map``; :class:`~gtsam_mamd.agent.base_map.BaseMap`): instead
  of INIT, each frame is matched against the map keyframes that retrieval proposes, by the same rule
  as RELOC, until one passes; its pose is then solved against those keyframes, held fixed, so the
  agent lives in the map's fused frame. Mapping, the placed frame becomes keyframe 0 at that pose
  (the gauge) and the agent goes on as above, except that each new keyframe also gets loop edges
  from the map keyframes that retrieval proposes, and every solve holds those map keyframes fixed,
  so that the agent's map stays in the map's frame instead of drifting from it. With
  ``localize_only`` the map keyframes are the agent's keyframes: frames are tracked against them
  without fusing, the reference switches between them as under ``keyframe_rule: reuse``, no
  keyframe is added, no graph solved, and a lost frame goes back to PLACE. A frame that cannot be
  placed is reported lost.

Every frame keeps its pose relative to its reference keyframe, so that after optimisation every
frame's pose is ``T_wk T_kf``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import Enum
from typing import Optional

import numpy as np
import torch

from factors import sim3
from gtsam_mamd.agent.base_map import BaseMap
from gtsam_mamd.agent.payloads import KeyframePayloads
from gtsam_mamd.config import Config
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import MapError
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe, near_keyframes
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.frontend.tracking import FrameTracker
from gtsam_mamd.graph.builder import excess_loops, local_window, optimize_keyframes
from gtsam_mamd.graph.edges import Edge, match_pairs
from gtsam_mamd.kinds import EdgeKind, FrameStatus
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.prior.retrieval_method import announce, choose
from gtsam_mamd.submap.format import MapOrigin
from gtsam_mamd.timing import StageTimer
from retrieval import AsmkIndex, KeyframeIndex


#: Graph node id of map keyframe 0 while mapping in a map (map keyframe m is node ``MAP_NODE0 + m``).
MAP_NODE0 = 1 << 32


class Mode(Enum):
    INIT = "init"
    TRACKING = "tracking"
    RELOC = "reloc"
    PLACE = "place"


@dataclass
class FrameRecord:
    """Where a frame ended up.

    Attributes:
        index: frame index in the (subsampled) sequence.
        timestamp: seconds.
        kf: reference keyframe id, or -1 while lost (no pose).
        T_kf: (4, 4) frame camera in the reference keyframe's camera.
        status: where it ended up.
    """

    index: int
    timestamp: float
    kf: int
    T_kf: np.ndarray
    status: FrameStatus


@dataclass
class AgentStats:
    """Counters for the manifest and the report."""

    frames: int = 0
    lost: int = 0
    relocalisations: int = 0
    reloc_attempts: int = 0
    loop_candidates: int = 0
    loop_edges: int = 0
    #: loop edges dropped to keep each keyframe's ``local_opt.max_loop_edges`` strongest
    loop_edges_dropped: int = 0
    #: times the tracker switched its reference to an existing keyframe instead of making a new one
    reuses: int = 0
    #: whole-graph solves after switches of reference (``tracking.reuse_solve_every``)
    reuse_solves: int = 0
    #: frames placed in the base map (the first one, and each after a loss with ``localize_only``)
    placements: int = 0
    #: loop edges from map keyframes to the agent's own, mapping in a map
    map_edges: int = 0
    solves: int = 0
    full_solves: int = 0
    #: tracked frames whose pose solve needed damping (an ill-conditioned, not a lost, frame)
    damped_frames: int = 0
    messages: list[str] = field(default_factory=list)


class AgentSLAM:
    """Single-agent SLAM over a stream of network-resolution frames.

    Args:
        prior: the pointmap prior.
        cfg: the run configuration.
        agent_id: this agent's id (in the retrieval index).
        timer: stage timer shared with the caller.
        T_w0: pose of the first keyframe (default: the identity, so the agent's map lives in the
            frame of its first camera); benchmarks with a shared origin pass the ground-truth start.
        base: a fused map to start in (PLACE instead of INIT; ``T_w0`` is then unused).
        localize_only: track in ``base`` without adding keyframes (needs ``base``).
    """

    def __init__(self, prior: PointmapPrior, cfg: Config, agent_id: int = 0, timer: Optional[StageTimer] = None,
                 T_w0: Optional[np.ndarray] = None, base: Optional[BaseMap] = None, localize_only: bool = False):
        if localize_only and base is None:
            raise ValueError("localize_only needs a base map")
        self.prior = prior
        self.cfg = cfg
        self.agent_id = agent_id
        self.timer = timer or StageTimer()
        self.residual = ResidualModel.resolve(cfg, prior)
        self.tracker = FrameTracker(prior, cfg.tracking, cfg.matching, self.residual, self.timer)
        self.keyframes: list[Keyframe] = []
        self.edges: list[Edge] = []
        self.frames: list[FrameRecord] = []
        self.index: Optional[KeyframeIndex | AsmkIndex] = None
        self.mode = Mode.INIT
        self.stats = AgentStats()
        self._T_last: Optional[np.ndarray] = None
        #: the last tracked inter-frame motion (camera f in camera f-1); None at the start and after a loss
        self._velocity: Optional[np.ndarray] = None
        self._T_w0 = np.eye(4) if T_w0 is None else np.asarray(T_w0, dtype=np.float64)
        self._last_full = True
        #: the keyframe frames are tracked against (the newest one under ``keyframe_rule: new``)
        self._ref = 0
        #: (i, j) -> match fraction of each loop edge (its strength, kept while its matches are offloaded)
        self._strength: dict[tuple[int, int], float] = {}
        #: keyframes of the last windowed solve (kept resident; empty after a whole-graph solve)
        self._last_nodes: set[int] = set()
        self.payloads = KeyframePayloads(self.keyframes, prior.device,
                                         enabled=cfg.local_opt.window > 0 and not localize_only, edges=self.edges)
        self.retrieval = choose(prior, cfg.retrieval.method, cfg.retrieval.min_thresh)
        announce(self.retrieval)
        self._min_score = self.retrieval.min_score
        self.localize_only = localize_only
        #: the map the agent started in, as its manifest records it (None: its own frame)
        self.map_origin: Optional[MapOrigin] = None if base is None else base.origin(localize_only)
        #: the map until the agent is placed in it (kept with ``localize_only``: its keyframes are the agent's)
        self.base = base
        self._map_index: Optional[KeyframeIndex | AsmkIndex] = None
        #: mapping in a map, once placed: node id -> map keyframe (held fixed), and their loop edges to ours
        self._map_nodes: dict[int, Keyframe] = {}
        self._map_edges: list[Edge] = []
        if base is not None:
            self.mode = Mode.PLACE
            for m, descriptors in enumerate(base.retrieval):
                self._map_index = self._index_rows(m, descriptors, self._map_index)
            if localize_only:
                self.keyframes.extend(base.keyframes)
                self.index = self._map_index

    # ------------------------------------------------------------------ per frame
    def process(self, frame: Frame) -> FrameRecord:
        """Process the next frame; returns its record."""
        self.stats.frames += 1
        if self.mode is Mode.INIT:
            record = self._initialise(frame)
        elif self.mode is Mode.TRACKING:
            record = self._track(frame)
        elif self.mode is Mode.PLACE:
            record = self._place(frame)
        else:
            record = self._relocalise(frame)
        self.frames.append(record)
        if record.status is FrameStatus.LOST:
            self.stats.lost += 1
            self._velocity = None
        else:
            self._T_last = self.keyframes[record.kf].T_wc @ record.T_kf
        return record

    def _initialise(self, frame: Frame) -> FrameRecord:
        with self.timer.stage("prior"):
            X, C = self.prior.mono(frame)
        kf = self._add_keyframe(frame, self._T_w0, self._initial_map(X, C))
        self.index = self._index_add(kf, self.index)
        self.mode = Mode.TRACKING
        return FrameRecord(frame.index, frame.timestamp, kf.id, np.eye(4), FrameStatus.KEYFRAME)

    def _track(self, frame: Frame) -> FrameRecord:
        kf = self.keyframes[self._ref]
        res = self.tracker.track(frame, kf, self._pose_guess(), fuse=not self.localize_only)
        if not res.ok:
            self.stats.messages.append(f"frame {frame.index}: tracking lost ({res.reason})")
            self.mode = Mode.PLACE if self.localize_only else Mode.RELOC
            return FrameRecord(frame.index, frame.timestamp, -1, np.eye(4), FrameStatus.LOST)
        self.stats.damped_frames += res.damped > 0
        # the motion from the last frame, both poses from before this frame's keyframe solve; rigid part only
        R, t, _ = sim3.decompose(sim3.relative(self._T_last, res.T_wf))
        self._velocity = sim3.make(R, t)
        if not res.new_keyframe:
            return FrameRecord(frame.index, frame.timestamp, kf.id, res.T_kf, FrameStatus.TRACKED)
        if self.localize_only or self.cfg.tracking.keyframe_rule == "reuse":
            reused = self._reuse(frame, res.T_wf)
            if reused is not None:
                return reused
        if self.localize_only:  # no map keyframe passes: keep the reference until tracking is lost
            return FrameRecord(frame.index, frame.timestamp, kf.id, res.T_kf, FrameStatus.TRACKED)
        new = self._add_keyframe(frame, res.T_wf, self._initial_map(res.X_ff, res.C_ff))
        self.tracker.reset_matches()
        self._connect(new, kf)
        return FrameRecord(frame.index, frame.timestamp, new.id, np.eye(4), FrameStatus.KEYFRAME)

    def _reuse(self, frame: Frame, T_wf: np.ndarray) -> Optional[FrameRecord]:
        """Switch the reference to an existing keyframe near the frame's pose ``T_wf`` (camera-to-world)
        that passes the keyframe rule, or None when none does (a new keyframe is needed).

        Candidates: the keyframes that retrieval proposes for the frame and the reference's neighbours
        in the graph, within ``tracking.reuse_radius`` times the local scale (the larger of the frame's
        distance to the reference and the median keyframe spacing) and ``tracking.reuse_angle``
        degrees of the frame, the ``tracking.reuse_tries`` nearest.
        """
        cfg = self.cfg.tracking
        with self.timer.stage("prior"):
            enc = self.prior.encode(frame)
        with self.timer.stage("retrieval"):
            hits = self.index.query(enc.retrieval, k=self.cfg.retrieval.k, min_score=self._min_score,
                                    agents=[self.agent_id])
        proposed = {h.keyframe_id for h in hits}
        proposed |= {n for e in self.edges if self._ref in (e.i, e.j) for n in (e.i, e.j)}
        if self.localize_only:
            proposed |= self.base.neighbours.get(self._ref, set())
        proposed.discard(self._ref)
        # the local scale: how far the frame went from the reference whose overlap fell, or the usual spacing
        scale = max(float(np.linalg.norm(T_wf[:3, 3] - self.keyframes[self._ref].T_wc[:3, 3])), self._spacing())
        ids = near_keyframes(T_wf, {k: self.keyframes[k].T_wc for k in sorted(proposed)},
                             cfg.reuse_radius * scale, cfg.reuse_angle, cfg.reuse_tries)
        if not ids:
            return None
        self.payloads.require(ids)
        # mapping, a reference must overlap well (else a new keyframe is better); localising, any that passes
        min_overlap = cfg.match_frac_thresh if self.localize_only else cfg.reuse_overlap
        found = self.tracker.best_reference(frame, [self.keyframes[k] for k in ids], T_wf, min_overlap)
        if found is None:
            self.release_inactive()
            return None
        kf, res = found
        old, self._ref = self._ref, kf.id
        self.stats.reuses += 1
        if not self.localize_only:
            self.tracker.fuse(kf, res)
            every = self.cfg.tracking.reuse_solve_every
            if not self._close_loop(old, kf.id) and every > 0 and self.stats.reuses % every == 0:
                self._solve(full=True)
                self.stats.reuse_solves += 1
        self.release_inactive()
        return FrameRecord(frame.index, frame.timestamp, kf.id, res.T_kf, FrameStatus.TRACKED)

    def _close_loop(self, a: int, b: int) -> bool:
        """After a switch of reference from keyframe ``a`` to ``b``: a loop edge between them when they have
        none and it reaches ``local_opt.min_match_frac``, then a solve, so that the graph learns the revisit.
        Returns whether it solved."""
        if any({e.i, e.j} == {a, b} for e in self.edges):
            return False
        i, j = sorted((a, b))
        self.stats.loop_candidates += 1
        loops = [e for e in self._match([self.keyframes[i]], self.keyframes[j], EdgeKind.LOOP)
                 if e.match_frac >= self.cfg.local_opt.min_match_frac]
        if loops:
            self.stats.loop_edges += len(loops)
            self._add_loops(loops)
            self._solve()
        return bool(loops)

    def _spacing(self) -> float:
        """Median distance between the camera centres of sequential keyframes, or with ``localize_only``
        of the map's covisible keyframes (world units; 0 without any)."""
        if self.localize_only:
            pairs = [(i, j) for i, ns in self.base.neighbours.items() for j in ns if i < j]
        else:
            pairs = [(e.i, e.j) for e in self.edges if e.kind == EdgeKind.SEQUENTIAL]
        d = [np.linalg.norm(self.keyframes[i].T_wc[:3, 3] - self.keyframes[j].T_wc[:3, 3]) for i, j in pairs]
        return float(np.median(d)) if d else 0.0

    def _initial_map(self, X: torch.Tensor, C: torch.Tensor) -> CanonicalPointmap:
        """A keyframe's initial canonical map from its own pointmap X (H, W, 3) and confidences C (H, W)."""
        return CanonicalPointmap.first(X, C, self.cfg.tracking.filtering_score)

    def _pose_guess(self) -> np.ndarray:
        """The tracking guess: constant velocity for priors that refine the guess (``rgbd``, whose
        dense alignment converges only from nearby and which checks every hypothesis against the
        measured depth); MASt3R-SLAM's constant position otherwise."""
        if self.prior.capabilities.needs_pose_guess and self._velocity is not None:
            return self._T_last @ self._velocity
        return self._T_last

    def _probe(self, frame: Frame, index, keyframes: list[Keyframe]) -> tuple[Optional[Keyframe], list[Edge]]:
        """Match ``frame`` against the keyframes that ``index`` retrieves from ``keyframes`` (relocalisation's
        rule): the probe keyframe (id ``len(keyframes)``, at the top candidate's pose, its mono map) and its
        loop edges to the candidates, or (None, []) when none is retrieved or the rule fails (``reloc.strict``:
        every candidate, else one, reaches ``reloc.min_match_frac``)."""
        with self.timer.stage("prior"):
            X, C = self.prior.mono(frame)
            enc = self.prior.encode(frame)
        with self.timer.stage("retrieval"):
            hits = index.query(enc.retrieval, k=self.cfg.retrieval.k, min_score=self._min_score,
                               agents=[self.agent_id])
        if not hits:
            return None, []
        candidates = [keyframes[h.keyframe_id] for h in hits]
        if keyframes is self.keyframes:  # a map's keyframes are not the payloads' (PLACE)
            self.payloads.require(h.keyframe_id for h in hits)
        probe = Keyframe(len(keyframes), frame, candidates[0].T_wc, self._initial_map(X, C))
        edges = self._match(candidates, probe, kind=EdgeKind.LOOP, guessed=False)
        good = [e for e in edges if e.match_frac >= self.cfg.reloc.min_match_frac]
        if (self.cfg.reloc.strict and len(good) < len(edges)) or not good:
            return None, []
        self.stats.messages.append(f"frame {frame.index}: matched keyframes {[e.i for e in edges]} "
                                   f"(match fractions {np.round([e.match_frac for e in edges], 3).tolist()})")
        return probe, good

    def _place(self, frame: Frame) -> FrameRecord:
        """PLACE: the frame's pose in the base map, solved against the map keyframes it matches (held fixed)."""
        base = self.base
        H, W = frame.shape
        if (W, H) != tuple(base.image_size):
            raise MapError(f"map {base.url}: its keyframes are {base.image_size[0]}x{base.image_size[1]} at the "
                           f"network resolution and this sequence's frames {W}x{H}; run the agent with the "
                           "dataset settings (dataset.img_size) the map was made with")
        self.stats.reloc_attempts += 1
        probe, good = self._probe(frame, self._map_index, base.keyframes)
        if probe is None:
            return FrameRecord(frame.index, frame.timestamp, -1, np.eye(4), FrameStatus.LOST)
        with self.timer.stage("graph"):
            nodes = {e.i: base.keyframes[e.i] for e in good}
            sol = optimize_keyframes({**nodes, probe.id: probe}, good, set(nodes), self.cfg.local_opt, self.residual)
        T_wf = sol.poses[probe.id]
        self.stats.placements += 1
        self.stats.messages.append(f"frame {frame.index}: placed in map {base.url} by its keyframes "
                                   f"{[base.keys[e.i] for e in good]}")
        self.tracker.reset_matches()
        self.mode = Mode.TRACKING
        if self.localize_only:
            self._ref = max(good, key=lambda e: e.match_frac).i
            T_kf = sim3.relative(self.keyframes[self._ref].T_wc, T_wf)
            return FrameRecord(frame.index, frame.timestamp, self._ref, T_kf, FrameStatus.RELOCALISED)
        kf = self._add_keyframe(frame, T_wf, probe.pointmap)
        self.index = self._index_add(kf, self.index)
        self._map_nodes = {MAP_NODE0 + m: k for m, k in enumerate(base.keyframes)}
        self.base = None
        return FrameRecord(frame.index, frame.timestamp, kf.id, np.eye(4), FrameStatus.KEYFRAME)

    def _relocalise(self, frame: Frame) -> FrameRecord:
        self.stats.reloc_attempts += 1
        probe, good = self._probe(frame, self.index, self.keyframes)
        if probe is None:
            return FrameRecord(frame.index, frame.timestamp, -1, np.eye(4), FrameStatus.LOST)
        self.keyframes.append(probe)
        self._add_loops(good)
        self._ref = probe.id
        self.index = self._index_add(probe, self.index)
        self._solve()
        self.stats.relocalisations += 1
        self.stats.messages.append(f"frame {frame.index}: relocalised against keyframes {[e.i for e in good]}")
        self.tracker.reset_matches()
        self.mode = Mode.TRACKING
        return FrameRecord(frame.index, frame.timestamp, probe.id, np.eye(4), FrameStatus.RELOCALISED)

    # ------------------------------------------------------------------ keyframe graph
    def _add_keyframe(self, frame: Frame, T_wc: np.ndarray, pointmap: CanonicalPointmap) -> Keyframe:
        kf = Keyframe(len(self.keyframes), frame, np.asarray(T_wc, dtype=np.float64), pointmap)
        self.keyframes.append(kf)
        return kf

    def _index_add(self, kf: Keyframe, index: Optional[KeyframeIndex | AsmkIndex]) -> KeyframeIndex | AsmkIndex:
        """``index`` (a new one when None) with keyframe ``kf`` added under this agent's id."""
        with self.timer.stage("prior"):
            enc = self.prior.encode(kf.frame)
        return self._index_rows(kf.id, enc.retrieval, index)

    def _index_rows(self, kf_id: int, descriptors, index: Optional[KeyframeIndex | AsmkIndex]
                    ) -> KeyframeIndex | AsmkIndex:
        """``index`` (a new one when None) with keyframe ``kf_id``'s (T, d) retrieval descriptors added."""
        with self.timer.stage("retrieval"):
            if index is None:
                index = self.retrieval.new_index(descriptors.shape[1], self.cfg.retrieval.index)
            index.add(kf_id, self.agent_id, descriptors)
        return index

    def _match(self, targets: list[Keyframe], kf: Keyframe, kind: EdgeKind, guessed: bool = True) -> list[Edge]:
        """Edges (target, kf) for each target, decoded and matched in one batch. ``guessed``: the poses
        are estimates in one frame, so a prior that refines a guess starts from their relative pose
        (a relocalisation probe has none)."""
        guesses = [sim3.relative(t.T_wc, kf.T_wc) for t in targets] if guessed else None
        with self.timer.stage("edges"):
            edges = match_pairs(self.prior, [(t, kf) for t in targets], self.cfg.local_opt.Q_conf, self.cfg.matching,
                                guesses=guesses, kinds=[kind] * len(targets))
        return edges

    def _connect(self, kf: Keyframe, prev: Keyframe) -> None:
        """Edges of a new keyframe to the keyframe it was tracked against (``prev``) and to retrieved
        keyframes, then a solve."""
        self._ref = kf.id
        with self.timer.stage("prior"):
            enc = self.prior.encode(kf.frame)
        exclude = [(self.agent_id, prev.id)] if self.cfg.retrieval.exclude_predecessor else []
        with self.timer.stage("retrieval"):
            hits = self.index.query(enc.retrieval, k=self.cfg.retrieval.k, min_score=self._min_score,
                                    exclude=exclude, agents=[self.agent_id])
        loop_ids = sorted({h.keyframe_id for h in hits} - {prev.id, kf.id})
        self.index = self._index_add(kf, self.index)
        seq = self._match([prev], kf, EdgeKind.SEQUENTIAL)
        self.edges.extend(seq)
        if loop_ids:
            self.stats.loop_candidates += len(loop_ids)
            self.payloads.require(loop_ids)
            loops = self._match([self.keyframes[i] for i in loop_ids], kf, EdgeKind.LOOP)
            accepted = [e for e in loops if e.match_frac >= self.cfg.local_opt.min_match_frac]
            self.stats.loop_edges += len(accepted)
            self._add_loops(accepted)
        self._link_map(kf)
        self._solve()

    def _link_map(self, kf: Keyframe) -> None:
        """Mapping in a map: loop edges from the map keyframes that retrieval proposes for ``kf`` to it,
        kept when they reach ``local_opt.min_match_frac`` (the solves hold those map keyframes fixed)."""
        if not self._map_nodes:
            return
        with self.timer.stage("prior"):
            enc = self.prior.encode(kf.frame)
        with self.timer.stage("retrieval"):
            hits = self._map_index.query(enc.retrieval, k=self.cfg.retrieval.k, min_score=self._min_score,
                                         agents=[self.agent_id])
        if not hits:
            return
        edges = self._match([self._map_nodes[MAP_NODE0 + h.keyframe_id] for h in hits], kf, EdgeKind.LOOP)
        kept = [dataclasses.replace(e, i=MAP_NODE0 + e.i) for e in edges
                if e.match_frac >= self.cfg.local_opt.min_match_frac]
        self._map_edges.extend(kept)
        self.stats.map_edges += len(kept)

    def _add_loops(self, loops: list[Edge]) -> None:
        """Add loop edges; then every keyframe they touch keeps its ``local_opt.max_loop_edges``
        strongest loop edges by match fraction (:func:`excess_loops`)."""
        for e in loops:
            self._strength[(e.i, e.j)] = e.match_frac
        self.edges.extend(loops)
        drop = excess_loops(self.edges, lambda e: self._strength[(e.i, e.j)], {n for e in loops for n in (e.i, e.j)},
                            int(self.cfg.local_opt.max_loop_edges))
        if drop:
            self.payloads.forget_edges(drop)
            gone = {id(e) for e in drop}
            self.edges[:] = [e for e in self.edges if id(e) not in gone]
            for e in drop:
                del self._strength[(e.i, e.j)]
            self.stats.loop_edges_dropped += len(drop)

    def _solve(self, full: bool = False) -> None:
        """Optimise the keyframe poses with keyframe 0 (``local_opt.pin`` keyframes) fixed.

        With ``local_opt.window`` W > 0, only the last W keyframes and their loop neighbours are
        free and the keyframes they connect to fixed (:func:`local_window`), except every
        ``local_opt.full_every`` keyframes, when ``full``, or while the graph has at most W
        keyframes: then the whole graph is solved. Mapping in a map, the loop edges from map keyframes
        to the free keyframes join the solve, those map keyframes held fixed.
        """
        opt = self.cfg.local_opt
        n = len(self.keyframes)
        pinned = set(range(min(opt.pin, n)))
        W, M = int(opt.window), int(opt.full_every)
        full = full or W <= 0 or n <= W or (M > 0 and n % M == 0)
        with self.timer.stage("graph"):
            if full:
                nodes, edges, fixed = self.keyframes, self.edges, pinned
            else:
                free, fixed, edges = local_window(self.edges, range(n - W, n), pinned,
                                                  free_loops=opt.window_loops == "free")
                if not fixed:  # the window is not anchored to the rest (e.g. after relocalisation)
                    nodes, edges, fixed, full = self.keyframes, self.edges, pinned, True
                else:
                    nodes = [self.keyframes[i] for i in sorted(free | fixed)]
            self.payloads.require(k.id for k in nodes)
            self.payloads.require_edges(edges)
            free = {k.id for k in nodes} - set(fixed)
            links = [e for e in self._map_edges if e.j in free]
            held = set(fixed) | {e.i for e in links}
            sol = optimize_keyframes({**{kf.id: kf for kf in nodes}, **{e.i: self._map_nodes[e.i] for e in links}},
                                     edges + links, held, opt, self.residual)
        for node, T in sol.poses.items():
            if node not in held:
                self.keyframes[node].T_wc = T
        self.stats.solves += 1
        self.stats.full_solves += int(full)
        self._last_full = full
        self._last_nodes = set() if full else {k.id for k in nodes}
        self.release_inactive()

    def release_inactive(self) -> None:
        """Move the payloads of the keyframes outside the window out of active memory (none without a
        window), except the reference keyframe's and those of the last windowed solve, which the next
        one mostly needs again."""
        W = int(self.cfg.local_opt.window)
        if W > 0:
            self.payloads.release(k for k in range(len(self.keyframes) - W)
                                  if k not in self._last_nodes and k != self._ref)

    def finish(self) -> None:
        """End of the sequence: a last whole-graph solve unless the last solve was one (none with ``localize_only``)."""
        if not self.localize_only and len(self.keyframes) > 1 and not self._last_full:
            self._solve(full=True)

    # ------------------------------------------------------------------ results
    def frame_poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every non-lost frame's pose ``T_wk T_kf`` with the optimised keyframe poses.

        Returns:
            frame indices (F,), timestamps (F,) in seconds and poses (F, 4, 4).
        """
        recs = [r for r in self.frames if r.kf >= 0]
        poses = np.array([self.keyframes[r.kf].T_wc @ r.T_kf for r in recs]).reshape(-1, 4, 4)
        return (np.array([r.index for r in recs], dtype=np.int64), np.array([r.timestamp for r in recs]), poses)
