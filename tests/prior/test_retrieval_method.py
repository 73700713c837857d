"""Choosing the retrieval method, its threshold and index; the configured method and checkpoint."""

import numpy as np
import pytest

from gtsam_mamd.config import load_config
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.prior import make_prior
from gtsam_mamd.prior.retrieval_method import (ASMK_MIN_SCORE, RETRIEVAL_CHECKPOINT_ENV, Retrieval, choose,
                                               retrieval_checkpoint)
from retrieval import AsmkIndex, Codebook, KeyframeIndex


@pytest.fixture
def simulated():
    return make_prior("simulated", device="cpu")


def test_fallback_is_the_default_without_a_retrieval_model(simulated):
    setup = choose(simulated)
    assert setup.method == "trainingfree-fallback" and setup.min_score == simulated.retrieval_min_score
    assert isinstance(setup.new_index(16), KeyframeIndex)
    assert choose(simulated, min_score=0.3).min_score == 0.3
    assert "not the paper's ASMK" in setup.describe()
    assert load_config().retrieval.method is None


def test_asmk_without_the_model_and_unknown_methods_are_config_errors(simulated, monkeypatch):
    with pytest.raises(ConfigError, match="asmk needs MASt3R's retrieval head and codebook: the simulated prior"):
        choose(simulated, "asmk")
    with pytest.raises(ConfigError, match="unknown retrieval method 'ivf'"):
        choose(simulated, "ivf")
    with pytest.raises(ConfigError, match="needs the mast3r prior"):
        make_prior(load_config(overrides=('prior.name="simulated"', 'prior.retrieval_checkpoint="x.pth"')))
    monkeypatch.delenv(RETRIEVAL_CHECKPOINT_ENV, raising=False)
    with pytest.raises(ConfigError, match="pass --retrieval-checkpoint PATH or set MAST3R_RETRIEVAL_CHECKPOINT"):
        retrieval_checkpoint(None, "asmk")
    assert retrieval_checkpoint(None, None) is None
    monkeypatch.setenv(RETRIEVAL_CHECKPOINT_ENV, "/models/r.pth")
    assert retrieval_checkpoint(None, None) == "/models/r.pth"
    assert retrieval_checkpoint("mine.pth", "asmk") == "mine.pth"
    assert retrieval_checkpoint("mine.pth", "trainingfree-fallback") is None


def test_asmk_setup_builds_an_asmk_index_of_the_codebook_dimension():
    codebook = Codebook(np.random.default_rng(0).standard_normal((8, 16)).astype(np.float32))
    setup = Retrieval("asmk", ASMK_MIN_SCORE, codebook)
    assert isinstance(setup.new_index(16), AsmkIndex) and "8-word codebook" in setup.describe()
    with pytest.raises(ConfigError, match="descriptors are 24-d but the codebook's words are 16-d"):
        setup.new_index(24)
