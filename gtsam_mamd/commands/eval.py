"""`gtsam-mamd eval`: evaluate a run folder, or tabulate several evaluations."""

from __future__ import annotations

import argparse
from pathlib import Path

from gtsam_mamd.commands.options import add_command, add_data_root
from gtsam_mamd.errors import DataError


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "eval", cmd_eval)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--run", metavar="DIR", help="a submap folder or a fused folder (path or fsspec URL)")
    what.add_argument("--table", nargs="+", metavar="RUN", help="eval.json files (or folders holding one)")
    p.add_argument("--gt", nargs="+", action="extend", default=None, metavar="[AGENT=]FILE",
                   help="ground-truth TUM files overriding the sequences' poses: AGENT=FILE, or one plain file "
                        "per agent in the run's order")
    add_data_root(p)
    p.add_argument("--out", default=None, metavar="DIR",
                   help="--run: output folder (default: the run folder); --table: write the Markdown here (a file)")
    p.add_argument("--sequence", default=None, metavar="NAME",
                   help="column name of the run in tables (default: the scene of its sequences)")
    p.add_argument("--lineage", action="store_true",
                   help="--run MAP: evaluate the map and each of its parent maps in turn, into OUT/0 (the map), "
                        "OUT/1 (its parent) and so on; needs --out")
    p.add_argument("--no-recon", action="store_true", help="skip the reconstruction metrics")
    p.add_argument("--no-icp", action="store_true", help="align the map by the trajectory's Sim(3) only")
    p.add_argument("--no-plots", action="store_true", help="do not write trajectories.png and map.png")
    p.add_argument("--recon-beyond", choices=("clip", "exclude"), default="clip",
                   help="reconstruction distances beyond 0.5 m: clipped to it (the paper) or left out "
                        "(default: %(default)s)")
    p.add_argument("--icp-direction", choices=("gt_to_est", "est_to_gt"), default="gt_to_est",
                   help="ICP registers the GT onto the estimate (the paper) or the estimate onto the GT "
                        "(default: %(default)s)")
    p.add_argument("--recon-voxel", type=float, default=None, metavar="M",
                   help="voxel-downsample both clouds to M metres first (default: none, as the paper)")
    p.add_argument("--baselines", default=None, metavar="FILE",
                   help="published baseline rows (default: configs/baselines.yaml)")
    p.add_argument("--no-baselines", action="store_true", help="print no published rows")
    p.add_argument("--subset", choices=("keyframes", "frames", "both"), default="both",
                   help="--table: ATE on keyframes, all frames or both (default: %(default)s)")
    p.add_argument("--alignment", choices=("sim3", "se3", "none"), default="sim3",
                   help="--table: trajectory alignment (default: %(default)s)")
    p.add_argument("--mode", choices=("per_agent", "joint"), default="per_agent",
                   help="--table: each agent aligned separately (the paper's tables) or one alignment for all")


def _baselines_file(args: argparse.Namespace):
    from gtsam_mamd.eval.tables import BASELINES_FILE

    if args.no_baselines:
        return None
    return Path(args.baselines) if args.baselines else BASELINES_FILE


def cmd_eval(args: argparse.Namespace) -> int:
    """Evaluate a run (ATE, reconstruction, runtime, plots) or tabulate several.

    --run DIR: evaluate one agent's submap or a fused folder against the ground truth of the agents' sequences
    (re-opened from the manifests) and write eval.json, table.md, trajectories.png and map.png. --table: merge
    several eval.json into the paper's tables, with the published baselines of configs/baselines.yaml.
    """
    if args.run is not None:
        return _cmd_run(args)
    return _cmd_table(args)


def _cmd_run(args: argparse.Namespace) -> int:
    from gtsam_mamd.eval.recon import ReconProtocol
    from gtsam_mamd.eval.run_eval import evaluate_run

    protocol = ReconProtocol(args.recon_beyond, args.icp_direction, args.recon_voxel)
    runs = [(args.run, args.out)]
    if args.lineage:
        from gtsam_mamd.server.format import lineage

        if args.out is None:
            raise DataError("eval --lineage: give --out (the parent maps are never written)")
        runs = [(url, f"{args.out.rstrip('/')}/{k}") for k, url in enumerate(lineage(args.run))]
    for k, (run, out) in enumerate(runs):
        if args.lineage:
            print(f"map {k} of {len(runs)} in the lineage ({'the map' if k == 0 else f'ancestor {k}'}): {run}")
        res = evaluate_run(run, out=out, gt=args.gt, data_root=args.data_root, sequence=args.sequence,
                           recon=not args.no_recon, icp=not args.no_icp, plots=not args.no_plots,
                           baselines_file=_baselines_file(args), protocol=protocol)
        print(res.table)
        print("eval: wrote " + ", ".join(res.files.values()))
    return 0


def _eval_file(item: str) -> Path:
    from gtsam_mamd.eval.run_eval import EVAL_JSON

    path = Path(item)
    if path.is_dir():
        path = path / EVAL_JSON
    if not path.is_file():
        raise DataError(f"evaluation not found: {path} (run `gtsam-mamd eval --run DIR` first)")
    return path


def _cmd_table(args: argparse.Namespace) -> int:
    from gtsam_mamd.eval.results import read_eval
    from gtsam_mamd.eval.tables import ate_table, load_baselines
    from gtsam_mamd.submap.store import Store

    if args.gt or args.sequence or args.data_root:
        raise DataError("--gt, --sequence and --data-root belong to --run, not --table")
    evals = [read_eval(_eval_file(item)) for item in args.table]
    source = _baselines_file(args)
    baselines = load_baselines(source) if source is not None else []
    subsets = ("keyframes", "frames") if args.subset == "both" else (args.subset,)
    tables = []
    for subset in subsets:
        missing = [doc["source"] for doc in evals if subset not in doc["ate"]]
        if missing:
            if args.subset == "both" and subset == "frames":
                continue
            raise DataError(f"no '{subset}' ATE in {', '.join(missing)}")
        tables.append(ate_table(evals, subset, args.alignment, args.mode, baselines))
    text = "\n\n".join(tables) + "\n"
    print(text, end="")
    if args.out:
        folder, name = args.out.rsplit("/", 1) if "/" in args.out else (".", args.out)
        Store(folder or "/").write_bytes(name, text.encode())
    return 0
