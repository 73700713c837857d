"""`gtsam-mamd view`: a recording, or one built from a submap, fused or run folder, in rerun's viewer."""

from __future__ import annotations

import argparse
import sys

from gtsam_mamd.commands.options import add_command, add_data_root


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "view", cmd_view)
    p.add_argument("path", metavar="PATH", help="an .rrd file, a submap folder, a fused folder or a run folder")
    p.add_argument("--web", action="store_true", help="serve the web viewer on localhost and print the URL")
    p.add_argument("--port", type=int, default=None, metavar="N", help="--web: HTTP port (default: 9090)")
    p.add_argument("--grpc-port", type=int, default=None, metavar="N",
                   help="--web: port of the recording's gRPC server (default: 9876)")
    p.add_argument("--save", default=None, metavar="FILE.rrd",
                   help="write the built recording here and exit, without opening a viewer")
    add_data_root(p, "where the sequences are, for the ground truth")


def cmd_view(args: argparse.Namespace) -> int:
    """View a run in rerun: an .rrd recording, a submap, a fused folder or a run folder.

    Open a recording (.rrd), or build one from saved outputs (a submap folder: trajectory, keyframe pointmaps
    and graph edges; a fused folder: every agent's submap, the fused trajectories and map and the edges of
    report.json by status; the ground truth when the sequences are found) and open it in rerun's native
    viewer, or with --web serve rerun's web viewer on localhost and print its URL. Needs pip install
    'gtsam-mamd[viz]'.
    """
    import tempfile
    from pathlib import Path

    from gtsam_mamd.errors import ConfigError
    from gtsam_mamd.viz.hooks import require_rerun

    require_rerun("view")
    from gtsam_mamd.viz import recording, viewer

    kind = recording.layout(args.path)
    path = Path(args.path)
    if kind == "run":
        if (path / recording.DEFAULT_RECORDING).is_file():
            path, kind = path / recording.DEFAULT_RECORDING, "rrd"
        else:
            path, kind = path / "fused", "fused"
    if args.save and kind == "rrd":
        raise ConfigError(f"--save: {path} is already a recording")
    with tempfile.TemporaryDirectory(prefix="mamd-view-") as tmp:
        rrd = str(path)
        if kind != "rrd":
            rrd, notes = recording.build_recording(path, args.save or Path(tmp) / f"{path.name}.rrd",
                                                   data_root=args.data_root)
            for note in notes:
                print(f"view: {note}", file=sys.stderr)
            print(f"view: recording {rrd}", file=sys.stderr if not args.save else sys.stdout)
        if args.save:
            return 0
        if not args.web:
            return viewer.open_native(rrd)
        proc, url = viewer.serve_web(rrd, args.port or viewer.WEB_PORT, args.grpc_port or viewer.GRPC_PORT)
        print(f"view: web viewer at {url} (Ctrl-C to stop)", flush=True)
        return viewer.wait_for(proc)
