"""`gtsam-mamd run`: all agents, then the fusion, then the evaluation."""

from __future__ import annotations

import argparse
from pathlib import Path

from gtsam_mamd.commands.options import (add_command, add_map_fixing, add_run_options, add_viz_options, run_overrides,
                                         viz_options)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "run", cmd_run)
    p.add_argument("--seqs", nargs="+", required=True, metavar="SEQ", help="sequences, one agent each")
    p.add_argument("--format", default=None, help="dataset format when the sequences are paths")
    p.add_argument("--out", required=True, help="run folder (path or fsspec URL)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="agents at once (default: one per GPU for mast3r, else one per core)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run on a Ray cluster (auto, ray://host:10001) or 'local' for Ray on this machine")
    p.add_argument("--shared-origin", action="store_true", help="fuse assuming all agents start in one known frame")
    p.add_argument("--init-from-gt", action="store_true", help="start each agent at its ground-truth first pose")
    p.add_argument("--publish-every", type=int, default=0, metavar="K",
                   help="agents also publish partial submaps every K keyframes (kept if an agent dies)")
    p.add_argument("--map", default=None, metavar="FUSED",
                   help="a fused map every agent starts in (as agent --map) and the fusion joins (as fuse --map): "
                        "OUT/fused is a new map naming FUSED as its parent; FUSED is never written")
    add_map_fixing(p)
    p.add_argument("--no-eval", action="store_true", help="skip the evaluation")
    add_run_options(p)
    add_viz_options(p)


def cmd_run(args: argparse.Namespace) -> int:
    """Run several agents in parallel, fuse their submaps and evaluate.

    Run one agent per sequence (a local process pool, or Ray tasks with --ray), then the server's fusion of
    every published submap, then the evaluation. Writes OUT/agents/<seq>/, OUT/fused/ and OUT/run.json. OUT
    may be an fsspec URL (s3://..., gs://...). With --map FUSED the agents start in that map and the fusion
    joins it.
    """
    from gtsam_mamd.config import prior_overrides
    from gtsam_mamd.pipeline.jobs import RunOptions
    from gtsam_mamd.pipeline.run import run_pipeline

    opts = RunOptions(config=args.config, overrides=run_overrides(args), calib=args.calib, data_root=args.data_root,
                      init_from_gt=args.init_from_gt, publish_every=args.publish_every,
                      viz=viz_options(args, args.out), map=args.map)
    prior = opts.load_config().prior
    if prior.name == "mast3r":
        from gtsam_mamd.errors import CheckpointError
        from gtsam_mamd.prior.mast3r.prior import resolve_checkpoint

        checkpoint = resolve_checkpoint(prior.checkpoint)
        if args.ray is None and not Path(checkpoint).exists():  # fail once here, not in every agent
            raise CheckpointError(f"MASt3R checkpoint {checkpoint}: no such file; pass --checkpoint PATH")
        opts.overrides += prior_overrides(checkpoint=str(checkpoint))
    res = run_pipeline(args.seqs, args.out, opts, workers=args.workers, ray_address=args.ray,
                       shared_origin=args.shared_origin, evaluate=not args.no_eval, fmt=args.format, log=print,
                       map_fixed=args.map_fixed)
    print(f"run: {args.out}/run.json" + (f", recording {res.summary['recording']}" if "recording" in res.summary else ""))
    return 1 if res.fused is None else 0
