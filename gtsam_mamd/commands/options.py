"""Options shared by the commands that run SLAM."""

from __future__ import annotations

import argparse
from typing import get_args

from gtsam_mamd.config import PriorName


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
    p.add_argument("--config", default=None, metavar="FILE", help="run configuration YAML (default: configs/base.yaml)")
    p.add_argument("--calib", action="store_true", help="calibrated mode (configs/calib.yaml unless --config)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override one config key, e.g. --set tracking.huber=2.0 (repeatable)")
    p.add_argument("--data-root", default=None, metavar="DIR", help="dataset root (default: $MAMD_DATA, else ./data)")
    p.add_argument("--device", default=None,
                   help="torch device (default: prior.device, else cuda if available, else cpu)")
    p.add_argument("--seed", type=int, default=None, help="seed of the simulated prior (default: prior.seed, 0)")


def run_overrides(args: argparse.Namespace) -> tuple[str, ...]:
    """``--set`` overrides, then the prior flags that were given."""
    from gtsam_mamd.config import prior_overrides

    return tuple(args.overrides) + prior_overrides(args.prior, args.checkpoint, args.device, args.seed)


def run_config(args: argparse.Namespace):
    from gtsam_mamd.config import load_config

    return load_config(args.config, run_overrides(args), calib=args.calib)
