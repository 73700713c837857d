"""The fused folder format: what ``gtsam-mamd fuse`` writes (:mod:`.fuse`) and :func:`open_run` reads.

A fused folder (a local path or an fsspec URL)::

    trajectories/<agent>.txt   every frame with a pose, TUM, global frame (``T_wk T_kf``)
    keyframes/<agent>.txt      the fused keyframe poses, TUM
    map.ply                    keyframe points of the reference component; per-vertex ``agent``
                               is the agent's index in the report's ``agents``
    map_component<k>.ply       the points of each further component (own frame), if any
    transforms.json            per-agent Sim(3) into the global frame, and ``keyframe_scales``: the
                               Sim(3) scale of each fused keyframe (which its TUM line drops)
    map.json                   the map state (:class:`MapState`): what a later session joining this
                               map reads (``fuse --map``, :mod:`.join`)
    pairs/<pair>.npz           the stored matches of each accepted edge's keyframe pair
    report.json                written last: ``agents`` lists ``{"name", "url", ...}`` per fused
                               agent (the submap, for its manifest), ``skipped`` the submaps left
                               out (``{"url", "reason"}``), ``components`` the agent groups,
                               ``timings`` the server's per-stage seconds, ``wall_seconds`` its total

:func:`open_run` reads a run folder of either layout: one agent's submap
(:mod:`gtsam_mamd.submap.format`, in the agent's own frame) or a fused folder. Without a report,
a fused folder's agents are the files in ``keyframes/``.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np

from gtsam_mamd.data.ply import read_ply
from gtsam_mamd.data.tum import Trajectory
from gtsam_mamd.errors import DataError, MamdError
from gtsam_mamd.submap.format import KEYFRAMES_TUM, MANIFEST, MAP_PLY, TRAJECTORY_TUM, Manifest, sha256
from gtsam_mamd.submap.reader import read_manifest
from gtsam_mamd.submap.store import Store

REPORT = "report.json"
TRANSFORMS = "transforms.json"
#: The key of an agent's fused keyframe scales in ``transforms.json`` (keyframes/ order).
KEYFRAME_SCALES = "keyframe_scales"
MAP = MAP_PLY
KEYFRAMES_DIR = "keyframes"
TRAJECTORIES_DIR = "trajectories"
COMPONENT_PREFIX = "map_component"


def keyframes_file(agent: str) -> str:
    """Relative path of an agent's fused keyframe poses."""
    return f"{KEYFRAMES_DIR}/{agent}.txt"


def trajectory_file(agent: str) -> str:
    """Relative path of an agent's fused frame poses."""
    return f"{TRAJECTORIES_DIR}/{agent}.txt"


def component_map(k: int) -> str:
    """Relative path of the points of component ``k`` (0: the reference component, ``map.ply``)."""
    return MAP if k == 0 else f"{COMPONENT_PREFIX}{k}.ply"


@dataclass
class RunAgent:
    """One agent of a run: its estimates (in the run's frame) and, when known, its manifest."""

    name: str
    keyframes: Trajectory
    frames: Optional[Trajectory]
    manifest: Optional[Manifest]


@dataclass
class Run:
    """A run folder's content.

    Attributes:
        url: the folder.
        layout: ``"submap"``, ``"fused"`` or ``"localization"`` (``agent --localize-only``: the
            frames' poses in a map's frame; every agent's ``keyframes`` is empty).
        agents: name -> agent, in the run's order.
        map_xyz: (N, 3) map points in the run's frame, or None without ``map.ply``.
        map_labels: (N,) agent index of each point (into ``agents``' order), or None.
        report: the fused run's ``report.json``.
        skipped: submap URL (or agent name) -> why the server (or the evaluation) left it out.
    """

    url: str
    layout: str
    agents: dict[str, RunAgent]
    map_xyz: Optional[np.ndarray] = None
    map_labels: Optional[np.ndarray] = None
    report: Optional[dict] = None
    skipped: dict[str, str] = field(default_factory=dict)


def _local(store: Store, rel: str, tmp: Path) -> Path:
    """A local path holding ``rel`` of ``store`` (copied into ``tmp`` for remote stores)."""
    if store.local:
        return Path(store.path(rel))
    path = tmp / rel.replace("/", "__")
    path.write_bytes(store.read_bytes(rel))
    return path


def _trajectory(store: Store, rel: str, tmp: Path) -> Trajectory:
    if not store.exists(rel):
        raise DataError(f"{store.url}: {rel} not found")
    t = Trajectory.read(_local(store, rel, tmp))
    return Trajectory(t.timestamps, t.poses, store.url_of(rel))


def _json(store: Store, rel: str) -> dict:
    try:
        doc = json.loads(store.read_bytes(rel))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{store.url_of(rel)}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise DataError(f"{store.url_of(rel)}: expected a JSON object")
    return doc


def _map(store: Store, tmp: Path, n_agents: int) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
    if not store.exists(MAP):
        return None, None
    ply = read_ply(_local(store, MAP, tmp))
    labels = ply.get("agent")
    if labels is None:
        return ply["xyz"], None
    labels = np.asarray(labels).astype(np.int64)
    if len(labels) and (labels.min() < 0 or labels.max() >= n_agents):
        raise DataError(f"{store.url_of(MAP)}: agent labels span {labels.min()}..{labels.max()} but the run "
                        f"has {n_agents} agents")
    return ply["xyz"], labels


def _report_agents(report: dict, where: str) -> dict[str, dict]:
    """The report's agents as name -> entry (``{"name", "url", ...}``), in the report's order."""
    agents = report.get("agents")
    try:
        return {str(a["name"]): a for a in agents}
    except (KeyError, TypeError):
        raise DataError(f"{where}: 'agents' must list entries with a 'name'") from None


def _entry_manifest(entry: dict) -> Optional[Manifest]:
    """The manifest of a report entry's submap (``url``), or None when it cannot be read."""
    url = entry.get("url")
    if not isinstance(url, str):
        return None
    try:
        return read_manifest(url)
    except MamdError:
        return None


def open_run(url: Union[str, Path]) -> Run:
    """Read a run folder (a submap or a fused folder, see the module docstring).

    Raises:
        DataError: no such folder, a folder of neither layout, or no agent with a keyframe trajectory.
    """
    store = Store(url)
    if not store.exists():
        raise DataError(f"run folder not found: {store.url}")
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        if store.exists(MANIFEST):
            manifest = read_manifest(store.url)
            name = manifest.agent.name or Path(store.root).name
            if manifest.localization:  # no keyframes and no map of its own: the frames' poses in the map's frame
                none = Trajectory(np.zeros(0), np.zeros((0, 4, 4)), store.url_of(KEYFRAMES_TUM))
                agent = RunAgent(name, none, _trajectory(store, TRAJECTORY_TUM, tmp), manifest)
                return Run(store.url, "localization", {name: agent})
            frames = _trajectory(store, TRAJECTORY_TUM, tmp) if store.exists(TRAJECTORY_TUM) else None
            agent = RunAgent(name, _trajectory(store, KEYFRAMES_TUM, tmp), frames, manifest)
            xyz, _ = _map(store, tmp, 1)
            return Run(store.url, "submap", {name: agent}, xyz, None if xyz is None else np.zeros(len(xyz), np.int64))
        if not (store.exists(REPORT) or store.exists(KEYFRAMES_DIR)):
            raise DataError(f"{store.url}: not a run folder: neither a submap ({MANIFEST}) nor a fused run "
                            f"({REPORT} or {KEYFRAMES_DIR}/)")
        report = _json(store, REPORT) if store.exists(REPORT) else None
        if report is not None:
            entries = _report_agents(report, store.url_of(REPORT))
        else:
            entries = {n[:-len(".txt")]: {} for n in store.listdir(KEYFRAMES_DIR) if n.endswith(".txt")}
        agents = {}
        skipped = {str(s.get("url")): str(s.get("reason")) for s in (report or {}).get("skipped") or []
                   if isinstance(s, dict)}
        for name, entry in entries.items():
            if not store.exists(keyframes_file(name)):
                skipped[name] = f"no {keyframes_file(name)} in the run"
                continue
            frames_rel = trajectory_file(name)
            frames = _trajectory(store, frames_rel, tmp) if store.exists(frames_rel) else None
            agents[name] = RunAgent(name, _trajectory(store, keyframes_file(name), tmp), frames,
                                    _entry_manifest(entry))
        if not agents:
            raise DataError(f"{store.url}: no agent has a keyframe trajectory ({keyframes_file('<agent>')})"
                            + (f"; left out: {skipped}" if skipped else ""))
        xyz, labels = _map(store, tmp, len(entries))
        if labels is not None:  # labels index the report's agents; renumber to the evaluated ones
            order = {name: k for k, name in enumerate(entries)}
            remap = np.full(len(entries), -1, dtype=np.int64)
            for k, name in enumerate(agents):
                remap[order[name]] = k
            keep = remap[labels] >= 0
            xyz, labels = xyz[keep], remap[labels[keep]]
        return Run(store.url, "fused", agents, xyz, labels, report, skipped)


#: A fused folder's map state (:class:`MapState`), which ``fuse --map`` starts from.
MAP_STATE = "map.json"
#: The folder of a map's stored keyframe pairs (one ``.npz`` per accepted pair, see :mod:`.pair_store`).
PAIRS_DIR = "pairs"
MAP_FORMAT = "gtsam-mamd map"
#: The map state's version: raised whenever a field is added, removed or changes meaning; a reader
#: accepts only its own version.
MAP_VERSION = 1
#: The fields a map and the run joining it must agree on (:attr:`MapState.made_with`).
MADE_WITH = ("prior", "use_calib", "fix_scale", "retrieval_method", "image_size")


@dataclass
class MapSubmap:
    """A submap fused into a map: its agent's name in the map, its URL, and the sha256 of its manifest."""

    agent: str
    url: str
    manifest_sha256: str


@dataclass
class MapEdge:
    """An accepted edge of a map between two keyframes (agent name, keyframe id), its kind and source."""

    i: tuple[str, int]
    j: tuple[str, int]
    kind: str
    source: str


@dataclass
class MapState:
    """What a join needs of a fused folder (``map.json``).

    Attributes:
        made_with: :data:`MADE_WITH` -> value (image size as [W, H]).
        submaps: the fused submaps, the reference agent first.
        poses: (agent name, keyframe id) -> fused (4, 4) camera-to-world Sim(3), the map's frame.
        transforms: agent name -> fused (4, 4) Sim(3) from the agent's own frame into the map's.
        components: agent names per component (the first holds the reference).
        edges: the accepted edges; their matches are ``pairs/<file>`` (:attr:`pairs`).
        pairs: relative paths of the stored pairs, one per edge, in ``edges`` order.
        final: the map is marked final (joins keep its keyframes fixed by default).
        parent: ``{"url", "report_sha256"}`` of the map this one extended, or None.
    """

    made_with: dict
    submaps: list[MapSubmap]
    poses: dict[tuple[str, int], np.ndarray]
    transforms: dict[str, np.ndarray]
    components: list[list[str]]
    edges: list[MapEdge]
    pairs: list[str]
    final: bool = False
    parent: Optional[dict] = None

    def to_json(self) -> bytes:
        """``map.json``; floats are written exactly (shortest round-trip repr)."""
        doc = {"format": MAP_FORMAT, "version": MAP_VERSION, "made_with": self.made_with,
               "final": self.final, "parent": self.parent,
               "submaps": [vars(s) for s in self.submaps],
               "poses": [[a, int(k), np.asarray(T, dtype=np.float64).reshape(-1).tolist()]
                         for (a, k), T in self.poses.items()],
               "transforms": {a: np.asarray(T, dtype=np.float64).reshape(-1).tolist()
                              for a, T in self.transforms.items()},
               "components": self.components,
               "edges": [[list(e.i), list(e.j), e.kind, e.source, p] for e, p in zip(self.edges, self.pairs)]}
        return json.dumps(doc, indent=1).encode()

    @classmethod
    def from_json(cls, blob: bytes, where: str) -> "MapState":
        """Parse ``map.json`` (``where`` names the file in errors).

        Raises:
            DataError: not JSON, another format or version, or a malformed field (named).
        """
        try:
            doc = json.loads(blob)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DataError(f"{where}: not valid JSON ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != MAP_FORMAT:
            raise DataError(f"{where}: not a {MAP_FORMAT} state (field 'format')")
        if doc.get("version") != MAP_VERSION:
            raise DataError(f"{where}: map version {doc.get('version')!r}, but this gtsam-mamd reads version "
                            f"{MAP_VERSION} only (field 'version'); fuse the map's submaps afresh")
        field_name = "made_with"
        try:
            made_with = {k: doc["made_with"][k] for k in MADE_WITH}
            field_name = "submaps"
            submaps = [MapSubmap(str(s["agent"]), str(s["url"]), str(s["manifest_sha256"])) for s in doc["submaps"]]
            field_name = "poses"
            poses = {(str(a), int(k)): _pose(T) for a, k, T in doc["poses"]}
            field_name = "transforms"
            transforms = {str(a): _pose(T) for a, T in doc["transforms"].items()}
            field_name = "components"
            components = [[str(a) for a in c] for c in doc["components"]]
            field_name = "edges"
            edges, pairs = [], []
            for i, j, kind, source, rel in doc["edges"]:
                edges.append(MapEdge((str(i[0]), int(i[1])), (str(j[0]), int(j[1])), str(kind), str(source)))
                pairs.append(str(rel))
            field_name = "final"
            final = bool(doc.get("final", False))
            field_name = "parent"
            parent = doc.get("parent")
            if parent is not None and not {"url", "report_sha256"} <= set(parent):
                raise KeyError("url")
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"{where}: malformed field '{field_name}' ({exc!r})") from None
        return cls(made_with, submaps, poses, transforms, components, edges, pairs, final, parent)


def _pose(flat) -> np.ndarray:
    """A (4, 4) float64 pose from 16 numbers."""
    T = np.asarray(flat, dtype=np.float64)
    if T.shape != (16,) or not np.isfinite(T).all():
        raise ValueError("a pose is 16 finite numbers")
    return T.reshape(4, 4)


def lineage(url: Union[str, Path]) -> list[str]:
    """A map and its ancestors, newest first: each ``map.json``'s parent, in turn.

    Raises:
        DataError: a parent whose ``report.json`` is missing or no longer has the checksum its child
            recorded (the file is named), or a chain that loops.
    """
    chain = [Store(url).url]
    while True:
        store = Store(chain[-1])
        parent = _json(store, MAP_STATE).get("parent") if store.exists(MAP_STATE) else None
        if not isinstance(parent, dict):
            return chain
        up = Store(str(parent.get("url")))
        if not up.exists(REPORT):
            raise DataError(f"{up.url_of(REPORT)}: missing; it is the parent map of {store.url}")
        if sha256(up.read_bytes(REPORT)) != parent.get("report_sha256"):
            raise DataError(f"{up.url_of(REPORT)}: checksum mismatch: the parent map of {store.url} changed "
                            "after it was joined")
        if up.url in chain:
            raise DataError(f"{store.url_of(MAP_STATE)}: the parent chain loops back to {up.url}")
        chain.append(up.url)
