"""The ``local_opt`` section: the agent's keyframe graph and its windowed solve."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

#: How loop neighbours outside the window enter a windowed solve (``local_opt.window_loops``).
WindowLoops = Literal["free", "fixed"]


@dataclass
class LocalOptConfig:
    """The agent's keyframe graph (MASt3R-SLAM's ``local_opt`` section; docs/fidelity.md)."""

    pin: int = 1
    C_conf: float = 0.0
    Q_conf: float = 1.5
    min_match_frac: float = 0.1
    max_iters: int = 10
    sigma_ray: float = 0.003
    sigma_dist: float = 10.0
    sigma_pixel: float = 1.0
    sigma_depth: float = 10.0
    huber: float = 1.345
    #: ``lm`` (Levenberg-Marquardt, GTSAM's rules) or ``gn`` (undamped Gauss-Newton, MASt3R-SLAM).
    solver: str = "lm"
    #: A solve stops once a step's norm (all free poses' tangents stacked) is below this.
    delta_norm: float = 1e-8
    pixel_border: float = -10.0
    depth_eps: float = 1e-6
    #: Pixel stride of the matches that enter the graph (1 = every pixel, as MASt3R-SLAM).
    pixel_stride: int = 1
    #: Windowed solve: after a new keyframe only the last ``window`` keyframes and their loop
    #: neighbours are free, the keyframes they connect to are fixed, the rest left out (0: always
    #: the whole graph). Default from ``bench/agent.py --long`` (1200 frames, W 6/12 x M 0/25): W = 6
    #: halves the graph time of W = 12 with the same ATE; the solve time per keyframe levels off
    #: at 1.0 s against 3.5 s and rising for the whole graph at 137 keyframes.
    window: int = 6
    #: With a window, the whole graph is solved every ``full_every`` keyframes and at the end (0: only
    #: at the end). 25: the ATE while running is 1.01x the whole-graph one (1.08x with 0), at the
    #: price of memory that grows with the periodic solves (0 keeps it flattest).
    full_every: int = 25
    #: Loop neighbours of the window outside it: ``free`` (with all their edges, the keyframes those
    #: reach fixed; the problem grows with the loops an old keyframe collects) or ``fixed`` (held where
    #: they are, with only their edges into the window: the problem is bounded by the window). ``free``
    #: stays the default with ``tracking.keyframe_rule: new``; ``fixed`` was measured only with ``reuse``.
    window_loops: WindowLoops = "free"
    #: Most loop edges a keyframe keeps, the strongest by match fraction (0: all, the default, as MASt3R-SLAM).
    max_loop_edges: int = 0
