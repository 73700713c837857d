"""The agents' colours, shared by the server's ``map.ply`` (``server.color_by_agent``) and the viewer."""

from __future__ import annotations

import numpy as np

#: (8, 3) uint8 RGB colours of agents 0, 1, ... (cycled).
AGENT_COLOURS = np.array([[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180],
                          [70, 240, 240], [240, 50, 230], [210, 245, 60]], dtype=np.uint8)


def agent_colour(index: int) -> np.ndarray:
    """(3,) uint8 RGB colour of agent ``index`` (0-based)."""
    return AGENT_COLOURS[int(index) % len(AGENT_COLOURS)]
