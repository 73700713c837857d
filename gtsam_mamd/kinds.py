"""The named kinds of the pipeline, as string enums (their values are what files store).

``StrEnum`` members compare equal to their values and serialise to them in JSON, so the
manifests, ``edges.json`` and ``report.json`` keep their plain strings.
"""

from __future__ import annotations

from enum import StrEnum


class FrameStatus(StrEnum):
    """Where an agent's frame ended up (``frames.npz`` stores :data:`STATUS_CODES`)."""

    TRACKED = "tracked"
    KEYFRAME = "keyframe"
    RELOCALISED = "relocalised"
    LOST = "lost"


#: The code of each frame status in a submap's ``frames.npz``.
STATUS_CODES: dict[FrameStatus, int] = {FrameStatus.TRACKED: 0, FrameStatus.KEYFRAME: 1,
                                        FrameStatus.RELOCALISED: 2, FrameStatus.LOST: 3}
STATUS_NAMES: dict[int, FrameStatus] = {v: k for k, v in STATUS_CODES.items()}


class EdgeKind(StrEnum):
    """What a keyframe-graph edge connects."""

    #: consecutive keyframes of one agent (odometry; never judged as a loop)
    SEQUENTIAL = "sequential"
    #: retrieved keyframes of the same agent
    LOOP = "loop"
    #: keyframes of two agents (the server only)
    INTER = "inter"


class CandidateSource(StrEnum):
    """Where the server's candidate edge came from, in order of precedence."""

    PREDECESSOR = "predecessor"
    AGENT = "agent"
    RETRIEVAL = "retrieval"
    INJECTED = "injected"


class LoopStatus(StrEnum):
    """What became of a loop or inter-agent candidate in the server's report."""

    UNVERIFIED = "unverified"
    REJECTED_ALIGNMENT = "rejected_alignment"
    REJECTED_ROBUST = "rejected_robust"
    ACCEPTED = "accepted"

    @property
    def rejected(self) -> bool:
        return self in (LoopStatus.REJECTED_ALIGNMENT, LoopStatus.REJECTED_ROBUST)


class ResidualKind(StrEnum):
    """How dense matches become residuals (spec §4.1)."""

    #: uncalibrated: ray direction + distance of points in camera frames
    RAY_DIST = "ray_dist"
    #: calibrated: pixel + log-depth of points on the rays of the known camera
    PIXEL_LOGDEPTH = "pixel_logdepth"
