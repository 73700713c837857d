"""How ``gtsam-mamd run`` grows with the number of agents: 2, 4, 8 and 16 synthetic agents.

For each fleet size: a synthetic room walked by N agents (small images, the ``simulated`` prior),
the agents in the local process pool (one per core), then the server's fusion in a process of its
own so that its peak memory is its own. Reports the wall time of the agents and of the fusion,
the fusion's stage split and peak memory, keyframes and edges, and the growth exponent of each
figure against N (log-log slope).

    python bench/scale.py [--quick]

``--keyframes N`` measures the server's memory against the keyframes it fuses instead, with and
without ``server.memory_budget``: ``--agents`` agents (16 at most, one synthetic scene) of N / agents
keyframes each, made straight from the scene's ground truth as bench/fuse.py makes them (no tracking;
64x48 images, one robust round of 10 LM iterations, so that the server is what runs), fused at
``--steps`` sizes up to N (the first agents of the fleet), each size twice, unbounded and with
``--budget`` MB, each fusion in a process of its own from a cold pair cache. For each: wall and CPU time
(the CPU time of the fusion's process, the fairer figure on a shared machine),
the fusion's peak resident memory (sampled every 50 ms) and its growth over the process before it
fused, the payload cache's peak bytes and decodes, and the matched pairs' bytes (the other state
that grows with the keyframes, not under the budget). ``--quick``: 4 agents, 48 keyframes.

    python bench/scale.py --keyframes 5000 [--agents 16] [--budget 64] [--steps 3] [--together] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402

SIZE = (128, 96)
OVERRIDES = ("dataset.img_size=128", "local_opt.pixel_stride=2")


#: The memory run (``--keyframes``): small images and one robust round, so that the server's state is measured.
MEMORY_SIZE = (64, 48)
MEMORY_OVERRIDES = ("dataset.img_size=64", "local_opt.pixel_stride=2", "server.k_intra=1", "server.k_inter=2",
                    "server.robust_iters=1", "server.max_iters=10")
MB = 1e6


def resident_mb() -> float:
    """This process's resident memory now, MB (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / MB


class ResidentPeak:
    """The largest resident memory sampled every ``period`` seconds while the ``with`` block runs."""

    def __init__(self, period: float = 0.05):
        self.period, self.peak = period, 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, resident_mb())
            self._stop.wait(self.period)

    def __enter__(self) -> "ResidentPeak":
        self.peak = resident_mb()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, resident_mb())


def fuse_child(out: str, urls: list[str], overrides: tuple[str, ...] = OVERRIDES) -> dict:
    """The server's fusion in this (child) process; returns its figures (resident memory: before the
    fusion, its sampled peak, and the process's high-water mark, imports included)."""
    import torch

    from gtsam_mamd.config import load_config
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.fuse import fuse
    from gtsam_mamd.server.loops import PairCache

    torch.set_num_threads(1)
    prior, cfg = make_prior("simulated", device="cpu"), load_config(overrides=overrides)
    before = resident_mb()
    t0, cpu0 = time.perf_counter(), time.process_time()
    pairs = PairCache()
    with ResidentPeak() as rss:
        res = fuse(urls, out, prior, cfg, cache=pairs)
    c = res.report["counts"]
    return {"fuse_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0,
            "timings": res.report["timings"], "keyframes": c["keyframes"],
            "graph_edges": c["graph_edges"], "candidates": c["candidates"],
            "components": len(res.report["components"]),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3,
            "rss_before_mb": before, "rss_fusion_peak_mb": rss.peak,
            "payload_cache": res.report["payload_cache"], "pair_cache_mb": pairs.nbytes / MB}


def start_child(out: Path, urls: list[str], overrides: tuple[str, ...]) -> subprocess.Popen:
    """:func:`fuse_child` started in a fresh process (its peak memory is its own)."""
    return subprocess.Popen([sys.executable, __file__, "--fuse-child", str(out), *urls,
                             *[a for o in overrides for a in ("--override", o)]],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish_child(proc: subprocess.Popen, n: int) -> dict:
    """The figures of a :func:`start_child` process fusing ``n`` submaps, once it ends."""
    out, err = proc.communicate()
    if proc.returncode != 0:
        sys.exit(f"fusion of {n} submaps failed:\n{err[-3000:]}")
    return json.loads(out.strip().splitlines()[-1])


def child(out: Path, urls: list[str], overrides: tuple[str, ...]) -> dict:
    """:func:`fuse_child` in a fresh process, waited for."""
    return finish_child(start_child(out, urls, overrides), len(urls))


def one_fleet(n: int, frames: int, tmp: Path) -> dict:
    """``n`` agents of ``frames`` frames run side by side (the local pool), then fused in a fresh process."""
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
    fused = child(tmp / f"run{n}" / "fused", [j.out for j in jobs], OVERRIDES)
    return {"agents": n, "agents_s": agents_s, "run_s": agents_s + fused["fuse_s"], **fused}


def memory_run(total: int, agents: int, budget_mb: float, steps: int, tmp: Path, together: bool = False) -> dict:
    """Peak server memory against keyframes fused, unbounded and with the budget (see the docstring);
    with ``together`` the two fusions of a size run at once (their CPU times and memory stay their own)."""
    from bench.fuse import make_submap
    from gtsam_mamd.config import load_config
    from gtsam_mamd.data.synth import generate_scene
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.submap.writer import write_submap

    per_agent = max(2, total // agents)
    cfg = load_config(overrides=MEMORY_OVERRIDES)
    prior = make_prior("simulated", device="cpu")
    t0 = time.perf_counter()
    scene = generate_scene(tmp / "scene", scene="mem", agents=agents, frames=2 * per_agent, size=MEMORY_SIZE, seed=0)
    rng = np.random.default_rng(0)
    urls = []
    for a in range(agents):
        url = str(tmp / "submaps" / f"agent{a + 1}")
        write_submap(url, make_submap(scene / f"mem_part{a + 1}", f"agent{a + 1}", a, prior, cfg, rng))
        urls.append(url)
    make_s = time.perf_counter() - t0
    print(f"  {agents} submaps of {per_agent} keyframes made in {make_s:.0f} s", file=sys.stderr)
    sizes = sorted({max(1, round(agents * (k + 1) / steps)) for k in range(steps)})
    rows = []
    for n in sizes:
        row = {"agents": n}
        settings = (("unbounded", ()), ("budget", (f"server.memory_budget={budget_mb}",)))
        started = {label: start_child(tmp / f"fused{n}_{label}", urls[:n], MEMORY_OVERRIDES + extra)
                   for label, extra in settings} if together else {}
        for label, extra in settings:
            r = (finish_child(started[label], n) if together
                 else child(tmp / f"fused{n}_{label}", urls[:n], MEMORY_OVERRIDES + extra))
            row["keyframes"] = r["keyframes"]
            row[label] = {"fuse_s": r["fuse_s"], "cpu_s": r["cpu_s"], "rss_mb": r["rss_fusion_peak_mb"],
                          "rss_growth_mb": r["rss_fusion_peak_mb"] - r["rss_before_mb"], "edges_s": r["timings"]["edges"],
                          "graph_s": r["timings"]["graph"], "graph_edges": r["graph_edges"],
                          "payload_peak_mb": r["payload_cache"]["peak_bytes"] / MB,
                          "decoded": r["payload_cache"]["decoded"], "max_decodes": r["payload_cache"]["max_decodes"],
                          "pair_cache_mb": r["pair_cache_mb"]}
            print(f"  {row['keyframes']} keyframes, {label}: {json.dumps(row[label])}", file=sys.stderr)
        rows.append(row)
    return {"agents": agents, "keyframes_per_agent": per_agent, "budget_mb": budget_mb, "make_s": make_s,
            "rows": rows}


def print_memory(run: dict) -> dict:
    """The memory run's table; returns its headline figures."""
    print(f"\n{run['agents']} agents x {run['keyframes_per_agent']} keyframes at {MEMORY_SIZE[0]}x{MEMORY_SIZE[1]}, "
          f"simulated prior, submaps from ground truth (made in {run['make_s']:.0f} s); budget {run['budget_mb']} MB")
    print("RSS: the fusion's sampled peak resident memory (+ its growth over the process before fusing); payload:"
          " the payload cache's peak; pairs: the matched pairs held (not under the budget)")
    print(f"{'KF':>5} {'edges':>6} {'pairs MB':>8} | {'CPU s':>7} {'RSS MB':>12} {'payload MB':>10} | "
          f"{'CPU s':>7} {'RSS MB':>12} {'payload MB':>10} {'decodes':>8} {'max/KF':>6}")
    print(f"{'':>21} | {'unbounded':^32} | {'with the budget':^48}")
    for r in run["rows"]:
        u, b = r["unbounded"], r["budget"]
        print(f"{r['keyframes']:>5} {u['graph_edges']:>6} {u['pair_cache_mb']:>8.1f} | {u['cpu_s']:>7.1f} "
              f"{u['rss_mb']:>6.0f} (+{u['rss_growth_mb']:>3.0f}) {u['payload_peak_mb']:>10.1f} | {b['cpu_s']:>7.1f} "
              f"{b['rss_mb']:>6.0f} (+{b['rss_growth_mb']:>3.0f}) {b['payload_peak_mb']:>10.1f} {b['decoded']:>8} "
              f"{b['max_decodes']:>6}")
    kf = [r["keyframes"] for r in run["rows"]]
    last = run["rows"][-1]
    head: dict = {"keyframes": kf, "budget_mb": run["budget_mb"]}
    for label in ("unbounded", "budget"):
        rows = [r[label] for r in run["rows"]]
        head[label] = {"rss_mb": [round(x["rss_mb"]) for x in rows], "rss_growth_mb": [round(x["rss_growth_mb"]) for x in rows],
                       "payload_mb": [round(x["payload_peak_mb"], 1) for x in rows],
                       "fuse_s": [round(x["fuse_s"], 1) for x in rows], "cpu_s": [round(x["cpu_s"], 1) for x in rows]}
        if len(kf) > 1:
            head[label]["rss_mb_per_1000_kf"] = round(1000 * float(np.polyfit(kf, [x["rss_mb"] for x in rows], 1)[0]), 1)
            head[label]["cpu_s_growth"] = round(slope(kf, [x["cpu_s"] for x in rows]), 2)
    head["pair_cache_mb"] = [round(r["unbounded"]["pair_cache_mb"], 1) for r in run["rows"]]
    head["cpu_ratio_budget"] = round(last["budget"]["cpu_s"] / last["unbounded"]["cpu_s"], 2)
    if len(kf) > 1:
        print("growth per 1000 keyframes: RSS unbounded {} MB, with the budget {} MB; fusion CPU time exponent unbounded "
              "{}, with the budget {}".format(head["unbounded"]["rss_mb_per_1000_kf"], head["budget"]["rss_mb_per_1000_kf"],
                                               head["unbounded"]["cpu_s_growth"], head["budget"]["cpu_s_growth"]))
    return head


def slope(x: list[float], y: list[float]) -> float:
    """Least-squares slope of log y against log x: the growth exponent."""
    return float(np.polyfit(np.log(x), np.log(np.maximum(y, 1e-9)), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="2 and 4 agents, 24 frames each; with --keyframes: 4 agents x 12 keyframes")
    ap.add_argument("--keyframes", type=int, help="the memory run instead: this many keyframes in all")
    ap.add_argument("--agents", type=int, default=16, help="agents of the memory run (1 to 16)")
    ap.add_argument("--budget", type=float, default=64.0, help="server.memory_budget of the memory run, MB")
    ap.add_argument("--steps", type=int, default=3, help="fleet sizes of the memory run, up to all its agents")
    ap.add_argument("--together", action="store_true",
                    help="the memory run's two fusions of a size at once (wall time shared, CPU time and memory their own)")
    ap.add_argument("--fuse-child", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--override", action="append", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.fuse_child:
        overrides = OVERRIDES if args.override is None else tuple(args.override)
        print(json.dumps(fuse_child(args.fuse_child[0], args.fuse_child[1:], overrides)))
        return
    print_machine()
    if args.keyframes is not None:
        total, agents, steps = (48, 4, 2) if args.quick else (args.keyframes, min(16, args.agents), args.steps)
        with tempfile.TemporaryDirectory() as tmp:
            run = memory_run(total, agents, args.budget, steps, Path(tmp), args.together)
        print(json.dumps({"memory": print_memory(run)}))
        return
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
