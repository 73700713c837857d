"""Typed configuration: YAML files in ``configs/`` mirrored by dataclasses, one per section.

One module per group of sections: :mod:`.dataset`, :mod:`.frontend` (``matching``, ``tracking``,
``reloc``), :mod:`.graph` (``local_opt``), :mod:`.retrieval`, :mod:`.server`, :mod:`.prior`, and
:mod:`.run` (:class:`Config`, all of them, and ``kernels``). :mod:`.loader` reads the files and
applies the overrides; :mod:`.fields` writes a mapping into a section with the checks.

A YAML file may name a parent with ``inherit: base.yaml``, resolved relative to the file, else
among the packaged configurations (``gtsam_mamd.CONFIG_DIR``), so that a user's own file can
inherit ``base.yaml`` or ``calib.yaml`` of an installed package.
Overrides are dotted keys, ``tracking.huber=2.0``. Unknown sections or keys are errors that
name the file and the key, so that a typo never silently falls back to a default. ``Literal``
fields are checked when they are loaded. :meth:`Config.from_dict` rebuilds a configuration from
its :meth:`Config.to_dict` (a manifest's ``config``) with the same checks.
"""

from gtsam_mamd import CONFIG_DIR
from gtsam_mamd.config.dataset import DatasetConfig, Resize
from gtsam_mamd.config.fields import RETIRED_KEYS
from gtsam_mamd.config.frontend import FilteringMode, KeyframeRule, MatchingConfig, RelocConfig, TrackingConfig
from gtsam_mamd.config.graph import LocalOptConfig, WindowLoops
from gtsam_mamd.config.loader import apply_overrides, load_config, parse_override, prior_overrides
from gtsam_mamd.config.prior import (FAR_DEPTH, DenseAlignParams, DepthNoise, PriorConfig, PriorName, Precision,
                                     RegistrationParams, RGBDConfig, SimulatedNoise)
from gtsam_mamd.config.retrieval import RETRIEVAL_METHOD, RetrievalConfig, RetrievalIndexConfig
from gtsam_mamd.config.run import Config, KernelsConfig
from gtsam_mamd.config.server import ServerConfig

__all__ = ["CONFIG_DIR", "Config", "DatasetConfig", "DenseAlignParams", "DepthNoise", "FAR_DEPTH", "FilteringMode",
           "KernelsConfig", "KeyframeRule", "LocalOptConfig", "MatchingConfig", "Precision", "PriorConfig", "PriorName",
           "RETIRED_KEYS", "RETRIEVAL_METHOD", "RGBDConfig", "RegistrationParams", "RelocConfig", "Resize",
           "RetrievalConfig", "RetrievalIndexConfig", "ServerConfig", "SimulatedNoise", "TrackingConfig",
           "WindowLoops", "apply_overrides", "load_config", "parse_override", "prior_overrides"]
