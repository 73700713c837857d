"""What the command modules share: their parser from the command's docstring, and the options of the
commands that run SLAM, read data or log for the viewer.

A command module has ``register(subparsers)``, which calls :func:`add_command` with its ``cmd_NAME``
function and adds its own arguments; the function's docstring is the command's help (its first line)
and description (the rest).
"""

from __future__ import annotations

import argparse
import inspect
from typing import Callable, get_args

from gtsam_mamd import threads
from gtsam_mamd.config import PriorName


def add_command(sub: argparse._SubParsersAction, name: str,
                func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
    """The parser of ``gtsam-mamd NAME``, which runs ``func``: the first line of ``func``'s docstring (its
    first letter lower-cased, its full stop dropped) is the help in the command list, the rest the
    description."""
    doc = inspect.getdoc(func)
    if not doc:
        raise TypeError(f"command {name}: {func.__qualname__} needs a docstring (its help and description)")
    first, _, rest = doc.partition("\n\n")
    p = sub.add_parser(name, help=first[:1].lower() + first[1:].rstrip("."), description=" ".join(rest.split()))
    p.set_defaults(func=func)
    p.add_argument("--threads", type=_threads, default=None, metavar="N",
                   help="CPU threads of each compute pool of this process (torch, OpenMP, numba, BLAS, "
                        "OpenCV); default: every core. Give 1 to each of several processes that share a "
                        "machine; 'run' and 'demo' give each agent cores // workers themselves")
    return p


def _threads(text: str) -> int:
    """``--threads``: :func:`gtsam_mamd.threads.count`."""
    try:
        return threads.count(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_data_root(p: argparse.ArgumentParser, what: str = "dataset root") -> None:
    """``--data-root DIR``: ``what`` the folder is (its default, ``$MAMD_DATA`` else ``./data``, is added)."""
    p.add_argument("--data-root", default=None, metavar="DIR", help=f"{what} (default: $MAMD_DATA, else ./data)")


def add_run_options(p: argparse.ArgumentParser,
                    prior_help: str = "pointmap prior (default: the config's prior.name, mast3r in base.yaml)") -> None:
    """Options shared by the commands that run SLAM: prior, checkpoint, configuration, data.

    ``--prior``, ``--checkpoint``, ``--device`` and ``--seed`` set the config's ``prior`` section
    (:func:`run_overrides`); left out, the configuration's values hold.
    """
    p.add_argument("--prior", choices=get_args(PriorName), default=None, help=prior_help)
    p.add_argument("--checkpoint", default=None, metavar="PATH",
                   help="MASt3R checkpoint MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth "
                        "(default: prior.checkpoint, else $MAST3R_CHECKPOINT)")
    p.add_argument("--retrieval-checkpoint", default=None, metavar="PATH",
                   help="MASt3R's retrieval model MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric_retrieval_"
                        "trainingfree.pth, its _codebook.pkl beside it: ASMK retrieval as in the paper "
                        "(default: prior.retrieval_checkpoint, else $MAST3R_RETRIEVAL_CHECKPOINT; without "
                        "either, retrieval.method trainingfree-fallback)")
    p.add_argument("--config", default=None, metavar="FILE", help="run configuration YAML (default: configs/base.yaml)")
    p.add_argument("--calib", action="store_true", help="calibrated mode (configs/calib.yaml unless --config)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override one config key, e.g. --set tracking.huber=2.0 (repeatable)")
    add_data_root(p)
    p.add_argument("--device", default=None,
                   help="torch device (default: prior.device, else cuda if available, else cpu)")
    p.add_argument("--seed", type=int, default=None, help="seed of the simulated prior (default: prior.seed, 0)")


def run_overrides(args: argparse.Namespace) -> tuple[str, ...]:
    """``--set`` overrides, then the prior flags that were given."""
    from gtsam_mamd.config import prior_overrides

    return tuple(args.overrides) + prior_overrides(args.prior, args.checkpoint, args.device, args.seed,
                                                   args.retrieval_checkpoint)


def run_config(args: argparse.Namespace):
    from gtsam_mamd.config import load_config

    return load_config(args.config, run_overrides(args), calib=args.calib)


def add_map_fixing(p: argparse.ArgumentParser) -> None:
    """``--map-fixed`` / ``--map-refine`` (``args.map_fixed``: True, False, or None for the map's own default)."""
    fixing = p.add_mutually_exclusive_group()
    fixing.add_argument("--map-fixed", dest="map_fixed", action="store_const", const=True, default=None,
                        help="--map: hold the old map's keyframes fixed (the default when the map is marked final)")
    fixing.add_argument("--map-refine", dest="map_fixed", action="store_const", const=False,
                        help="--map: refine the whole graph, old keyframes included (the default for a map not "
                             "marked final)")


def add_viz_options(p: argparse.ArgumentParser) -> None:
    """``--viz``, ``--viz-out`` and ``--viz-connect`` (logging for the viewer, :mod:`gtsam_mamd.viz`)."""
    p.add_argument("--viz", choices=("rerun",), default=None,
                   help="log the run for viewing with rerun (pip install 'gtsam-mamd[viz]'); without --viz-out "
                        "or --viz-connect the recording is OUT/recording.rrd")
    p.add_argument("--viz-out", default=None, metavar="FILE.rrd", help="save the recording here (implies --viz rerun)")
    p.add_argument("--viz-connect", default=None, metavar="ADDR",
                   help="stream to a running rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy or a port "
                        "(implies --viz rerun)")


def viz_options(args: argparse.Namespace, run_out: str, agents=()):
    """The :class:`gtsam_mamd.viz.hooks.VizOptions` of the ``--viz*`` flags (disabled without them).

    Raises:
        ConfigError: logging asked for without rerun installed (before any agent starts).
    """
    from dataclasses import replace

    from gtsam_mamd.viz.hooks import require_rerun, viz_options as make

    opts = replace(make(args.viz, args.viz_out, args.viz_connect, run_out), agents=tuple(agents))
    if opts.enabled:
        require_rerun()
    return opts
