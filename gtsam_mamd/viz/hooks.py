"""How a run opens its viewer logger, and merges the processes' parts of a recording; no rerun here.

The agent and the server call the hooks of :class:`gtsam_mamd.observe.Observer` (``Viz`` here, the
do-nothing default). :func:`open_viz` returns the rerun logger (:mod:`gtsam_mamd.viz.logger`, which
imports ``rerun``) when the options (:mod:`gtsam_mamd.viz.options`) ask for one.
"""

from __future__ import annotations

from typing import Optional, Sequence

from gtsam_mamd.errors import ConfigError
from gtsam_mamd.observe import Observer
from gtsam_mamd.viz.options import DEFAULT_RECORDING, INSTALL_HINT, VizOptions, part_dir, viz_options

__all__ = ["DEFAULT_RECORDING", "INSTALL_HINT", "Viz", "VizOptions", "merge_parts", "open_viz", "part_dir",
           "require_rerun", "viz_options"]

#: The do-nothing hooks (:class:`gtsam_mamd.observe.Observer`), which the rerun logger implements.
Viz = Observer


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
