"""The viewer's options, plain data (``--viz rerun``, ``--viz-out``, ``--viz-connect``); no rerun here.

Options travel to agent processes and Ray tasks, so they hold no open resource.
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

from gtsam_mamd.errors import ConfigError

#: The recording written next to a run's outputs when ``--viz rerun`` names no file.
DEFAULT_RECORDING = "recording.rrd"
INSTALL_HINT = "pip install 'gtsam-mamd[viz]' (rerun-sdk)"


@dataclass(frozen=True)
class VizOptions:
    """How a run is logged (``--viz rerun``, ``--viz-out FILE.rrd``, ``--viz-connect ADDR``).

    Attributes:
        out: local ``.rrd`` file to save the recording to (written to a temporary name, renamed
            into place when the run ends).
        connect: gRPC address of a running viewer to stream to, e.g.
            ``rerun+http://127.0.0.1:9876/proxy`` (a bare port means that address on localhost).
        recording_id: shared by every process of one run, so that their streams merge.
        point_stride: keyframe points are logged every this many pixels in each direction.
        min_conf: keyframe points with a lower mean confidence are left out.
        points_every: the current keyframe's points are re-logged at most every this many frames
            (keyframe poses are re-logged whenever they change).
        image_every: the camera image is logged every this many frames (JPEG).
        max_map_points: the fused map is subsampled to at most this many points.
        agents: names of the run's agents, for the viewer's layout (one camera tab each).
    """

    out: Optional[str] = None
    connect: Optional[str] = None
    recording_id: str = ""
    point_stride: int = 4
    min_conf: float = 1.5
    points_every: int = 10
    image_every: int = 2
    max_map_points: int = 200_000
    agents: tuple[str, ...] = ()

    @property
    def enabled(self) -> bool:
        return bool(self.out or self.connect)

    def part(self, name: str) -> "VizOptions":
        """The options of one process of a run: its own part file beside ``out`` (see :func:`part_files`)."""
        return replace(self, out=None if self.out is None else str(part_dir(self.out) / f"{name}.rrd"))


def part_dir(out: str) -> Path:
    """Where the processes of a run write their parts of the recording ``out`` before the merge."""
    return Path(f"{out}.parts")


def viz_options(viz: Optional[str], out: Optional[str], connect: Optional[str], run_out: Optional[str]) -> VizOptions:
    """The options of the ``--viz``/``--viz-out``/``--viz-connect`` flags (either of the latter implies
    ``--viz rerun``); without a file or an address the recording goes to ``RUN_OUT/recording.rrd``.

    Raises:
        ConfigError: ``--viz rerun`` with neither a file nor an address and an output that is not a
            local folder, or a ``--viz-out`` that does not end in ``.rrd``.
    """
    if viz is None and out is None and connect is None:
        return VizOptions()
    if out is None and connect is None:
        if run_out is None or "://" in str(run_out):
            raise ConfigError(f"--viz rerun: the output {run_out} is not a local folder; give --viz-out FILE.rrd "
                              f"or --viz-connect ADDR")
        out = str(Path(run_out) / DEFAULT_RECORDING)
    if out is not None:
        if not str(out).endswith(".rrd"):
            raise ConfigError(f"--viz-out {out}: the recording file must end in .rrd")
        out = os.path.abspath(out)
    if connect is not None and connect.isdigit():
        connect = f"rerun+http://127.0.0.1:{connect}/proxy"
    return VizOptions(out=out, connect=connect, recording_id=uuid.uuid4().hex)
