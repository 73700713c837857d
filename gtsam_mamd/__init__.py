"""gtsam-mamd: multi-agent monocular dense SLAM with 3D reconstruction priors on GTSAM."""

from importlib import resources
from pathlib import Path

__version__ = "0.1.0"

#: The folder above the package: the repository root in a checkout (editable install or
#: ``PYTHONPATH``), ``site-packages`` in an installed wheel.
REPO_ROOT = Path(__file__).resolve().parent.parent


def _config_dir() -> Path:
    """The YAML configurations: ``gtsam_mamd/configs`` in a wheel (package data, see ``setup.py``),
    else the checkout's top-level ``configs/``."""
    packaged = resources.files(__name__) / "configs"
    if packaged.is_dir():
        return Path(str(packaged))
    return REPO_ROOT / "configs"


#: Folder of ``base.yaml``, ``calib.yaml``, ``sequences.yaml`` and ``baselines.yaml``.
CONFIG_DIR = _config_dir()
