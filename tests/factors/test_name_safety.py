"""``gtsam_mamd.factors`` / ``gtsam_mamd.retrieval`` work when a user's own modules shadow ours."""

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def run_in(cwd: Path, code: str) -> str:
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_shadowed_top_level_names(tmp_path):
    (tmp_path / "factors.py").write_text("USER = 'factors'\n")
    (tmp_path / "retrieval.py").write_text("USER = 'retrieval'\n")
    out = run_in(tmp_path, (
        "import factors, retrieval\n"
        "assert factors.USER == 'factors' and retrieval.USER == 'retrieval'\n"
        "from gtsam_mamd.factors import RayFactor, sim3\n"
        "from gtsam_mamd.retrieval import KeyframeIndex\n"
        "import gtsam_mamd.factors.sim3 as s\n"
        "assert s is sim3 and factors.USER == 'factors'\n"
        "f = RayFactor(1, 2, [[0, 0, 1.0]], [[0, 0, 1.0]])\n"
        "print(type(f).__name__, KeyframeIndex.__name__)\n"))
    assert out.split() == ["RayFactor", "KeyframeIndex"]


def test_alias_is_the_same_package_when_not_shadowed(tmp_path):
    out = run_in(tmp_path, (
        "import factors, retrieval, gtsam_mamd.factors as f, gtsam_mamd.retrieval as r\n"
        "import gtsam_mamd.factors.ray_factor as rf\n"
        "print(f is factors, r is retrieval, rf is factors.ray_factor)\n"))
    assert out.split() == ["True", "True", "True"]
