"""The entity tree of a gtsam-mamd recording, and how each entity is drawn (imports ``rerun``).

Every world-space entity is in metres of the map (the agent's first camera for an agent's own
tree; the reference agent's frame for the server), OpenCV camera axes (x right, y down, z forward)::

    /agents/<name>                         Transform3D: the agent's frame in the fused frame (set by the server)
    /agents/<name>/camera                  Transform3D (current frame pose) + Pinhole + EncodedImage (JPEG)
    /agents/<name>/trajectory              LineStrips3D: every posed frame's centre so far
    /agents/<name>/keyframes/<id>          Transform3D: keyframe pose (Sim(3)), re-logged when it changes
    /agents/<name>/keyframes/<id>/points   Points3D: confident canonical points (keyframe camera), image colours
    /agents/<name>/edges/sequential|loop   LineStrips3D: keyframe graph edges between keyframe centres
    /server/trajectories/<name>            LineStrips3D: fused trajectory (every frame)
    /server/keyframes/<name>               Points3D: fused keyframe centres
    /server/fused_map                      Points3D: map.ply, coloured by agent
    /server/inter_agent_edges/<status>     LineStrips3D: accepted | rejected_outlier | rejected_alignment | unverified
    /server/intra_agent_edges/<status>     LineStrips3D: the server's own-agent loops, same statuses
    /gt/<name>/trajectory                  LineStrips3D: ground truth, Sim(3)-aligned to the estimate
    /plots/fps/<name>                      Scalars: frames per second (last 10 frames)
    /plots/match_frac/<name>               Scalars: match fraction of each new keyframe edge
    /plots/graph_cost                      Scalars: global graph cost after each fusion round

Timelines: ``frame`` (frame index), ``agent_clock`` (the frame's timestamp, seconds) and
``server_round`` (fusion round); the server's entities are also stamped with the latest frame
and timestamp that the fused agents reached, so that every timeline shows them.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from gtsam_mamd.data.camera import Camera
from gtsam_mamd.palette import agent_colour

APPLICATION_ID = "gtsam-mamd"
TIMELINES = ("frame", "agent_clock", "server_round")

#: Colours of the server's loop edges by status (RGB).
EDGE_STATUS_COLOURS = {"accepted": (40, 200, 60), "rejected_outlier": (255, 30, 30),
                       "rejected_alignment": (255, 150, 0), "unverified": (120, 120, 120)}
#: report.json status -> entity name.
REPORT_STATUS = {"accepted": "accepted", "rejected_robust": "rejected_outlier",
                 "rejected_alignment": "rejected_alignment", "unverified": "unverified"}
#: Plots (under ``/plots``) and their titles.
PLOTS = {"fps": "frames/s", "match_frac": "match fraction", "graph_cost": "graph cost"}
#: Colours of an agent's own graph edges by kind (RGB).
EDGE_KIND_COLOURS = {"sequential": (170, 170, 170), "loop": (255, 220, 0)}


def part(name: str) -> str:
    """An agent name as one entity-path part."""
    return rr.escape_entity_path_part(str(name))


def gt_colour(index: int) -> np.ndarray:
    """The agent's colour, halfway to white, for its ground truth."""
    return ((agent_colour(index).astype(np.int32) + 255) // 2).astype(np.uint8)


def eye(points: np.ndarray) -> rrb.EyeControls3D:
    """A 3D view's eye looking at (N, 3) world points from above and behind (world y is down)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centre = points.mean(0)
    extent = max(float(np.linalg.norm(points.max(0) - points.min(0))), 1e-3)
    return rrb.EyeControls3D(position=centre + 1.1 * extent * np.array([0.25, -0.75, -0.6]), look_target=centre,
                             eye_up=[0.0, -1.0, 0.0])


def blueprint(agents: Sequence[str] = (), focus: Optional[np.ndarray] = None) -> rrb.Blueprint:
    """The default layout: the 3D map (looking at ``focus`` points when given, else rerun's automatic
    eye), the plots, and one tab per agent camera."""
    side = [rrb.Tabs(*[rrb.TimeSeriesView(origin=f"/plots/{p}", name=name) for p, name in PLOTS.items()])]
    if agents:
        side.append(rrb.Tabs(*[rrb.Spatial2DView(origin=f"/agents/{part(n)}/camera", name=str(n)) for n in agents]))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(origin="/", name="map", background=[20, 20, 24],
                                         eye_controls=None if focus is None or not len(focus) else eye(focus)),
                       rrb.Vertical(*side), column_shares=[3, 1]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="frame"))


def new_stream(recording_id: str) -> rr.RecordingStream:
    """A recording stream of this application (not the global one)."""
    return rr.RecordingStream(APPLICATION_ID, recording_id=recording_id or None)


def log_world(rec: rr.RecordingStream) -> None:
    rec.log("/", rr.ViewCoordinates.RDF, static=True)


def set_time(rec: rr.RecordingStream, frame: Optional[int] = None, clock: Optional[float] = None,
             server_round: Optional[int] = None) -> None:
    """Set the timelines given (the others keep their last value on this stream)."""
    if frame is not None:
        rec.set_time("frame", sequence=int(frame))
    if clock is not None:
        rec.set_time("agent_clock", duration=float(clock))
    if server_round is not None:
        rec.set_time("server_round", sequence=int(server_round))


def transform(T: np.ndarray) -> rr.Transform3D:
    """A (4, 4) Sim(3) ``p' = s R p + t`` as a Transform3D (``mat3x3 = s R``)."""
    T = np.asarray(T, dtype=np.float64)
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])


def log_pinhole(rec: rr.RecordingStream, name: str, camera: Camera, plane: float) -> None:
    rec.log(f"agents/{part(name)}/camera",
            rr.Pinhole(image_from_camera=camera.K, resolution=[camera.width, camera.height],
                       camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=plane), static=True)


def log_camera(rec: rr.RecordingStream, name: str, T_wc: np.ndarray, jpeg: Optional[bytes] = None) -> None:
    path = f"agents/{part(name)}/camera"
    rec.log(path, transform(T_wc))
    if jpeg is not None:
        rec.log(path, rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))


def jpeg(rgb: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 RGB image."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes()


def keyframe_points(X: np.ndarray, C: np.ndarray, rgb: np.ndarray, stride: int,
                    min_conf: float) -> tuple[np.ndarray, np.ndarray]:
    """Confident points of a keyframe every ``stride`` pixels: (N, 3) float32 camera points, (N, 3) colours.

    Args:
        X: (H, W, 3) canonical points in the keyframe camera; C: (H, W) mean confidence;
            rgb: (H, W, 3) uint8.
    """
    s = max(1, int(stride))
    X = np.asarray(X[::s, ::s], dtype=np.float32).reshape(-1, 3)
    C = np.asarray(C[::s, ::s], dtype=np.float32).reshape(-1)
    keep = (C > min_conf) & np.isfinite(X).all(1)
    return X[keep], np.asarray(rgb[::s, ::s]).reshape(-1, 3)[keep]


def log_keyframe(rec: rr.RecordingStream, name: str, kf_id: int, T_wc: Optional[np.ndarray] = None,
                 points: Optional[tuple[np.ndarray, np.ndarray]] = None, radius: float = -1.5) -> None:
    """A keyframe's pose and/or points (negative radii are in screen pixels)."""
    path = f"agents/{part(name)}/keyframes/{int(kf_id)}"
    if T_wc is not None:
        rec.log(path, transform(T_wc))
    if points is not None:
        rec.log(f"{path}/points", rr.Points3D(points[0], colors=points[1], radii=radius))


def log_trajectory(rec: rr.RecordingStream, path: str, positions: np.ndarray, colour, radius: float = -2.0) -> None:
    """One line strip through (N, 3) positions."""
    rec.log(path, rr.LineStrips3D([np.asarray(positions, dtype=np.float32).reshape(-1, 3)], colors=[colour],
                                  radii=radius))


def log_segments(rec: rr.RecordingStream, path: str, a: np.ndarray, b: np.ndarray, colour,
                 radius: float = -1.5) -> None:
    """Line segments a[k] -> b[k] ((N, 3) each), one colour."""
    strips = np.stack([np.asarray(a, np.float32).reshape(-1, 3), np.asarray(b, np.float32).reshape(-1, 3)], axis=1)
    rec.log(path, rr.LineStrips3D(strips, colors=np.tile(np.asarray(colour, np.uint8), (len(strips), 1)),
                                  radii=radius))


def log_agent_edges(rec: rr.RecordingStream, name: str, edges: Sequence[dict], centres: dict[int, np.ndarray]) -> None:
    """An agent's graph edges (``{"i", "j", "kind"}``) between keyframe centres, one entity per kind."""
    for kind, colour in EDGE_KIND_COLOURS.items():
        pairs = [(centres[e["i"]], centres[e["j"]]) for e in edges
                 if e["kind"] == kind and e["i"] in centres and e["j"] in centres]
        a = np.array([p[0] for p in pairs]).reshape(-1, 3)
        b = np.array([p[1] for p in pairs]).reshape(-1, 3)
        log_segments(rec, f"agents/{part(name)}/edges/{kind}", a, b, colour)


def log_scalar(rec: rr.RecordingStream, path: str, value: float) -> None:
    rec.log(path, rr.Scalars(float(value)))
