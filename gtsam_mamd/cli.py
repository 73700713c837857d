"""The ``gtsam-mamd`` command line: argument parsing and error reporting, one function per command."""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Callable, Optional, Sequence

from gtsam_mamd import __version__, threads
from gtsam_mamd.errors import MamdError

Command = Callable[[argparse.Namespace], int]


#: The command modules of :mod:`gtsam_mamd.commands`, in ``--help`` order; each has
#: ``register(subparsers)``, which sets the parser's ``func``.
COMMANDS = ("agent", "fuse", "run", "eval", "demo", "synth", "view", "export", "kernels")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gtsam-mamd",
        description="Multi-agent monocular dense SLAM with 3D reconstruction priors, on GTSAM.")
    parser.add_argument("--version", action="version", version=f"gtsam-mamd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"gtsam_mamd.commands.{name}").register(sub)
    return parser


def _size_thread_pools(argv: Optional[Sequence[str]]) -> None:
    """Size the compute pools (:mod:`gtsam_mamd.threads`) from ``--threads`` before the commands'
    modules import torch; a malformed value is left for the full parser to report."""
    threads.passive_wait()
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--threads", default=None)
    known, _ = pre.parse_known_args(argv)
    if known.threads is not None:
        try:
            threads.limit(threads.count(known.threads))
        except ValueError:
            pass


def main(argv: Optional[Sequence[str]] = None) -> int:
    if hasattr(sys.stdout, "reconfigure"):  # summaries reach a pipe or log file line by line, as they happen
        sys.stdout.reconfigure(line_buffering=True)
    _size_thread_pools(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Optional[Command] = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 0
    try:
        return int(func(args) or 0)
    except MamdError as exc:
        print(f"gtsam-mamd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gtsam-mamd {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
