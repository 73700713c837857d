"""What the agent, the server and the pipeline call to log a run for viewing; no rerun here.

The core takes a :class:`Viz` object and calls its hooks; the default :class:`Viz` does nothing,
so a run without ``--viz`` costs nothing and needs no extra package. :func:`open_viz` returns
the rerun logger (:mod:`gtsam_mamd.viz.logger`, which imports ``rerun``) when the options ask for
one. Options are plain data, so that they travel to agent processes and Ray tasks.
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional, Sequence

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


class Viz:
    """The hooks, doing nothing (logging is off). See :class:`gtsam_mamd.viz.logger.RerunViz`."""

    enabled = False

    def agent_frame(self, name: str, slam, frame, record) -> None:
        """After ``slam`` processed ``frame`` (network resolution) into ``record``."""

    def agent_done(self, name: str, slam, sequence) -> None:
        """After the agent's last frame; ``sequence`` gives the ground truth when it has one."""

    def fused(self, fused_url: str, round_index: int = 0) -> None:
        """After the server wrote a fused folder (round ``round_index`` of ``fuse --watch``)."""

    def close(self) -> None:
        """Flush and finish the recording (renamed into place)."""

    def __enter__(self) -> "Viz":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def require_rerun(what: str = "--viz rerun") -> None:
    """Raises ConfigError naming the ``viz`` extra when the rerun SDK cannot be imported."""
    try:
        import rerun  # noqa: F401
        import rerun.chunk  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"{what} needs the rerun SDK >= 0.46 ({exc}); {INSTALL_HINT}") from None


def open_viz(options: Optional[VizOptions], data_root: Optional[str] = None) -> Viz:
    """The rerun logger when ``options`` are enabled, else the no-op :class:`Viz`.

    Raises:
        ConfigError: logging asked for without rerun installed.
    """
    if options is None or not options.enabled:
        return Viz()
    require_rerun()
    from gtsam_mamd.viz.logger import RerunViz

    return RerunViz(options, data_root=data_root)


def merge_parts(options: VizOptions, names: Sequence[str]) -> Optional[str]:
    """Merge the part files of a run's processes into ``options.out``; returns it (None without a file)."""
    if not options.out:
        return None
    from gtsam_mamd.viz.recording import merge_recordings

    parts = [part_dir(options.out) / f"{n}.rrd" for n in names]
    merge_recordings([p for p in parts if p.is_file()], options.out, options.recording_id, options.agents)
    return options.out
