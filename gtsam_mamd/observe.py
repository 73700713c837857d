"""The events a run emits for whoever watches it, and the observer that ignores them.

The agent (:func:`gtsam_mamd.agent.run.run_agent`), the server's callers and the pipeline take an
:class:`Observer` and call its hooks; the default does nothing, so a run without ``--viz`` costs
nothing and needs no extra package. :mod:`gtsam_mamd.viz` implements the hooks with rerun; it sits
above the agent and the server, which never import it.
"""

from __future__ import annotations


class Observer:
    """The hooks, doing nothing (``enabled`` is False). See :class:`gtsam_mamd.viz.logger.RerunViz`."""

    enabled = False

    def agent_frame(self, name: str, slam, frame, record) -> None:
        """After the agent ``name``'s ``slam`` (an :class:`~gtsam_mamd.agent.slam.AgentSLAM`) processed
        ``frame`` (network resolution) into ``record``."""

    def agent_done(self, name: str, slam, sequence) -> None:
        """After the agent's last frame; ``sequence`` gives the ground truth when it has one."""

    def fused(self, fused_url: str, round_index: int = 0) -> None:
        """After the server wrote a fused folder (round ``round_index`` of ``fuse --watch``)."""

    def close(self) -> None:
        """Flush and finish what was observed (a recording is renamed into place)."""

    def __enter__(self) -> "Observer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
