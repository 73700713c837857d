"""``gtsam-mamd run``: every agent, then the fusion, then the evaluation, in one command.

Layout of a run folder (a path or an fsspec URL)::

    OUT/agents/<seq>/   one submap per agent (gtsam_mamd.submap.format)
    OUT/fused/          the server's output, with eval.json, table.md and the plots
    OUT/run.json        how each agent ended, where it ran, and the fusion and evaluation summaries

An agent that fails or is killed is reported in ``run.json`` and in the printed summary; the
fusion still runs on every submap that was published (a dead agent's last partial submap with
``--publish-every``), and the server reports the submaps it could not use.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import PurePosixPath
from typing import Optional, Sequence

from gtsam_mamd.errors import ConfigError
from gtsam_mamd.pipeline.jobs import AgentJob, AgentOutcome, RunOptions
from gtsam_mamd.submap.format import MANIFEST
from gtsam_mamd.submap.store import Store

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
        lines = [o.describe() for o in self.outcomes]
        failed = [o for o in self.outcomes if not o.ok]
        if failed:
            lines.append(f"{len(failed)} of {len(self.outcomes)} agents failed; the fusion used what they published")
        return "\n".join(lines + [t for t in (self.fuse_summary, self.eval_table) if t])


def agent_jobs(seqs: Sequence[str], out: str, options: RunOptions, fmt: Optional[str] = None) -> list[AgentJob]:
    """One job per sequence; agent ids follow the order of ``seqs``, submaps go to ``OUT/agents/<name>``."""
    names = [PurePosixPath(str(s).rstrip("/")).name for s in seqs]
    if len(set(names)) != len(names):
        raise ConfigError(f"--seqs: sequence names must be distinct, got {', '.join(names)}")
    root = Store(out)
    return [AgentJob(seq=str(s), out=root.child(f"agents/{n}").url, agent_id=k, options=options, fmt=fmt)
            for k, (s, n) in enumerate(zip(seqs, names))]


def fuse_and_evaluate(outcomes: Sequence[AgentOutcome], out: str, options: RunOptions, shared_origin: bool = False,
                      evaluate: bool = True) -> dict:
    """The server step and the evaluation on the submaps the agents published (any that exist)."""
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.server.fuse import fuse

    cfg = options.load_config()
    prior = make_prior(cfg)
    fused = Store(out).child("fused").url
    published = [o.out for o in outcomes if Store(o.out).exists(MANIFEST)]
    if not published:
        return {"fused": None, "error": "no agent published a submap"}
    t0 = time.perf_counter()
    result = fuse(published, fused, prior, cfg, shared_origin=shared_origin)
    doc = {"fused": fused, "fuse_s": round(time.perf_counter() - t0, 3), "fuse_summary": result.summary}
    if evaluate:
        from gtsam_mamd.eval.run_eval import evaluate_run

        ev = evaluate_run(fused, data_root=options.data_root)
        doc["eval_table"] = ev.table
        doc["eval"] = ev.files
    return doc


def run_pipeline(seqs: Sequence[str], out: str, options: RunOptions, workers: Optional[int] = None,
                 ray_address: Optional[str] = None, shared_origin: bool = False, evaluate: bool = True,
                 fmt: Optional[str] = None, on_start=None) -> PipelineResult:
    """Run the agents (local process pool, or Ray tasks with ``ray_address``), fuse, evaluate.

    Args:
        seqs: sequences, one agent each, in agent-id order.
        out: run folder (path or fsspec URL; with Ray, one every node can reach).
        workers: parallel agents of the local pool (default: see ``plan_placement``).
        ray_address: Ray cluster address, or ``local`` for a Ray instance on this machine.
        shared_origin: fuse assuming all agents started in one known frame (``--shared-origin``).
        on_start: local pool only: called with (job, pid) as each agent process starts.
    """
    jobs = agent_jobs(seqs, out, options, fmt)
    t0 = time.perf_counter()
    if ray_address is None:
        from gtsam_mamd.pipeline.local import run_local

        outcomes = run_local(jobs, workers, on_start)
        agents_s = time.perf_counter() - t0
        server = fuse_and_evaluate(outcomes, out, options, shared_origin, evaluate)
    else:
        from gtsam_mamd.pipeline.ray_backend import run_ray

        outcomes, server = run_ray(jobs, ray_address, _FuseStep(out, options, shared_origin, evaluate))
        agents_s = None
    summary = {"seqs": list(map(str, seqs)), "backend": "ray" if ray_address else "local",
               "agents": [o.to_dict() for o in outcomes], "failed": [o.seq for o in outcomes if not o.ok],
               "agents_s": None if agents_s is None else round(agents_s, 3),
               "total_s": round(time.perf_counter() - t0, 3),
               **{k: v for k, v in server.items() if k != "eval_table"}}
    Store(out).write_bytes(RUN_FILE, json.dumps(summary, indent=2).encode())
    return PipelineResult(outcomes, server.get("fused"), summary, server.get("fuse_summary"), server.get("eval_table"))


@dataclass
class _FuseStep:
    """The server step as a picklable callable, for the Ray fusion task."""

    out: str
    options: RunOptions
    shared_origin: bool
    evaluate: bool

    def __call__(self, outcomes: list[AgentOutcome]) -> dict:
        return fuse_and_evaluate(outcomes, self.out, self.options, self.shared_origin, self.evaluate)
