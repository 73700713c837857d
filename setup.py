"""Package layout for setuptools (everything else is in pyproject.toml).

The repository keeps its YAML configurations in the top-level ``configs/`` folder; the wheel
ships them inside the package as ``gtsam_mamd/configs/`` (found with ``importlib.resources``,
see ``gtsam_mamd.CONFIG_DIR``), through this package-dir mapping. The ``factors`` package is a
distribution of its own (``factors/pyproject.toml``, gtsam-dense-factors), a dependency.
"""

from setuptools import find_packages, setup

setup(packages=find_packages(include=["gtsam_mamd*", "retrieval*"]) + ["gtsam_mamd.configs"],
      package_dir={"gtsam_mamd.configs": "configs"})
