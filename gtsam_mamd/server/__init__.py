"""The server: fuse the agents' submaps into one globally consistent map (``gtsam-mamd fuse``).

- :mod:`.buffer`: read and validate submaps into one global keyframe buffer;
- :mod:`.loops`: candidate edges (predecessor, agents' own, intra/inter-agent retrieval),
  verification by the prior, and the pair cache;
- :mod:`.align`: per-agent Sim(3) into the global frame (RANSAC Umeyama, spanning tree);
- :mod:`.robust`: graduated down-weighting and rejection of false loops around the global solve;
- :mod:`.fuse`: the orchestration and the outputs;
- :mod:`.map_state`, :mod:`.join`: a fused folder as a map, and new sessions joining it (``fuse --map``);
- :mod:`.format`: the fused folder's files, and :func:`~gtsam_mamd.server.format.open_run` to read a run.
"""

from gtsam_mamd.server.fuse import FuseResult, fuse
from gtsam_mamd.server.loops import PairCache

__all__ = ["FuseResult", "PairCache", "fuse"]
