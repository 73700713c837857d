"""The server refuses a submap made otherwise than its run, naming the submap and the field."""

from __future__ import annotations

import dataclasses

import pytest

from gtsam_mamd.config import RETRIEVAL_METHOD
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.errors import SubmapError
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.prior import make_prior
from gtsam_mamd.server.buffer import check_compatible
from gtsam_mamd.submap.format import Manifest, PriorInfo

URL = "s3://bucket/run/agent2"
MADE = Manifest(prior=PriorInfo("simulated"), camera=Camera(128, 96, 100.0, 100.0, 63.5, 47.5))


@pytest.fixture(scope="module")
def prior():
    return make_prior("simulated", device="cpu")


def test_a_matching_submap_passes(prior):
    check_compatible(MADE, URL, prior, ResidualModel(), RETRIEVAL_METHOD, (128, 96))


@pytest.mark.parametrize("change, field", [
    ({"prior": PriorInfo("rgbd")}, "prior"),
    ({"use_calib": True}, "use_calib"),
    ({"fix_scale": True}, "fix_scale"),
    ({"retrieval_method": "asmk"}, "retrieval method"),
    ({"camera": Camera(160, 96, 100.0, 100.0, 79.5, 47.5)}, "image size 160x96"),
    ({"camera": None}, "the manifest has no network-resolution camera"),
])
def test_a_mismatch_names_the_submap_and_the_field(prior, change, field):
    with pytest.raises(SubmapError, match=f"^{URL}: {field}"):
        check_compatible(dataclasses.replace(MADE, **change), URL, prior, ResidualModel(), RETRIEVAL_METHOD, (128, 96))
