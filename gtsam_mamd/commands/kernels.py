"""`gtsam-mamd kernels`: where the compiled kernels are cached, whether they are built, and building them."""

from __future__ import annotations

import argparse
import shutil

from gtsam_mamd.commands.options import add_command


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "kernels", cmd_kernels)
    p.add_argument("--compile", action="store_true",
                   help="build (or load) every kernel module now, one after the other, and print the time of each")
    p.add_argument("--clear", action="store_true",
                   help="delete the cached kernels of every numba version and CPU first")


def cmd_kernels(args: argparse.Namespace) -> int:
    """Show or build the compiled CPU kernels' cache (numba, the 'fast' extra).

    The compiled kernels are built once per install and CPU into a cache of the project's own
    ($GTSAM_MAMD_CACHE_DIR, default ~/.cache/gtsam-mamd), under an inter-process lock, so that any number of
    processes can start cold at once. Without options: show the cache and each module's state.
    """
    from factors import jit
    from gtsam_mamd import kernels

    root = jit.cache_root() / "kernels"
    if not jit.NUMBA_AVAILABLE:
        print("kernels: numba is not installed (pip install 'gtsam-mamd[fast]'); the torch kernels are used")
        return 0
    if args.clear and root.exists():
        shutil.rmtree(root)
        print(f"kernels: cleared {root}")
    print(f"kernels: cache {root / jit.compiler_key()}")
    if args.compile:
        failed = False
        for name, seconds in kernels.compile_all().items():
            failed |= seconds is None
            print(f"  {name:32s} " + ("FAILED (see the warning above; the torch kernels are used)"
                                      if seconds is None else f"ready in {seconds:.1f} s"))
        return 1 if failed else 0
    for name, files in kernels.sources().items():
        print(f"  {name:32s} {'built' if jit.is_warm(name, files) else 'not built (compiles on first use)'}")
    return 0
