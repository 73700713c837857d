"""How ``gtsam-mamd run`` grows with the number of agents: 2, 4, 8 and 16 synthetic agents.

For each fleet size: a synthetic room walked by N agents (small images, the ``simulated`` prior),
the agents in the local process pool (one per core), then the server's fusion in a process of its
own so that its peak memory is its own. Reports the wall time of the agents and of the fusion,
the fusion's stage split and peak memory, keyframes and edges, and the growth exponent of each
figure against N (log-log slope).

    python bench/scale.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402

SIZE = (128, 96)
OVERRIDES = ("dataset.img_size=128", "local_opt.pixel_stride=2")


def fuse_child(out: str, urls: list[str]) -> dict:
    """The server's fusion in this (child) process; returns its figures."""
    import torch

    from gtsam_mamd.config import load_config
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.fuse import fuse

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    res = fuse(urls, out, make_prior("simulated", device="cpu"), load_config(overrides=OVERRIDES))
    c = res.report["counts"]
    return {"fuse_s": time.perf_counter() - t0, "timings": res.report["timings"], "keyframes": c["keyframes"],
            "graph_edges": c["graph_edges"], "candidates": c["candidates"],
            "components": len(res.report["components"]),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3}


def one_fleet(n: int, frames: int, tmp: Path) -> dict:
    from gtsam_mamd.config import prior_overrides
    from gtsam_mamd.data.synth import generate_scene
    from gtsam_mamd.pipeline.jobs import RunOptions
    from gtsam_mamd.pipeline.local import run_local
    from gtsam_mamd.pipeline.run import agent_jobs

    scene = generate_scene(tmp / "SynthMultiagent", scene=f"scale{n}", agents=n, frames=frames, size=SIZE, seed=0)
    seqs = [str(scene / f"scale{n}_part{k}") for k in range(1, n + 1)]
    jobs = agent_jobs(seqs, str(tmp / f"run{n}"), RunOptions(overrides=OVERRIDES + prior_overrides("simulated")),
                      fmt="replica_multiagent")
    t0 = time.perf_counter()
    outcomes = run_local(jobs)
    agents_s = time.perf_counter() - t0
    failed = [o.error for o in outcomes if not o.ok]
    if failed:
        sys.exit(f"{n} agents: {len(failed)} failed: {failed[0]}")
    proc = subprocess.run([sys.executable, __file__, "--fuse-child", str(tmp / f"run{n}" / "fused"),
                           *[j.out for j in jobs]], capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"fusion of {n} agents failed:\n{proc.stderr[-3000:]}")
    fused = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"agents": n, "agents_s": agents_s, "run_s": agents_s + fused["fuse_s"], **fused}


def slope(x: list[float], y: list[float]) -> float:
    """Least-squares slope of log y against log x: the growth exponent."""
    return float(np.polyfit(np.log(x), np.log(np.maximum(y, 1e-9)), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 and 4 agents, 24 frames each")
    ap.add_argument("--fuse-child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.fuse_child:
        print(json.dumps(fuse_child(args.fuse_child[0], args.fuse_child[1:])))
        return
    print_machine()
    fleet, frames = ([2, 4], 24) if args.quick else ([2, 4, 8, 16], 40)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in fleet:
            rows.append(one_fleet(n, frames, Path(tmp)))
            r = rows[-1]
            print(f"  {n:>2} agents done: run {r['run_s']:.1f} s", file=sys.stderr)
    print(f"\n{frames} frames per agent at {SIZE[0]}x{SIZE[1]}, simulated prior, local pool")
    print(f"{'agents':>6} {'KF':>5} {'edges':>6} {'agents s':>9} {'fuse s':>7} {'edges s':>8} {'graph s':>8} "
          f"{'server MB':>9} {'run s':>7}")
    for r in rows:
        t = r["timings"]
        print(f"{r['agents']:>6} {r['keyframes']:>5} {r['graph_edges']:>6} {r['agents_s']:>9.1f} {r['fuse_s']:>7.1f} "
              f"{t.get('edges', 0):>8.1f} {t.get('graph', 0):>8.1f} {r['peak_rss_mb']:>9.0f} {r['run_s']:>7.1f}")
    n = [r["agents"] for r in rows]
    growth = {k: round(slope(n, [r[k] if k in r else r["timings"].get(k, 0) for r in rows]), 2)
              for k in ("agents_s", "fuse_s", "edges", "graph", "peak_rss_mb", "graph_edges")}
    print("growth exponents vs agents (1 = linear): " + ", ".join(f"{k} {v}" for k, v in growth.items()))
    print(json.dumps({"frames_per_agent": frames, "fleet": n, "growth": growth,
                      "rows": [{k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()
                                if k != "timings"} for r in rows]}))


if __name__ == "__main__":
    main()
