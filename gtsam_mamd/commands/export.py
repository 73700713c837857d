"""`gtsam-mamd export`: a run in the formats other tools read (COLMAP, nerfstudio, depth, PLY, TUM, KITTI)."""

from __future__ import annotations

import argparse

from gtsam_mamd.commands.options import add_command, add_data_root
from gtsam_mamd.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    from gtsam_mamd.export import DEFAULT_STRIDE, FORMATS
    from gtsam_mamd.submap.format import PLY_CONF_THRESHOLD

    p = add_command(sub, "export", cmd_export)
    p.add_argument("run", metavar="RUN", help="a submap folder or a fused folder (path or fsspec URL)")
    p.add_argument("--format", required=True, choices=FORMATS, dest="fmt")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (path or fsspec URL)")
    p.add_argument("--conf", type=float, default=PLY_CONF_THRESHOLD,
                   help="keep points and depth with confidence above this (default: %(default)s)")
    p.add_argument("--stride", type=int, default=DEFAULT_STRIDE,
                   help="points on every STRIDE-th pixel of each keyframe (default: %(default)s)")
    p.add_argument("--text", action="store_true", help="colmap: write the text model instead of the binary one")
    p.add_argument("--frames", action="store_true",
                   help="colmap, nerfstudio: register every frame with a pose, not only the keyframes (images "
                        "re-read from the agents' sequences)")
    p.add_argument("--align-to-gt", action="store_true",
                   help="apply the evaluation's Sim(3) onto the ground truth (sequences re-opened from the manifests)")
    add_data_root(p)


def cmd_export(args: argparse.Namespace) -> int:
    """Export a submap or a fused run for COLMAP, nerfstudio (splatfacto), depth, PLY, TUM, KITTI.

    Write RUN (an agent's submap or the server's fused folder) in a format other tools read: colmap (sparse/0
    model + images), nerfstudio (transforms.json + images + depth + points.ply), depth (uint16 mm PNGs +
    confidence), ply (map and one cloud per agent), tum or kitti (every frame's pose). export.json says
    whether the units are metres or the run is scale-ambiguous.
    """
    from gtsam_mamd.export.run import export_run

    if args.stride < 1:
        raise ConfigError(f"--stride must be >= 1, got {args.stride}")
    res = export_run(args.run, args.fmt, args.out, conf=args.conf, stride=args.stride, text=args.text,
                     frames=args.frames, align_to_gt=args.align_to_gt, data_root=args.data_root)
    meta = res.metadata
    units = "scale-ambiguous (arbitrary units)" if meta["scale_ambiguous"] else "metres"
    print(f"export {args.fmt}: {len(meta['agents'])} agent(s), {len(res.files)} files, {units} -> {res.out}")
    for name, why in meta["left_out"].items():
        print(f"  left out {name}: {why}")
    return 0
