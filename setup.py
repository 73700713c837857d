"""Package layout for setuptools (everything else is in pyproject.toml).

The repository keeps its YAML configurations in the top-level ``configs/`` folder; the wheel
ships them inside the package as ``gtsam_mamd/configs/`` (found with ``importlib.resources``,
see ``gtsam_mamd.CONFIG_DIR``), through this package-dir mapping.
"""

from setuptools import find_packages, setup

setup(packages=find_packages(include=["gtsam_mamd*", "factors*", "retrieval*"]) + ["gtsam_mamd.configs"],
      package_dir={"gtsam_mamd.configs": "configs"})
