"""`gtsam-mamd fuse`: the server's global fusion of the agents' submaps."""

from __future__ import annotations

import argparse
import sys

from gtsam_mamd.commands.options import (add_command, add_map_fixing, add_run_options, add_viz_options, run_config,
                                         viz_options)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "fuse", cmd_fuse)
    p.add_argument("--agents", nargs="+", required=True, metavar="SUBMAP",
                   help="submap folders (paths or fsspec URLs); the first usable one is the reference agent")
    p.add_argument("--out", required=True, help="output folder (a path or an fsspec URL)")
    add_run_options(p, prior_help="pointmap prior (default: the one recorded in the submaps' manifests)")
    p.add_argument("--shared-origin", action="store_true",
                   help="agents started in one known frame (run with --init-from-gt): identity initial transforms")
    p.add_argument("--watch", action="store_true",
                   help="fuse again each time an agent publishes (agents run with --publish-every K), until every "
                        "submap is complete")
    p.add_argument("--poll", type=float, default=2.0, metavar="S", help="--watch: seconds between polls (default: 2)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="--watch: stop after S seconds even if an agent never completes (default: wait)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="decode and match the candidate edges as Ray tasks on this cluster (auto, ray://host:10001, "
                        "or 'local'); without it server.edge_workers local processes do")
    p.add_argument("--map", default=None, metavar="FUSED",
                   help="a fused folder (an earlier map) that these agents join: its keyframes, edges and pairs are "
                        "reused, only pairs with a new keyframe are decoded; the output is a new map naming it as its "
                        "parent, and FUSED is never written")
    add_map_fixing(p)
    p.add_argument("--final", action="store_true",
                   help="mark the output map final: later joins keep its keyframes fixed unless given --map-refine")
    add_viz_options(p)
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="keep every decoded keyframe pair in DIR (a path or fsspec URL), so that a restarted fuse "
                        "decodes none again (default with --watch: OUT/pair_cache; without: no cache kept)")


def _recorded_prior(urls: list[str]) -> str:
    """The prior named in the first readable manifest."""
    from gtsam_mamd.errors import SubmapError
    from gtsam_mamd.submap.reader import read_manifest

    reasons = []
    for url in urls:
        try:
            name = read_manifest(url).prior.name
        except SubmapError as exc:
            reasons.append(str(exc))
            continue
        if name:
            return name
    raise SubmapError("no readable submap manifest names its prior; give --prior"
                      + (f" ({'; '.join(reasons)})" if reasons else ""))


def cmd_fuse(args: argparse.Namespace) -> int:
    """Fuse the agents' submaps into one globally consistent map.

    Read every agent's submap, find intra- and inter-agent loops by retrieval, verify them with the prior's
    dense matches, align the agents by RANSAC Sim(3), solve one global GTSAM graph with false-loop rejection,
    and write per-agent TUM trajectories, map.ply, transforms.json and report.json. A corrupt or missing
    submap is reported and left out.
    """
    from gtsam_mamd.viz.hooks import open_viz

    viz_opts = viz_options(args, args.out)
    with open_viz(viz_opts, args.data_root) as viz:
        code = _fuse(args, viz)
    if viz_opts.out:
        print(f"fuse: recording {viz_opts.out}")
    return code


def _fuse(args: argparse.Namespace, viz) -> int:
    from gtsam_mamd.config import apply_overrides, prior_overrides
    from gtsam_mamd.errors import ConfigError
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.fuse import fuse

    cfg = run_config(args)
    join = None
    if args.map is not None:
        from gtsam_mamd.server.join import Join

        join = Join(args.map, args.map_fixed)
    elif args.map_fixed is not None:
        raise ConfigError("fuse: --map-fixed and --map-refine need --map")
    if args.prior is None:
        name = _wait_for_prior(args) if args.watch else _recorded_prior(args.agents)
        cfg = apply_overrides(cfg, prior_overrides(name))
    prior = make_prior(cfg)
    if args.ray is not None:
        cfg.server.edge_ray = args.ray
    if prior.capabilities.simulated:
        print("fuse: prior 'simulated' fabricates network outputs from ground truth (a test tool)", file=sys.stderr)
    cache_url = args.cache or (f"{args.out.rstrip('/')}/pair_cache" if args.watch else None)
    cache = None
    if cache_url is not None:
        from gtsam_mamd.server.pair_store import PersistentPairCache

        cache = PersistentPairCache(cache_url, device=prior.device)
    if args.watch:
        from gtsam_mamd.server.fuse import read_published
        from gtsam_mamd.server.watch import watch

        def report(rnd, result) -> None:
            print(f"fuse --watch: round with {rnd.keyframes} keyframes ({len(rnd.complete)} of {len(args.agents)} "
                  f"submaps complete): {rnd.decoded} pairs decoded, {rnd.cache_hits} reused, {rnd.seconds:.1f} s",
                  file=sys.stderr)
            viz.fused(args.out, len(done))
            done.append(rnd)

        done: list = []
        rounds = watch(args.agents, args.out, prior, cfg, shared_origin=args.shared_origin, poll_s=args.poll,
                       timeout_s=args.timeout, on_round=report, cache=cache, final=args.final,
                       join=join)
        if not rounds and read_published(args.out) is not None:
            print(f"fuse --watch: {args.out} is up to date with every submap (resumed)")
            return 0
        if not rounds:
            print(f"fuse --watch: no submap was published at {', '.join(args.agents)} before the timeout",
                  file=sys.stderr)
            return 1
        print(f"fuse --watch: {len(rounds)} fusion rounds -> {args.out}")
        return 0
    result = fuse(args.agents, args.out, prior, cfg, shared_origin=args.shared_origin, cache=cache, join=join,
                  final=args.final)
    viz.fused(args.out)
    print(result.summary)
    return 0


def _wait_for_prior(args: argparse.Namespace) -> str:
    """--watch without --prior: the prior of the first submap to be published."""
    import time

    from gtsam_mamd.errors import SubmapError

    start = time.monotonic()
    while True:
        try:
            return _recorded_prior(args.agents)
        except SubmapError:
            if args.timeout is not None and time.monotonic() - start > args.timeout:
                raise
            time.sleep(args.poll)
