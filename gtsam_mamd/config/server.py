"""The ``server`` section: the global fusion of submaps (``gtsam-mamd fuse``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from gtsam_mamd.errors import ConfigError


@dataclass
class ServerConfig:
    """The server's global fusion of submaps (``gtsam-mamd fuse``, gtsam_mamd/server)."""

    #: Retrieval hits per keyframe among the keyframes of its own agent (intra-agent loops).
    k_intra: int = 3
    #: Retrieval hits per keyframe among the keyframes of the other agents (inter-agent loops).
    k_inter: int = 3
    #: Retrieval score threshold, on the [0, 1] scale of retrieval/scoring.py; None: the prior's own
    #: (``PointmapPrior.retrieval_min_score``), as the agents use.
    min_score: Optional[float] = None
    #: Intra-agent queries skip keyframes within this many ids of the query (its neighbours).
    intra_exclude: int = 2
    #: A candidate edge is verified when both directions match at least this fraction of pixels.
    min_match_frac: float = 0.1
    #: Also re-match the agents' own edges (edges.json) as candidates.
    use_agent_edges: bool = True
    #: Pairs decoded and matched per prior call.
    batch: int = 8
    #: Processes that decode and match the candidates in parallel (1: serially, 0: one per core);
    #: each gets cores / edge_workers torch threads.
    edge_workers: int = 1
    #: Ray cluster address for the edge tasks instead of local processes (``auto``, ``local``), or null.
    edge_ray: Optional[str] = None
    #: Matched points sampled per inter-agent edge for the Sim(3) alignment.
    align_points: int = 300
    #: RANSAC inlier distance, as a fraction of the median depth of the matched points.
    align_inlier_rel: float = 0.05
    #: RANSAC minimal samples per agent pair.
    align_iterations: int = 300
    #: An inter-agent edge is rejected when fewer of its points fit its agent pair's consensus.
    align_min_inliers: float = 0.3
    #: Alignment hypotheses per agent pair, chosen jointly by the edges they explain (server/consistency.py,
    #: against consistent groups of false loops); 1: one RANSAC consensus per pair (server/align.py).
    align_hypotheses: int = 3
    #: Rounds of graduated down-weighting after the global solve.
    robust_iters: int = 4
    #: Loop/inter edges with a smaller consistency after a solve are outliers, whatever the others do.
    min_inlier_frac: float = 0.3
    #: Edges more than this many robust standard deviations (MAD) below the median consistency are outliers.
    mad_k: float = 3.0
    #: Levenberg-Marquardt iterations of each global solve.
    max_iters: int = 20
    #: Confidence threshold of the points in map.ply.
    map_conf: float = 1.5
    #: Pixel stride of the points in map.ply (1: every pixel).
    map_stride: int = 1
    #: Colour map.ply by agent instead of the images' colours.
    color_by_agent: bool = False
    #: Submaps are untrusted: one with more keyframes than this is refused.
    max_submap_keyframes: int = 100_000
    #: Submaps are untrusted: a payload file (or an npz member, uncompressed) larger than this is refused.
    max_payload_bytes: int = 2 ** 31
    #: Megabytes (10^6 bytes) of decoded keyframe payloads (pointmaps, confidences, images, encodings)
    #: the server keeps in memory; the rest stay in the submap store and are read again when needed
    #: (server/payload_cache.py). None or 0: unbounded (each keyframe is decoded once per fusion).
    memory_budget: Optional[float] = None

    def __post_init__(self) -> None:
        if self.memory_budget is not None and not self.memory_budget >= 0:
            raise ConfigError(f"server.memory_budget: expected megabytes >= 0 (or null), got {self.memory_budget!r}")
