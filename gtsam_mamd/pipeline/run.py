"""``gtsam-mamd run``: every agent, then the fusion, then the evaluation, in one command.

Layout of a run folder (a path or an fsspec URL)::

    OUT/agents/<seq>/   one submap per agent (gtsam_mamd.submap.format)
    OUT/fused/          the server's output, with eval.json, table.md and the plots
    OUT/run.json        how each agent ended, where it ran, and the fusion and evaluation summaries

An agent that fails or is killed is reported in ``run.json`` and in the printed summary; the
fusion still runs on every submap that was published (a dead agent's last partial submap with
``--publish-every``), and the server reports the submaps it could not use.

With a map (``RunOptions.map``, ``run --map FUSED``) every agent starts in it (``agent --map``) and
the fusion joins it (``fuse --map``): ``OUT/fused`` is a new map naming FUSED as its parent, and
FUSED, verified once before any agent starts, is never written.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import PurePosixPath
from typing import Callable, Optional, Sequence

from gtsam_mamd.errors import ConfigError
from gtsam_mamd.pipeline.jobs import AgentJob, AgentOutcome, RunOptions, viz_part
from gtsam_mamd.submap.format import MANIFEST
from gtsam_mamd.submap.store import Store
from gtsam_mamd.viz.hooks import merge_parts, open_viz

RUN_FILE = "run.json"


@dataclass
class PipelineResult:
    """What :func:`run_pipeline` did."""

    outcomes: list[AgentOutcome]
    fused: Optional[str]
    summary: dict = field(default_factory=dict)
    fuse_summary: Optional[str] = None
    eval_table: Optional[str] = None

    def report(self) -> str:
        """The console report: one line per agent, the server's summary, the evaluation table."""
        lines = [o.describe() for o in self.outcomes] + _failures(self.outcomes)
        return "\n".join(lines + [t for t in (self.fuse_summary, self.eval_table) if t])


def _failures(outcomes: Sequence[AgentOutcome]) -> list[str]:
    """The line on failed agents, if any."""
    failed = [o for o in outcomes if not o.ok]
    if not failed:
        return []
    return [f"{len(failed)} of {len(outcomes)} agents failed; the fusion used what they published"]


def agent_jobs(seqs: Sequence[str], out: str, options: RunOptions, fmt: Optional[str] = None) -> list[AgentJob]:
    """One job per sequence; agent ids follow the order of ``seqs``, submaps go to ``OUT/agents/<name>``."""
    names = [PurePosixPath(str(s).rstrip("/")).name for s in seqs]
    if len(set(names)) != len(names):
        raise ConfigError(f"--seqs: sequence names must be distinct, got {', '.join(names)}")
    root = Store(out)
    return [AgentJob(seq=str(s), out=root.child(f"agents/{n}").url, agent_id=k, options=options, fmt=fmt)
            for k, (s, n) in enumerate(zip(seqs, names))]


def fuse_and_evaluate(outcomes: Sequence[AgentOutcome], out: str, options: RunOptions, shared_origin: bool = False,
                      evaluate: bool = True, edge_ray: Optional[str] = None,
                      log: Optional[Callable[[str], None]] = None, map_fixed: Optional[bool] = None) -> dict:
    """The server step and the evaluation on the submaps the agents published (any that exist);
    ``edge_ray``: a Ray address for the edge tasks (``server.edge_ray``). ``log`` is called with the
    server's summary as soon as the fusion ends, then with the table. With ``options.map`` the
    fusion joins that map (``fuse --map``; ``map_fixed`` as ``--map-fixed`` / ``--map-refine``)."""
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.fuse import fuse
    from gtsam_mamd.server.join import Join

    cfg = options.load_config()
    if edge_ray is not None:
        cfg.server.edge_ray = edge_ray
    prior = make_prior(cfg)
    fused = Store(out).child("fused").url
    published = [o.out for o in outcomes if Store(o.out).exists(MANIFEST)]
    if not published:
        return {"fused": None, "error": "no agent published a submap"}
    t0 = time.perf_counter()
    join = None if options.map is None else Join(options.map, map_fixed=map_fixed)
    result = fuse(published, fused, prior, cfg, shared_origin=shared_origin, join=join)
    with open_viz(options.viz.part("server"), options.data_root) as viz:
        viz.fused(fused)
    doc = {"fused": fused, "fuse_s": round(time.perf_counter() - t0, 3), "fuse_summary": result.summary}
    if log is not None:
        log(result.summary)
    if evaluate:
        from gtsam_mamd.eval.run_eval import evaluate_run

        ev = evaluate_run(fused, data_root=options.data_root)
        doc["eval_table"] = ev.table
        doc["eval"] = ev.files
        if log is not None:
            log(ev.table)
    return doc


def run_pipeline(seqs: Sequence[str], out: str, options: RunOptions, workers: Optional[int] = None,
                 ray_address: Optional[str] = None, shared_origin: bool = False, evaluate: bool = True,
                 fmt: Optional[str] = None, on_start=None, log: Optional[Callable[[str], None]] = None,
                 map_fixed: Optional[bool] = None) -> PipelineResult:
    """Run the agents (local process pool, or Ray tasks with ``ray_address``), fuse, evaluate.

    Args:
        seqs: sequences, one agent each, in agent-id order.
        out: run folder (path or fsspec URL; with Ray, one every node can reach).
        workers: parallel agents of the local pool (default: see ``plan_placement``).
        ray_address: Ray cluster address, or ``local`` for a Ray instance on this machine.
        shared_origin: fuse assuming all agents started in one known frame (``--shared-origin``).
        on_start: local pool only: called with (job, pid) as each agent process starts.
        log: called with the lines of :meth:`PipelineResult.report` as they become known: each
            agent's line when it ends (with Ray: when all have), the server's summary, the table.
        map_fixed: with ``options.map``: hold the map's keyframes fixed (None: when it is final).
    """
    jobs = agent_jobs(seqs, out, options, fmt)
    if options.map is not None:  # a missing or changed map fails here, naming its file, not in every agent
        from gtsam_mamd.server.map_state import open_map

        open_map(options.map)
    if options.viz.enabled:  # the viewer's layout has a camera tab per agent
        options = replace(options, viz=replace(options.viz, agents=tuple(PurePosixPath(j.out).name for j in jobs)))
        for job in jobs:
            job.options = options
    t0 = time.perf_counter()
    if ray_address is None:
        from gtsam_mamd.pipeline.local import run_local

        outcomes = run_local(jobs, workers, on_start, None if log is None else lambda o: log(o.describe()))
        agents_s = time.perf_counter() - t0
        for line in _failures(outcomes) if log is not None else ():
            log(line)
        server = fuse_and_evaluate(outcomes, out, options, shared_origin, evaluate, log=log, map_fixed=map_fixed)
    else:
        from gtsam_mamd.pipeline.ray_backend import run_ray

        outcomes, server = run_ray(jobs, ray_address, _FuseStep(out, options, shared_origin, evaluate, map_fixed))
        agents_s = None
    summary = {"seqs": list(map(str, seqs)), "backend": "ray" if ray_address else "local",
               "agents": [o.to_dict() for o in outcomes], "failed": [o.seq for o in outcomes if not o.ok],
               "agents_s": None if agents_s is None else round(agents_s, 3),
               "total_s": round(time.perf_counter() - t0, 3),
               **{k: v for k, v in server.items() if k != "eval_table"}}
    recording = merge_parts(options.viz, [viz_part(j.agent_id) for j in jobs] + ["server"])
    if recording:
        summary["recording"] = recording
    Store(out).write_bytes(RUN_FILE, json.dumps(summary, indent=2).encode())
    result = PipelineResult(outcomes, server.get("fused"), summary, server.get("fuse_summary"), server.get("eval_table"))
    if log is not None and ray_address is not None:  # the Ray backend returns everything at the end
        log(result.report())
    return result


@dataclass
class _FuseStep:
    """The server step as a picklable callable, for the Ray fusion task."""

    out: str
    options: RunOptions
    shared_origin: bool
    evaluate: bool
    map_fixed: Optional[bool] = None

    def __call__(self, outcomes: list[AgentOutcome]) -> dict:
        # on a Ray worker: the edges become tasks of the same cluster
        return fuse_and_evaluate(outcomes, self.out, self.options, self.shared_origin, self.evaluate, edge_ray="auto",
                                 map_fixed=self.map_fixed)
