"""The agent frontend's sections: ``matching``, ``tracking`` (with fusion and keyframe selection) and ``reloc``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

#: How a keyframe's canonical pointmap fuses new observations (``tracking.filtering_mode``, MASt3R-SLAM's
#: ``Frame.update_pointmap``).
FilteringMode = Literal["weighted_pointmap", "weighted_spherical", "best_score", "first", "recent", "indep_conf"]
#: What the tracker does when its keyframe's overlap falls (``tracking.keyframe_rule``): ``new`` always
#: makes a new keyframe (MASt3R-SLAM); ``reuse`` first tries nearby existing keyframes (docs/fidelity.md).
KeyframeRule = Literal["new", "reuse"]


@dataclass
class MatchingConfig:
    """Iterative projective matching (MASt3R-SLAM's ``matching`` section)."""

    max_iter: int = 10
    lambda_init: float = 1e-8
    convergence_thresh: float = 1e-6
    dist_thresh: float = 0.1
    radius: int = 3
    dilation_max: int = 5


@dataclass
class TrackingConfig:
    """Frame-to-keyframe tracking, fusion and keyframe selection (MASt3R-SLAM's ``tracking`` section)."""

    min_match_frac: float = 0.05
    max_iters: int = 50
    C_conf: float = 0.0
    Q_conf: float = 1.5
    rel_error: float = 1e-3
    delta_norm: float = 1e-3
    #: Cost of the relative-cost stop: ``irls`` (1/2 sum w r^2, MASt3R-SLAM) or ``robust`` (sum rho(r)).
    stop_cost: str = "irls"
    huber: float = 1.345
    match_frac_thresh: float = 0.333
    sigma_ray: float = 0.003
    sigma_dist: float = 10.0
    sigma_pixel: float = 1.0
    sigma_depth: float = 10.0
    pixel_border: float = -10.0
    depth_eps: float = 1e-6
    filtering_mode: FilteringMode = "weighted_pointmap"
    #: ``best_score``'s score of a pointmap: ``median`` or ``mean`` of its confidences.
    filtering_score: str = "median"
    #: Re-matching rounds for priors whose cross-view prediction depends on the pose guess (rgbd). One:
    #: the rgbd prior aligns the pair itself, and a later round, which aligns it again from the solved
    #: pose, ends at the same pose (holo_agent1: the same ATE; four allowed rounds made 1.11 per frame).
    reassoc_iters: int = 1
    #: ``new``: a new keyframe whenever the overlap falls (MASt3R-SLAM); ``reuse``: first switch to the
    #: best nearby keyframe (proposed by retrieval and the covisibility graph) that reaches
    #: ``reuse_overlap``. On 3000 frames of revisits (``bench/agent.py --long``) ``reuse`` keeps 13
    #: keyframes against 351 at 2.20 against 2.02 cm ATE, but as the default it fails seven accuracy
    #: tests on the synthetic multi-agent scenes (reconstruction F-score 0.60, fewer loop edges), so
    #: ``new`` stays the default (docs/benchmarks.md).
    keyframe_rule: KeyframeRule = "new"
    #: ``reuse``: keyframes whose camera centre lies within this many times the local scale of the
    #: current estimate (the larger of its distance to the reference keyframe and the median
    #: keyframe spacing) ...
    reuse_radius: float = 1.5
    #: ... and whose optical axis is within this many degrees of the current one ...
    reuse_angle: float = 45.0
    #: ... at most this many, nearest first, are tried.
    reuse_tries: int = 3
    #: ``reuse``: the overlap (as the keyframe rule measures it) an existing keyframe needs to become the
    #: reference (at least ``match_frac_thresh``): one that only just passes the rule tracks worse than a
    #: new keyframe. On 3000 frames of revisits (``bench/agent.py --long``, 96x72) 0.4 to 0.575 all give 13
    #: keyframes and 2.20 cm, the rule's 0.333 12 and 2.6 cm, 0.65 21 and 2.22 cm; at 64x48 0.5 makes 20
    #: keyframes in three passes where one makes 13 (tests/agent/test_reuse.py), so the plateau's low
    #: end (docs/benchmarks.md).
    reuse_overlap: float = 0.4
    #: ``reuse``: after every this many switches of reference that add no loop edge, the whole graph is
    #: solved again (its size is bounded by the place): the loop edges of the keyframes made since, which
    #: a windowed solve holds at fixed neighbours, then reach every pose. 0: never.
    reuse_solve_every: int = 10


@dataclass
class RelocConfig:
    """Relocalisation after tracking loss (MASt3R-SLAM's ``reloc`` section)."""

    min_match_frac: float = 0.3
    strict: bool = True
