"""A fused map an agent starts in (``agent --map``): its keyframes at their fused poses, held fixed.

The map reader (:func:`gtsam_mamd.pipeline.base_map.load_base_map`) fills it; the agent
(:class:`~gtsam_mamd.agent.slam.AgentSLAM`) places its first frames by these keyframes and, with
``--localize-only``, tracks against them without adding any of its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.submap.format import MapOrigin


@dataclass
class BaseMap:
    """The keyframes of a fused map in its fused frame.

    Attributes:
        url: the map folder (absolute path or fsspec URL).
        report_sha256: sha256 of the map's ``report.json`` (the map's identity).
        image_size: (W, H) of the map's keyframes at the network resolution.
        keyframes: the keyframes of the map's first component, ids 0..M-1, ``T_wc`` camera-to-world
            Sim(3) in the map's fused frame (metres with a metric prior); never moved or fused into.
            Their ``frame`` and ``pointmap`` may be decoded from the map's submaps on access, through
            a bounded cache (the loader's ``memory_budget``).
        keys: (agent name, keyframe id) in the map of each keyframe, by id.
        retrieval: (T, d) retrieval descriptors of each keyframe, by id (in memory).
        neighbours: keyframe id -> the ids it shares an accepted edge with in the map (covisibility).
    """

    url: str
    report_sha256: str
    image_size: tuple[int, int]
    keyframes: list[Keyframe]
    keys: list[tuple[str, int]]
    retrieval: list[np.ndarray]
    neighbours: dict[int, set[int]] = field(default_factory=dict)

    def origin(self, localize_only: bool) -> MapOrigin:
        """What an agent's manifest records of this map."""
        return MapOrigin(self.url, self.report_sha256, bool(localize_only))
