"""`gtsam-mamd agent`: one agent's local SLAM and its submap."""

from __future__ import annotations

import argparse
import sys

from gtsam_mamd.commands.options import add_command, add_run_options, add_viz_options, run_config, viz_options
from gtsam_mamd.errors import DataError


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "agent", cmd_agent)
    p.add_argument("--seq", required=True, help="registered sequence name (configs/sequences.yaml) or a path")
    p.add_argument("--format", default=None, help="dataset format when --seq is a path (default: detected)")
    p.add_argument("--out", required=True, help="submap folder (a path or an fsspec URL such as s3://bucket/run/a1)")
    add_run_options(p)
    p.add_argument("--publish-every", type=int, default=0, metavar="K",
                   help="also publish a partial submap every K keyframes (default: only at the end)")
    p.add_argument("--init-from-gt", action="store_true",
                   help="start from the ground-truth pose of the first frame (shared-origin benchmarks)")
    p.add_argument("--map", default=None, metavar="FUSED",
                   help="start inside this fused map (path or fsspec URL): its first frames are placed by the "
                        "map's keyframes and the submap is published in the map's frame")
    p.add_argument("--localize-only", action="store_true",
                   help="with --map: only localise in the map, adding no keyframes; --out receives the frames' "
                        "poses in the map's frame (trajectory.txt) and a manifest")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_viz_options(p)


def cmd_agent(args: argparse.Namespace) -> int:
    """Run one agent's local SLAM on a sequence and write its submap.

    Track a sequence with a pointmap prior (MASt3R-SLAM's frontend), build the local keyframe graph with
    retrieval loop edges, and publish the submap the server fuses: manifest.json, keyframes.txt,
    trajectory.txt (TUM, all frames), map.ply and the keyframe payload.
    """
    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.data.registry import resolve_sequence
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.viz.hooks import open_viz

    if args.localize_only and args.map is None:
        raise DataError("agent --localize-only: give the map to localise in (--map FUSED)")
    cfg = run_config(args)
    spec = resolve_sequence(args.seq, data_root=args.data_root, fmt=args.format)
    prior = make_prior(cfg)
    if prior.capabilities.simulated:
        print("agent: prior 'simulated' fabricates network outputs from ground truth (a test tool)", file=sys.stderr)
    base = None
    if args.map is not None:
        from gtsam_mamd.pipeline.base_map import load_base_map

        base = load_base_map(args.map, prior, cfg)
    viz_opts = viz_options(args, args.out, [spec.name])
    with open_viz(viz_opts, args.data_root) as viz:
        run = run_agent(spec, args.out, prior, cfg, progress=not args.quiet, publish_every=args.publish_every,
                        init_from_gt=args.init_from_gt, viz=viz, base=base, localize_only=args.localize_only)
    m = run.manifest
    c = m.counts
    if args.localize_only:
        print(f"agent {spec.name}: localised {c.tracked} of {c.frames} frames in {args.map} ({c.lost} lost, "
              f"{c.placements} placement{'' if c.placements == 1 else 's'}), {m.fps} frames/s -> {args.out}")
        return 0
    print(f"agent {spec.name}: {c.frames} frames ({c.lost} lost), {c.keyframes} keyframes, "
          f"{c.loop_edges} loop edges, {m.fps} frames/s ({m.fps_excluding_network} without the network) "
          f"-> {args.out}" + (f" (recording {viz_opts.out})" if viz_opts.out else ""))
    return 0
