"""Options shared by the commands that run SLAM."""

from __future__ import annotations

import argparse
from typing import Optional


def add_run_options(p: argparse.ArgumentParser, default_prior: Optional[str],
                    prior_help: str = "pointmap prior (default: %(default)s)") -> None:
    """Options shared by the commands that run SLAM: prior, checkpoint, configuration, data."""
    p.add_argument("--prior", choices=("mast3r", "rgbd", "simulated"), default=default_prior, help=prior_help)
    p.add_argument("--checkpoint", default=None, metavar="PATH",
                   help="MASt3R checkpoint MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth "
                        "(default: $MAST3R_CHECKPOINT)")
    p.add_argument("--retrieval-checkpoint", default=None, metavar="PATH",
                   help="MASt3R's retrieval model MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric_retrieval_"
                        "trainingfree.pth, its _codebook.pkl beside it: ASMK retrieval as in the paper "
                        "(default: $MAST3R_RETRIEVAL_CHECKPOINT; without either, retrieval.method "
                        "trainingfree-fallback)")
    p.add_argument("--config", default=None, metavar="FILE", help="run configuration YAML (default: configs/base.yaml)")
    p.add_argument("--calib", action="store_true", help="calibrated mode (configs/calib.yaml unless --config)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override one config key, e.g. --set tracking.huber=2.0 (repeatable)")
    p.add_argument("--data-root", default=None, metavar="DIR", help="dataset root (default: $MAMD_DATA, else ./data)")
    p.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated prior (default: 0)")


def run_config(args: argparse.Namespace):
    from gtsam_mamd.config import load_config

    return load_config(args.config, args.overrides, calib=args.calib)
