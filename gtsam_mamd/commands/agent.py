"""`gtsam-mamd agent`: one agent's local SLAM and its submap."""

from __future__ import annotations

import argparse
import sys

from gtsam_mamd.commands.options import add_run_options, run_config


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "agent", help="run one agent's local SLAM on a sequence and write its submap",
        description="Track a sequence with a pointmap prior (MASt3R-SLAM's frontend), build the local keyframe "
                    "graph with retrieval loop edges, and publish the submap the server fuses: manifest.json, "
                    "keyframes.txt, trajectory.txt (TUM, all frames), map.ply and the keyframe payload.")
    p.add_argument("--seq", required=True, help="registered sequence name (configs/sequences.yaml) or a path")
    p.add_argument("--format", default=None, help="dataset format when --seq is a path (default: detected)")
    p.add_argument("--out", required=True, help="submap folder (a path or an fsspec URL such as s3://bucket/run/a1)")
    add_run_options(p)
    p.add_argument("--publish-every", type=int, default=0, metavar="K",
                   help="also publish a partial submap every K keyframes (default: only at the end)")
    p.add_argument("--init-from-gt", action="store_true",
                   help="start from the ground-truth pose of the first frame (shared-origin benchmarks)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_agent)


def cmd_agent(args: argparse.Namespace) -> int:
    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.data.registry import resolve_sequence
    from gtsam_mamd.prior import make_prior

    cfg = run_config(args)
    spec = resolve_sequence(args.seq, data_root=args.data_root, fmt=args.format)
    prior = make_prior(cfg)
    if prior.capabilities.simulated:
        print("agent: prior 'simulated' fabricates network outputs from ground truth (a test tool)", file=sys.stderr)
    run = run_agent(spec, args.out, prior, cfg, progress=not args.quiet, publish_every=args.publish_every,
                    init_from_gt=args.init_from_gt)
    m = run.manifest
    c = m.counts
    print(f"agent {spec.name}: {c.frames} frames ({c.lost} lost), {c.keyframes} keyframes, "
          f"{c.loop_edges} loop edges, {m.fps} frames/s ({m.fps_excluding_network} without the network) "
          f"-> {args.out}")
    return 0
