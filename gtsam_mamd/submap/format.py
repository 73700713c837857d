"""The submap format (version 1): what an agent publishes and the server reads.

A submap is a directory (local or any fsspec URL, e.g. ``s3://bucket/run/agent1``)::

    manifest.json            written last (:class:`Manifest`): how the submap was made, the payload
                             folder and every file's checksum
    keyframes.txt            keyframe poses, TUM (timestamps in seconds; Sim(3) scale kept in t)
    trajectory.txt           every tracked frame's pose, TUM
    map.ply                  keyframe points with mean confidence > 1.5, coloured
    data-<id>/keyframes.npz  kf_id, frame_index, timestamp (K,), T_wc (K, 4, 4) float64,
                             X (K, H, W, 3) float16 canonical points (camera frame), C (K, H, W) float16
                             mean confidence, N (K,) fused observations, rgb (K, H, W, 3) uint8
    data-<id>/encodings.npz  the prior's per-keyframe arrays ``enc_<name>`` (K, ...) (or, when their
                             shapes differ, concatenated along the first axis with
                             ``encoff_<name>`` (K + 1,) row offsets), and the
                             retrieval descriptors ``retrieval`` (sum T_k, d) float16 with
                             ``retrieval_offsets`` (K + 1,); or, when they are rows of an
                             encoding array (MASt3R's tokens), ``retrieval_source`` (its name)
                             and ``retrieval_rows`` (sum T_k,) int32 instead of ``retrieval``
    data-<id>/frames.npz     frame_index, timestamp, kf (F,), T_kf (F, 4, 4), status (F,) codes
    data-<id>/retrieval/     the agent's retrieval index (``retrieval.KeyframeIndex.save``)

A localisation run (``agent --localize-only``, :attr:`Manifest.localization`) has the same
manifest, with ``map.localize_only`` set and no payload, beside ``trajectory.txt`` (the placed
frames, in the map's frame) and ``frames.npz`` (every frame's ``frame_index``, ``timestamp`` and
``status``); it holds no keyframes and is never fused.

Publishing is atomic: the payload goes to a fresh ``data-<id>/`` folder, then the manifest is
written in one step (temporary file + rename locally; a single PUT on object stores) and the
previous payload is deleted. A reader therefore sees either the old or the new submap, never a
mixture, and a killed agent leaves no manifest, hence no submap that looks complete.

The manifest is typed (:class:`Manifest`). Adding a field does not change the format version:
a field missing from an older manifest takes its default (``fix_scale`` is then derived from the
recorded config and prior, ``retrieval_method`` is the current method), and fields this reader does
not know are ignored. A change that old readers would misread bumps :data:`FORMAT_VERSION`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Optional, Union, get_args, get_origin, get_type_hints

import numpy as np
import torch

from gtsam_mamd.config import RETRIEVAL_METHOD, Config
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.errors import MamdError, SubmapError
from gtsam_mamd.frontend.geometry import constrain_to_rays
from gtsam_mamd.kinds import STATUS_CODES, STATUS_NAMES

FORMAT_NAME = "gtsam-mamd-submap"
FORMAT_VERSION = 1
#: Manifest versions this reader reads.
SUPPORTED_VERSIONS = (1,)
MANIFEST = "manifest.json"
#: The files beside the manifest: keyframe and frame poses (TUM) and the point cloud.
KEYFRAMES_TUM = "keyframes.txt"
TRAJECTORY_TUM = "trajectory.txt"
MAP_PLY = "map.ply"
#: A localisation run's (``agent --localize-only``) per-frame ``frame_index``, ``timestamp`` and ``status``.
LOCALIZATION_FRAMES = "frames.npz"

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "SUPPORTED_VERSIONS", "MANIFEST", "KEYFRAMES_TUM", "TRAJECTORY_TUM",
           "LOCALIZATION_FRAMES",
           "MAP_PLY", "STATUS_CODES", "STATUS_NAMES", "PLY_CONF_THRESHOLD", "AgentInfo", "SequenceInfo", "PriorInfo",
           "RunCounts", "MapOrigin", "FileEntry", "Manifest", "SubmapData", "sha256"]

#: Confidence threshold of the exported point cloud (MASt3R-SLAM's viewer default).
PLY_CONF_THRESHOLD = 1.5


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass
class AgentInfo:
    """The agent: its id in retrieval and its (unique) name, by default its sequence's."""

    id: int = 0
    name: str = "agent"


@dataclass
class SequenceInfo:
    """The sequence the agent ran on, enough to re-open it (``registered``: ``name`` is a
    configs/sequences.yaml entry, else ``path`` is opened with ``format``)."""

    name: str = ""
    format: Optional[str] = None
    path: Optional[str] = None
    registered: bool = False
    frames: int = 0


@dataclass
class PriorInfo:
    """The prior that made the submap: its name and capabilities (its parameters are in ``config.prior``)."""

    name: str = ""
    simulated: bool = False
    metric: bool = False
    descriptors: bool = False
    needs_pose_guess: bool = False


@dataclass
class RunCounts:
    """What the agent did."""

    frames: int = 0
    tracked: int = 0
    lost: int = 0
    keyframes: int = 0
    edges: int = 0
    loop_candidates: int = 0
    loop_edges: int = 0
    relocalisations: int = 0
    graph_solves: int = 0
    #: frames placed in a map by its keyframes (``agent --map``), the first one and after each loss
    placements: int = 0
    #: loop edges from the map's keyframes to the agent's own, mapping in a map (not published: the server finds its own)
    map_edges: int = 0


@dataclass
class MapOrigin:
    """The fused map an agent started in (``agent --map``): the agent's frame is the map's fused frame.

    Attributes:
        url: the map folder (absolute path or fsspec URL).
        report_sha256: sha256 of the map's ``report.json`` (the map's identity: a join of this very
            map places the agent at the identity, without an alignment search).
        localize_only: the run only localised in the map (``--localize-only``): it holds no
            keyframes, only the frames' poses in the map's frame.
    """

    url: str = ""
    report_sha256: str = ""
    localize_only: bool = False


@dataclass
class FileEntry:
    """A published file's checksum and size."""

    sha256: str
    bytes: int


@dataclass
class Manifest:
    """``manifest.json``: everything the server and the evaluation need to know about a submap.

    Attributes:
        use_calib, fix_scale: the residual model of the run (pixel + log-depth; SE(3) poses), resolved.
        retrieval_method: the keyframe retrieval the descriptors and the index were made for.
        camera: the network-resolution camera of the keyframes; ``camera_original`` the sequence's.
        config: the resolved run configuration (its ``prior.name`` is the prior that ran).
        complete: the agent finished (False: a partial submap published on the way).
        timings: seconds per stage; ``wall_seconds`` in all, ``fps`` frames per second.
        payload: the ``data-<id>`` folder; ``files``: every published file by relative path.
        map: the fused map the agent started in, or None (its own frame, that of its first camera).
    """

    agent: AgentInfo = field(default_factory=AgentInfo)
    sequence: Optional[SequenceInfo] = None
    prior: PriorInfo = field(default_factory=PriorInfo)
    use_calib: bool = False
    fix_scale: bool = False
    retrieval_method: str = RETRIEVAL_METHOD
    init_from_gt: bool = False
    camera: Optional[Camera] = None
    camera_original: Optional[Camera] = None
    config: Config = field(default_factory=Config)
    software: dict[str, str] = field(default_factory=dict)
    complete: bool = True
    counts: RunCounts = field(default_factory=RunCounts)
    timings: dict[str, float] = field(default_factory=dict)
    wall_seconds: float = 0.0
    fps: Optional[float] = None
    fps_excluding_network: Optional[float] = None
    messages: list[str] = field(default_factory=list)
    format: str = FORMAT_NAME
    version: int = FORMAT_VERSION
    payload: Optional[str] = None
    files: dict[str, FileEntry] = field(default_factory=dict)
    map: Optional[MapOrigin] = None

    @property
    def localization(self) -> bool:
        """A localisation run (``agent --localize-only``): frame poses in a map, no keyframes."""
        return self.map is not None and self.map.localize_only

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> bytes:
        return json.dumps(self.to_dict(), indent=2, default=_json_default).encode()

    @classmethod
    def from_dict(cls, doc: Any, where: str = MANIFEST) -> "Manifest":
        """The manifest of a parsed ``manifest.json``, checked for format and version.

        Raises:
            SubmapError: another format, an unsupported version, or a field of the wrong type,
                named with ``where``.
        """
        if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
            raise SubmapError(f"{where}: not a {FORMAT_NAME} manifest")
        if doc.get("version") not in SUPPORTED_VERSIONS:
            raise SubmapError(f"{where}: submap format version {doc.get('version')!r}; this reader supports "
                              f"version {', '.join(map(str, SUPPORTED_VERSIONS))}")
        try:
            m = _build(cls, doc, where)
        except MamdError as exc:
            raise SubmapError(str(exc)) from None
        except (TypeError, ValueError, KeyError) as exc:
            raise SubmapError(f"{where}: malformed manifest ({exc})") from None
        if "fix_scale" not in doc:  # older manifests: as the agent resolved it
            m.fix_scale = m.prior.metric if m.config.fix_scale is None else bool(m.config.fix_scale)
        return m

    @classmethod
    def from_json(cls, text: Union[str, bytes], where: str = MANIFEST) -> "Manifest":
        """Parse ``manifest.json`` (see :meth:`from_dict`)."""
        try:
            doc = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SubmapError(f"{where}: not valid JSON ({exc})") from None
        return cls.from_dict(doc, where)


def _build(cls: type, doc: Any, where: str) -> Any:
    """An instance of the manifest dataclass ``cls`` from its JSON mapping (unknown keys ignored)."""
    if not isinstance(doc, dict):
        raise SubmapError(f"{where}: expected an object, got {doc!r}")
    hints = get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in doc:
            continue
        value, typ = doc[f.name], hints[f.name]
        if get_origin(typ) is Union:
            typ = next(a for a in get_args(typ) if a is not type(None))
        if value is None:
            kwargs[f.name] = None
        elif typ is Camera:
            kwargs[f.name] = Camera.from_dict(value)
        elif typ is Config:
            kwargs[f.name] = Config.from_dict(value, where=f"{where}: config", recorded=True)
        elif dataclasses.is_dataclass(typ):
            kwargs[f.name] = _build(typ, value, f"{where}: {f.name}")
        elif get_origin(typ) is dict and get_args(typ)[1] is FileEntry:
            kwargs[f.name] = {str(rel): _build(FileEntry, e, f"{where}: {rel}") for rel, e in value.items()}
        else:
            kwargs[f.name] = value
    return cls(**kwargs)


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


@dataclass
class SubmapData:
    """The content of a submap, as plain arrays (no agent classes).

    Keyframe arrays are stacked over K keyframes of one image size (H, W) at the network
    resolution; frame arrays over F frames.
    """

    manifest: Manifest
    kf_id: np.ndarray
    frame_index: np.ndarray
    timestamp: np.ndarray
    T_wc: np.ndarray
    X: np.ndarray
    C: np.ndarray
    N: np.ndarray
    rgb: np.ndarray
    #: name -> per-keyframe arrays, indexable by keyframe row: a (K, ...) array, or a list of K
    #: arrays when their shapes differ (e.g. a variable number of keypoints).
    encodings: dict[str, Union[np.ndarray, list[np.ndarray]]]
    retrieval: list[np.ndarray]
    frames: dict[str, np.ndarray]
    edges: list[dict] = field(default_factory=list)
    retrieval_index: Optional[object] = None
    retrieval_rows: Optional[tuple[str, list[np.ndarray]]] = None

    @property
    def num_keyframes(self) -> int:
        return int(len(self.kf_id))

    @property
    def calibrated(self) -> bool:
        """The run was calibrated (the manifest's ``use_calib``)."""
        return bool(self.manifest.use_calib)

    def points(self, r: int) -> np.ndarray:
        """Keyframe row ``r``'s canonical points (H, W, 3) float64 in its camera.

        Calibrated runs give the points on their pixels' rays (z kept; the points the keyframe graph
        optimised), as MASt3R-SLAM's ``save_reconstruction`` exports them (``mast3r_slam/evaluate.py``).
        """
        X = self.X[r].astype(np.float64)
        if not self.calibrated:
            return X
        K = self.manifest.camera.K
        return constrain_to_rays(torch.from_numpy(X), torch.as_tensor(K, dtype=torch.float64)).numpy()

    def keyframe_arrays(self) -> dict[str, np.ndarray]:
        return {"kf_id": self.kf_id, "frame_index": self.frame_index, "timestamp": self.timestamp,
                "T_wc": self.T_wc, "X": self.X, "C": self.C, "N": self.N, "rgb": self.rgb}

    def frame_poses(self, T_wc: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
        """Timestamps (F',) and poses (F', 4, 4) of every frame with a pose: ``T_wk T_kf``.

        Args:
            T_wc: (K, 4, 4) keyframe poses to compose with, in keyframe order (default: the
                submap's own; the server passes its fused ones).
        """
        T_wc = self.T_wc if T_wc is None else T_wc
        kf = self.frames["kf"]
        keep = kf >= 0
        row = {int(k): r for r, k in enumerate(self.kf_id)}
        poses = np.array([T_wc[row[int(k)]] @ T for k, T in zip(kf[keep], self.frames["T_kf"][keep])])
        return self.frames["timestamp"][keep], poses.reshape(-1, 4, 4)
