"""Each script in examples/ runs (small sizes) and reaches its documented result."""

import importlib
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture
def example(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))

    def load(name):
        sys.modules.pop(name, None)
        return importlib.import_module(name)
    return load


def test_two_view_sim3(example, capsys):
    out = example("two_view_sim3").main(["--matches", "1500"])
    assert "RayFactor(keys=[1, 2]" in capsys.readouterr().out
    assert out["ray_error"] < 0.03 and out["pixel_error"] < 5e-3, out


def test_loop_closure_gnc(example):
    out = example("loop_closure_gnc").main(["--matches", "300"])
    assert list(out["weights"][-6:].round()) == [1, 1, 1, 0, 0, 0], out["weights"]
    assert out["gnc_error"] < 0.1 * out["plain_error"], out


def test_loop_closure_isam2(example):
    out = example("loop_closure_isam2").main(["--matches", "400"])
    assert out["tuned_error"] < 2 * out["lm_error"] < out["default_error"] / 2, out
    assert abs(out["tuned_gap"]) < 1e-8 < 1e-4 < out["default_gap"], out  # factors.isam2_params() reach LM's cost


def test_odometry_imu_loops_at_the_default_weight(example):
    out = example("odometry_imu_loops").main(["--matches", "1000"])
    assert list(out["loop_weights"].round()) == [1, 1, 1, 1, 0, 0, 0, 0], out["loop_weights"]
    assert (out["other_weights"] > 0.5).all(), out["other_weights"]  # odometry and IMU priors kept
    assert out["gnc_error"] < 1.1 * out["clean_error"] < out["dead_reckoning_error"], out


def test_rays_with_odometry(example):
    out = example("rays_with_odometry").main(["--matches", "1000"])
    assert out["ray_sigmas"][:3].max() < 0.1 * 0.01, out["ray_sigmas"]  # rays pin the rotation ...
    assert out["ray_sigmas"][6] > 0.01, out["ray_sigmas"]  # ... odometry the scale
    assert out["fused_error"] < 0.5 * out["odometry_error"], out
