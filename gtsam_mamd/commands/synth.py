"""`gtsam-mamd synth`: render the synthetic multi-agent benchmark."""

from __future__ import annotations

import argparse
import sys

from gtsam_mamd.commands.options import add_command, add_data_root
from gtsam_mamd.errors import MamdError


def _size_arg(text: str) -> tuple[int, int]:
    from gtsam_mamd.data.synth import parse_size

    try:
        return parse_size(text)
    except MamdError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "synth", cmd_synth)
    p.add_argument("--out", type=str, default=None,
                   help="dataset folder (default: DATA_ROOT/SynthMultiagent, where the synth_agentK sequences look)")
    add_data_root(p, "data root")
    p.add_argument("--scene", default="synth_room", help="scene folder name (default: %(default)s)")
    p.add_argument("--agents", type=int, default=3, help="number of agents, 1-16 (default: %(default)s)")
    p.add_argument("--frames", type=int, default=300, help="frames per agent (default: %(default)s)")
    p.add_argument("--size", type=_size_arg, default=(512, 384), metavar="WxH", help="image size (default: 512x384)")
    p.add_argument("--seed", type=int, default=0, help="random seed of layout, textures and paths (default: 0)")
    p.add_argument("--force", action="store_true", help="replace an existing scene made with other parameters")
    p.add_argument("--contact-sheet", metavar="PNG", default=None,
                   help="also write a PNG grid of a few frames per agent")


def cmd_synth(args: argparse.Namespace) -> int:
    """Render the synthetic multi-agent RGB-D benchmark scene.

    Build a procedural furnished room and render each agent's RGB-D sequence with ground-truth poses, in the
    ReplicaMultiagent layout (OUT/SCENE/SCENE_partK/...), plus gt_mesh.ply and scene.json. An identical
    existing scene is kept.
    """
    from gtsam_mamd.data.synth import default_output_dir, generate_scene, write_contact_sheet

    out = args.out if args.out is not None else default_output_dir(args.data_root)
    scene_dir = generate_scene(out, scene=args.scene, agents=args.agents, frames=args.frames, size=args.size,
                               seed=args.seed, overwrite=args.force,
                               progress=lambda msg: print(f"synth: {msg}", file=sys.stderr))
    if args.contact_sheet:
        print(f"synth: contact sheet {write_contact_sheet(scene_dir, args.contact_sheet)}", file=sys.stderr)
    print(scene_dir)
    return 0
