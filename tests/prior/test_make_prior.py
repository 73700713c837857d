"""make_prior builds the prior of the config's ``prior`` section, with its thresholds from the one source."""

from __future__ import annotations

import pytest

from gtsam_mamd.config import load_config
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.prior import PRIORS, make_prior


def test_the_prior_section_reaches_the_prior():
    cfg = load_config(overrides=["prior.name=simulated", "prior.seed=5", "prior.simulated.depth_noise=0.01",
                                 "prior.device=cpu"])
    prior = make_prior(cfg)
    assert (prior.name, prior.seed, prior.noise.depth_noise, prior.device.type) == ("simulated", 5, 0.01, "cpu")
    rgbd = make_prior(load_config(overrides=["prior.name=rgbd", "prior.rgbd.noise.a=0.002", "prior.seed=2",
                                             "prior.rgbd.registration.max_features=200"]), device="cpu")
    assert (rgbd.noise.a, rgbd.seed, rgbd.registration.max_features) == (0.002, 2, 200)


def test_a_name_is_that_prior_with_the_default_config():
    assert make_prior("simulated", device="cpu").name == "simulated" and set(PRIORS) == {"mast3r", "rgbd", "simulated"}
    with pytest.raises(ConfigError, match="expected one of mast3r, rgbd, simulated"):
        make_prior("dust3r")


@pytest.mark.parametrize("key", ["tracking.Q_conf", "local_opt.Q_conf"])
def test_rgbd_confidences_follow_the_match_thresholds(key):
    """``--set tracking.Q_conf=...`` no longer breaks the rgbd prior's invariants silently."""
    make_prior(load_config(overrides=["prior.name=rgbd", f"{key}=2.0"]), device="cpu")
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        make_prior(load_config(overrides=["prior.name=rgbd", f"{key}=3.5"]), device="cpu")
