"""The keyframe-graph solvers (``local_opt.solver``): GTSAM's LM and MASt3R-SLAM's undamped Gauss-Newton
with its ``delta_norm`` stop, on a three-keyframe chain whose pointmaps are exact views of one scene."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from factors import sim3
from gtsam_mamd.config import load_config
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import ConfigError
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.graph.builder import optimize_keyframes
from gtsam_mamd.graph.edges import Edge

H = W = 12


def _rigid(rot, t, s=1.0):
    return sim3.make(sim3.exp(np.array([*rot, 0, 0, 0, 0]))[:3, :3], t, s)


#: True camera-to-world poses of the chain; keyframe 0 is the gauge.
TRUE = {0: np.eye(4), 1: _rigid([0.02, -0.05, 0.01], [0.3, 0.05, -0.1]), 2: _rigid([0.05, -0.08, 0.03], [0.6, 0.0, -0.1])}


def _problem(scales=(1.0, 1.0, 1.0)):
    """Keyframes whose pixel k all see scene point k (depth 2-4 m), each pointmap in its camera at its own scale."""
    rng = np.random.default_rng(0)
    P_w = np.column_stack([rng.uniform(-1, 1, (H * W, 2)), rng.uniform(2, 4, H * W)])
    cam = Camera(W, H, 10.0, 10.0, W / 2, H / 2)
    kfs = {}
    for n, T in TRUE.items():
        T_s = T @ np.diag([scales[n]] * 3 + [1.0])
        X = torch.as_tensor(sim3.act(sim3.inverse(T_s), P_w).reshape(H, W, 3))
        frame = Frame(n, float(n), np.zeros((H, W, 3), np.uint8), cam)
        kfs[n] = Keyframe(n, frame, T_s.copy(), CanonicalPointmap.first(X, torch.full((H, W), 2.0, dtype=X.dtype)))
    ident = torch.arange(H * W, dtype=torch.int32)
    ones, q = torch.ones(H * W, dtype=torch.bool), torch.full((H * W,), 2.0, dtype=torch.float16)
    edges = [Edge(i, j, ident, ones, q, ident, ones, q) for i, j in ((0, 1), (1, 2), (0, 2))]
    return kfs, edges


def _solve(solver, overrides=(), fix_scale=False, scales=(1.0, 1.0, 1.0)):
    kfs, edges = _problem(scales)
    cfg = dataclasses.replace(load_config(overrides=overrides).local_opt, solver=solver)
    start = {1: TRUE[1] @ _rigid([0.01, 0.0, -0.01], [0.02, -0.03, 0.01], 1.02),
             2: TRUE[2] @ _rigid([-0.01, 0.01, 0.0], [-0.02, 0.02, 0.03], 0.97)}
    if fix_scale:
        start = {n: sim3.make(*sim3.decompose(T)[:2]) for n, T in start.items()}
    return optimize_keyframes(kfs, edges, [0], cfg, ResidualModel(fix_scale=fix_scale), initial=start)


@pytest.mark.parametrize("solver", ["lm", "gn"])
def test_both_solvers_recover_the_chain(solver):
    sol = _solve(solver)
    for n in (1, 2):
        err = np.linalg.norm(sim3.log(sim3.inverse(TRUE[n]) @ sol.poses[n]))
        assert err < 1e-6, f"{solver}: keyframe {n} is {err:.2e} from the truth after {sol.iterations} steps"
    assert sol.error_after < 1e-6 * sol.error_before, (sol.error_before, sol.error_after)


def test_gauss_newton_stops_on_delta_norm():
    """Exact data: GN converges quadratically and the step norm falls below 1e-8 well before 10 steps;
    with a huge delta_norm it stops after its first step."""
    sol = _solve("gn")
    assert 1 < sol.iterations < 10, sol.iterations
    assert _solve("gn", ("local_opt.delta_norm=1e3",)).iterations == 1


def test_fix_scale_gives_scales_of_exactly_one():
    sol = _solve("lm", fix_scale=True)
    assert [sim3.scale(sol.poses[n]) for n in (0, 1, 2)] == [1.0, 1.0, 1.0]
    err = max(np.linalg.norm(sim3.log(sim3.inverse(TRUE[n]) @ sol.poses[n])) for n in (1, 2))
    assert err < 1e-5, f"{err:.2e}"


def test_unknown_solver_is_a_config_error():
    with pytest.raises(ConfigError, match="local_opt.solver: unknown solver 'dogleg'.*lm, gn"):
        _solve("dogleg")
