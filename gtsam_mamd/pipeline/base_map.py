"""Read a fused map for an agent that starts in it (``agent --map``): :func:`load_base_map`."""

from __future__ import annotations

import numpy as np

from gtsam_mamd.agent.base_map import BaseMap
from gtsam_mamd.config import Config
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.prior.retrieval_method import choose
from gtsam_mamd.server.buffer import load_buffer
from gtsam_mamd.server.map_state import absolute_url, check_loaded, check_made_with, open_map
from gtsam_mamd.server.payload_cache import KeyframeMap, PayloadCache, budget_bytes


class MapKeyframe(Keyframe):
    """A map keyframe at its fused pose whose payload stays in its submap until used.

    ``frame`` and ``pointmap`` are decoded on access through the map's :class:`KeyframeMap` (its
    cache bounds the decoded keyframes' memory); ``id`` and ``T_wc`` (camera-to-world, the map's
    frame) are its own. Every decode of a keyframe gives the same values.
    """

    def __init__(self, id: int, T_wc: np.ndarray, payloads: KeyframeMap, gid: int):
        self.id = id
        self.T_wc = T_wc
        #: the map's keyframes in their submaps, decoded through ``payloads.cache``; this one is ``gid``
        self.payloads = payloads
        self.gid = gid

    @property
    def frame(self) -> Frame:
        return self.payloads[self.gid].frame

    @property
    def pointmap(self) -> CanonicalPointmap:
        return self.payloads[self.gid].pointmap


def load_base_map(url: str, prior: PointmapPrior, cfg: Config) -> BaseMap:
    """The keyframes of the map's first component at their fused poses, with the map's covisibility.

    The map is verified as a join verifies it (:func:`~gtsam_mamd.server.map_state.open_map`) and
    must have been made like the agent's run (prior, calibration, scale, retrieval method; the image
    size is checked against the first frame). The keyframes' payloads stay in the map's submaps and
    are decoded when the agent uses them, at most ``server.memory_budget`` MB of them at a time.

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
    buf = load_buffer([s.url for s in submaps], prior, model, method,
                      cache=PayloadCache(budget_bytes(cfg.server.memory_budget)))
    check_loaded(url, state, submaps, buf)
    keyframes: list[Keyframe] = []
    keys: list[tuple[str, int]] = []
    for g in sorted(buf.keyframes):
        key = buf.key_of[g]
        keyframes.append(MapKeyframe(len(keyframes), state.poses[key].copy(), buf.keyframes, g))
        keys.append(key)
    index_of = {key: m for m, key in enumerate(keys)}
    neighbours: dict[int, set[int]] = {}
    for e in state.edges:
        i, j = index_of.get(tuple(e.i)), index_of.get(tuple(e.j))
        if i is not None and j is not None:
            neighbours.setdefault(i, set()).add(j)
            neighbours.setdefault(j, set()).add(i)
    W, H = state.made_with["image_size"]
    return BaseMap(absolute_url(url), digest, (int(W), int(H)), keyframes, keys,
                   [buf.retrieval(g) for g in sorted(buf.keyframes)], neighbours)
