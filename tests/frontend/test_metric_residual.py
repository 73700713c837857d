"""A metric prior's declared depth noise in the residual model (issue 28)."""

from __future__ import annotations

import pytest
import torch

from gtsam_mamd.config import DepthNoise, load_config
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.prior.rgbd import RGBDPrior
from gtsam_mamd.prior.simulated import SimulatedPrior


def test_the_rgbd_prior_declares_its_noise_and_the_model_takes_it():
    noise = DepthNoise(a=0.002, b=0.003)
    cfg = load_config()
    model = ResidualModel.resolve(cfg, RGBDPrior("cpu", noise=noise))
    assert model.depth_noise == noise and model.fix_scale
    assert ResidualModel.resolve(cfg, SimulatedPrior("cpu")).depth_noise is None  # weak configured sigmas
    assert RGBDPrior.capabilities.depth_noise is None  # the class's: the instance carries its own noise


@pytest.mark.parametrize("calibrated", [False, True])
def test_depth_sigma_is_the_sensor_model_and_independent_of_q(calibrated):
    noise = DepthNoise()
    model = ResidualModel(calibrated=calibrated, fix_scale=True, depth_noise=noise)
    X_t = torch.tensor([[0.1, -0.2, 0.5], [0.3, 0.1, 2.0], [-0.5, 0.4, 3.0]], dtype=torch.float64)
    X_s = X_t * 1.01
    q = torch.tensor([2.0, 5.0, 9.0], dtype=torch.float64)
    sigma = model.depth_sigma(X_t, X_s, q, 10.0)
    per_point = [noise.sigma(X[:, 2]) / X[:, 2] * (1.0 if calibrated else X.norm(dim=1)) for X in (X_t, X_s)]
    expected = torch.sqrt(per_point[0] ** 2 + per_point[1] ** 2)
    torch.testing.assert_close(sigma / torch.sqrt(q), expected)  # the row's information is 1 / expected^2
    # 0.5 m against 3 m: the sensor model's spread (12x in distance, 2x in log-depth sigma)
    assert float(expected[2] / expected[0]) > (2.0 if calibrated else 10.0)
    assert ResidualModel(calibrated=calibrated).depth_sigma(X_t, X_s, q, 10.0) == 10.0
