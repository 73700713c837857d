"""The whole configuration of one run (:class:`Config`), one field per section."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

from gtsam_mamd.config.dataset import DatasetConfig
from gtsam_mamd.config.fields import merge
from gtsam_mamd.config.frontend import MatchingConfig, RelocConfig, TrackingConfig
from gtsam_mamd.config.graph import LocalOptConfig
from gtsam_mamd.config.prior import PriorConfig
from gtsam_mamd.config.retrieval import RetrievalConfig
from gtsam_mamd.config.server import ServerConfig


@dataclass
class KernelsConfig:
    """Which implementation runs the dense loops (matching, refinement, tracking IRLS)."""

    #: ``auto``: the compiled CPU kernels (numba, the ``fast`` extra) on CPU tensors when numba
    #: is installed, torch otherwise; ``torch``: always the torch reference.
    backend: str = "auto"


@dataclass
class Config:
    """The resolved configuration of one run; written into every manifest."""

    use_calib: bool = False
    #: Fix the scale (SE(3) tracking, unit-scale keyframes); None: when the prior is metric
    #: (``PointmapPrior.capabilities.metric``, e.g. the rgbd prior's depth in metres).
    fix_scale: Optional[bool] = None
    prior: PriorConfig = field(default_factory=PriorConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    local_opt: LocalOptConfig = field(default_factory=LocalOptConfig)
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    reloc: RelocConfig = field(default_factory=RelocConfig)
    server: ServerConfig = field(default_factory=ServerConfig)
    kernels: KernelsConfig = field(default_factory=KernelsConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "config", recorded: bool = False) -> "Config":
        """The configuration that :meth:`to_dict` wrote (missing keys keep their defaults).

        Args:
            recorded: the mapping was written by a run (a manifest's ``config``), possibly by an
                earlier version: its :data:`~gtsam_mamd.config.fields.RETIRED_KEYS` are dropped instead of refused.

        Raises:
            ConfigError: an unknown key or a bad value, named with ``where``.
        """
        return merge(cls(), data, where, recorded=recorded)
