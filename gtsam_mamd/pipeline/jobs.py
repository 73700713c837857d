"""What one agent run needs, as plain data that crosses process and machine boundaries.

A :class:`AgentJob` is built from the command line, sent to a worker (a local process or a Ray
task), and turned there into a config, a prior and a sequence. The worker answers with an
:class:`AgentOutcome`; an agent that fails reports its error instead of raising, so that one
agent never takes the others down. Torch is imported only inside the worker, after its device
placement (``CUDA_VISIBLE_DEVICES``, CPU threads) is set.
"""

from __future__ import annotations

import os
import time
import traceback
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Optional

if TYPE_CHECKING:
    from gtsam_mamd.config import Config

from gtsam_mamd import threads
from gtsam_mamd.viz.hooks import VizOptions


@dataclass
class RunOptions:
    """Options shared by every agent of a run: its configuration (the prior is its ``prior``
    section; the ``--prior`` ... ``--seed`` flags are ``overrides``, see
    :func:`gtsam_mamd.config.prior_overrides`), the data, the agents' start (a map to start in)
    and publishing."""

    config: Optional[str] = None
    overrides: tuple[str, ...] = ()
    calib: bool = False
    data_root: Optional[str] = None
    init_from_gt: bool = False
    publish_every: int = 0
    viz: VizOptions = field(default_factory=VizOptions)
    #: a fused map (path or fsspec URL) every agent starts in (``agent --map``) and the fusion joins
    map: Optional[str] = None

    def load_config(self) -> "Config":
        """The run configuration (raises ConfigError naming the file or override)."""
        from gtsam_mamd.config import load_config

        return load_config(self.config, self.overrides, calib=self.calib)

    @property
    def needs_gpu(self) -> bool:
        """Whether the prior runs a network, so that an agent should get a GPU when there is one."""
        return self.load_config().prior.name == "mast3r"


@dataclass
class AgentJob:
    """One agent: its sequence, where its submap goes, and its placement.

    Attributes:
        seq: registered sequence name or path (with ``fmt``).
        out: submap location (path or fsspec URL).
        agent_id: id in the fused map (the order of ``--seqs``).
        threads: CPU threads for torch in this worker.
        gpu: index of the GPU this worker may see, or None for the CPU.
    """

    seq: str
    out: str
    agent_id: int
    options: RunOptions = field(default_factory=RunOptions)
    fmt: Optional[str] = None
    threads: int = 1
    gpu: Optional[int] = None


@dataclass
class AgentOutcome:
    """How an agent run ended.

    Attributes:
        ok: the agent finished and published a complete submap.
        error: what went wrong (``ok`` False), one line.
        counts: the manifest's frame and keyframe counts (``ok`` True).
        fps: frames per second of the run.
        wall_s: seconds the worker spent on the job.
    """

    seq: str
    out: str
    agent_id: int
    ok: bool
    error: Optional[str] = None
    counts: dict = field(default_factory=dict)
    fps: Optional[float] = None
    wall_s: float = 0.0
    host: str = ""
    device: str = ""

    def to_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        """One line for the console."""
        if not self.ok:
            return f"agent {self.agent_id} {self.seq}: FAILED: {self.error}"
        return (f"agent {self.agent_id} {self.seq}: {self.counts.get('frames')} frames "
                f"({self.counts.get('lost')} lost), {self.counts.get('keyframes')} keyframes, "
                f"{self.counts.get('loop_edges')} loop edges, {self.fps} frames/s on {self.device}")


def viz_part(agent_id: int) -> str:
    """The name of an agent's part of the run's recording."""
    return f"agent-{agent_id}"


def place(job: AgentJob) -> None:
    """Apply the job's placement to this process (call before torch is first imported)."""
    if job.gpu is not None:
        os.environ["CUDA_VISIBLE_DEVICES"] = str(job.gpu)
    threads.limit(job.threads)


def run_agent_job(job: AgentJob) -> AgentOutcome:
    """Run one agent in this process and publish its submap; errors become the outcome."""
    place(job)
    import socket

    import torch

    from gtsam_mamd.agent.run import run_agent
    from gtsam_mamd.data.registry import resolve_sequence
    from gtsam_mamd.errors import MamdError
    from gtsam_mamd.prior import make_prior
    from gtsam_mamd.viz.hooks import open_viz

    torch.set_num_threads(job.threads)
    opts = job.options
    t0 = time.perf_counter()
    base = dict(seq=job.seq, out=job.out, agent_id=job.agent_id, host=socket.gethostname())
    try:
        cfg = opts.load_config()
        spec = resolve_sequence(job.seq, data_root=opts.data_root, fmt=job.fmt)
        prior = make_prior(cfg)
        in_map = None
        if opts.map is not None:
            from gtsam_mamd.pipeline.base_map import load_base_map

            in_map = load_base_map(opts.map, prior, cfg)
        with open_viz(opts.viz.part(viz_part(job.agent_id)), opts.data_root) as viz:
            run = run_agent(spec, job.out, prior, cfg, agent_id=job.agent_id, progress=False,
                            publish_every=opts.publish_every, init_from_gt=opts.init_from_gt, viz=viz, base=in_map)
    except MamdError as exc:
        return AgentOutcome(ok=False, error=str(exc), wall_s=time.perf_counter() - t0, **base)
    except Exception as exc:  # an agent's bug must not stop the fleet: report it with its location
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return AgentOutcome(ok=False, error=f"{type(exc).__name__}: {exc} ({where.filename}:{where.lineno})",
                            wall_s=time.perf_counter() - t0, **base)
    m = run.manifest
    return AgentOutcome(ok=True, counts=asdict(m.counts), fps=m.fps, wall_s=time.perf_counter() - t0,
                        device=str(prior.device), **base)
