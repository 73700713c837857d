"""`gtsam-mamd demo`: render, run three agents, fuse, evaluate; nothing downloaded."""

from __future__ import annotations

import argparse
import sys
from typing import get_args

from gtsam_mamd.commands.options import add_command, add_data_root, add_viz_options, viz_options
from gtsam_mamd.config import PriorName


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "demo", cmd_demo)
    p.add_argument("--out", default="out/demo", help="run folder (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="a smaller scene (about 1 minute on 2 cores)")
    p.add_argument("--prior", choices=get_args(PriorName), default=None,
                   help="pointmap prior (default: mast3r with a checkpoint, else rgbd)")
    p.add_argument("--checkpoint", default=None, metavar="PATH", help="MASt3R checkpoint (default: $MAST3R_CHECKPOINT)")
    add_data_root(p, "where the scene is cached")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="agents at once (default: one per core)")
    p.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    add_viz_options(p)


def cmd_demo(args: argparse.Namespace) -> int:
    """The whole system on a synthetic 3-agent room: agents, fusion, evaluation, plots.

    Render the synthetic 3-agent room (cached in DATA_ROOT/SynthMultiagent), run the agents in parallel
    processes, fuse them and evaluate against the ground truth, printing the table and writing
    trajectories.png and map.png. The prior is mast3r when a checkpoint is configured, else rgbd. Exits with 1
    when a check fails.
    """
    from gtsam_mamd.pipeline.demo import run_demo

    res, results = run_demo(args.out, quick=args.quick, prior=args.prior, checkpoint=args.checkpoint,
                            data_root=args.data_root, workers=args.workers, device=args.device,
                            log=lambda msg: print(msg, file=sys.stderr), viz=viz_options(args, args.out),
                            report=print)
    for name, passed, detail in results:
        print(f"check {'PASS' if passed else 'FAIL'}: {name}: {detail}")
    print(f"demo: outputs in {res.fused or args.out}"
          + (f"; recording {res.summary['recording']} (gtsam-mamd view it)" if "recording" in res.summary else ""))
    return 0 if all(p for _, p, _ in results) else 1
