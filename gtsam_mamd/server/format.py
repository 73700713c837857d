"""The fused folder format: what ``gtsam-mamd fuse`` writes (:mod:`.fuse`) and :func:`open_run` reads.

A fused folder (a local path or an fsspec URL)::

    trajectories/<agent>.txt   every frame with a pose, TUM, global frame (``T_wk T_kf``)
    keyframes/<agent>.txt      the fused keyframe poses, TUM
    map.ply                    keyframe points of the reference component; per-vertex ``agent``
                               is the agent's index in the report's ``agents``
    map_component<k>.ply       the points of each further component (own frame), if any
    transforms.json            per-agent Sim(3) into the global frame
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
from gtsam_mamd.submap.format import KEYFRAMES_TUM, MANIFEST, MAP_PLY, TRAJECTORY_TUM, Manifest
from gtsam_mamd.submap.reader import read_manifest
from gtsam_mamd.submap.store import Store

REPORT = "report.json"
TRANSFORMS = "transforms.json"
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
        layout: ``"submap"`` or ``"fused"``.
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
