"""Read a fused map for an agent that starts in it (``agent --map``): :func:`load_base_map`."""

from __future__ import annotations

from gtsam_mamd.agent.base_map import BaseMap
from gtsam_mamd.config import Config
from gtsam_mamd.errors import MapError
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.prior.retrieval_method import choose
from gtsam_mamd.server.buffer import load_buffer
from gtsam_mamd.server.map_state import absolute_url, check_made_with, open_map


def load_base_map(url: str, prior: PointmapPrior, cfg: Config) -> BaseMap:
    """The keyframes of the map's first component at their fused poses, with the map's covisibility.

    The map is verified as a join verifies it (:func:`~gtsam_mamd.server.map_state.open_map`) and
    must have been made like the agent's run (prior, calibration, scale, retrieval method; the image
    size is checked against the first frame). Every keyframe's payload is decoded into memory.

    Raises:
        MapError: the map or one of its submaps is missing, changed or malformed, or made otherwise
            (the message names the file or the field).
    """
    state, _, digest = open_map(url)
    model = ResidualModel.resolve(cfg, prior)
    method = choose(prior, cfg.retrieval.method, cfg.retrieval.min_thresh, encodes=False).method
    check_made_with(state, url, {"prior": prior.name, "use_calib": model.calibrated, "fix_scale": model.fix_scale,
                                 "retrieval_method": method}, "the agent")
    first = set(state.components[0]) if state.components else {s.agent for s in state.submaps}
    submaps = [s for s in state.submaps if s.agent in first]
    buf = load_buffer([s.url for s in submaps], prior, model, method)
    for skipped in buf.skipped:
        raise MapError(f"map {url}: its submap cannot be read: {skipped.reason}")
    for agent, s in zip(buf.agents, submaps):
        if agent.name != s.agent:
            raise MapError(f"map {url}: submap {s.url} loads as agent {agent.name!r}, the map names it {s.agent!r}")
    keyframes: list[Keyframe] = []
    keys: list[tuple[str, int]] = []
    for g in sorted(buf.keyframes):
        key = buf.key_of[g]
        if key not in state.poses:
            raise MapError(f"map {url}: its map.json has no pose for keyframe {key}")
        kf = buf.keyframes[g]
        keyframes.append(Keyframe(len(keyframes), kf.frame, state.poses[key].copy(), kf.pointmap))
        keys.append(key)
    index_of = {key: m for m, key in enumerate(keys)}
    neighbours: dict[int, set[int]] = {}
    for e in state.edges:
        i, j = index_of.get(tuple(e.i)), index_of.get(tuple(e.j))
        if i is not None and j is not None:
            neighbours.setdefault(i, set()).add(j)
            neighbours.setdefault(j, set()).add(i)
    W, H = state.made_with["image_size"]
    return BaseMap(absolute_url(url), digest, (int(W), int(H)), keyframes, keys, neighbours)
