"""Two agents with the ``rgbd`` prior (measured depth, metric), fused by the server."""

from __future__ import annotations

import json

import numpy as np
import pytest

from factors import sim3
from gtsam_mamd.agent.run import run_agent
from gtsam_mamd.config import load_config
from gtsam_mamd.data.registry import open_sequence, resolve_sequence
from gtsam_mamd.eval.ate import Trajectory, joint_ate
from gtsam_mamd.prior import make_prior
from gtsam_mamd.server import fuse
from tests.conftest import SYNTH_OVERRIDES

AGENTS = ("synth_agent1", "synth_agent2")


@pytest.fixture(scope="module")
def rgbd_submaps(synth_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("rgbd_submaps")
    cfg = load_config(overrides=SYNTH_OVERRIDES)
    for name in AGENTS:
        run_agent(resolve_sequence(name, data_root=synth_root), out / name, make_prior("rgbd", device="cpu"), cfg,
                  progress=False)
    return {name: out / name for name in AGENTS}


def test_rgbd_two_agent_fusion_within_2_cm_at_metric_scale(rgbd_submaps, synth_root, tmp_path):
    """Metric depth: the alignment is SE(3), and the fused transforms and keyframe scales are exactly 1."""
    cfg = load_config(overrides=SYNTH_OVERRIDES)
    result = fuse([rgbd_submaps[a] for a in AGENTS], tmp_path, make_prior("rgbd", device="cpu"), cfg)
    assert result.report["components"] == [list(AGENTS)]
    assert result.report["loops"]["synth_agent1|synth_agent2"]["accepted"] >= 1
    pairs = {}
    for name in AGENTS:
        seq = open_sequence(resolve_sequence(name, data_root=synth_root), load_config().dataset)
        ts, poses = seq.gt_trajectory()
        pairs[name] = (Trajectory(ts, poses, name), Trajectory.read(tmp_path / "trajectories" / f"{name}.txt"))
    joint = joint_ate(pairs, "sim3")
    assert joint.rmse <= 0.02, f"joint ATE {joint.rmse:.4f} m"
    agents = json.loads((tmp_path / "transforms.json").read_text())["agents"]
    for name, t in agents.items():
        for key in ("T_initial", "T_estimated", "T_fused"):
            assert sim3.scale(np.array(t[key])) == pytest.approx(1.0, abs=1e-12), (name, key, t[key])
        assert t["scale"] == pytest.approx(1.0, abs=1e-12), (name, t["scale"])
    scales = [float(sim3.scale(T)) for T in result.poses.values()]
    assert np.allclose(scales, 1.0, rtol=0, atol=1e-12), f"keyframe scales {min(scales)}..{max(scales)}"
