"""Constructed keyframe graphs: exact dense matches of known points under known poses.

Every keyframe sees the same world points ``P`` (one per pixel, in front of the cameras), so the
match of pixel k is pixel k in every other keyframe and the true poses make every residual zero.
"""

from __future__ import annotations

import numpy as np
import torch

from factors import sim3
from gtsam_mamd.config import LocalOptConfig
from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.graph.edges import Edge
from gtsam_mamd.kinds import EdgeKind

H, W = 12, 16
CAMERA = Camera(W, H, 20.0, 20.0, (W - 1) / 2, (H - 1) / 2)
#: A well-conditioned graph: distances weigh as much as rays, enough LM iterations to converge.
OPT = LocalOptConfig(sigma_ray=0.003, sigma_dist=0.003, max_iters=50)


def world_points(seed: int = 0) -> np.ndarray:
    """(H*W, 3) points 2-4 m in front of the origin's camera, spread over its field of view."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(2.0, 4.0, H * W)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    x = (u.reshape(-1) - CAMERA.cx) / CAMERA.fx * z
    y = (v.reshape(-1) - CAMERA.cy) / CAMERA.fy * z
    return np.stack([x, y, z], axis=1)


def pose(rot_deg: tuple[float, float, float], t: tuple[float, float, float], s: float = 1.0) -> np.ndarray:
    """(4, 4) Sim(3) from a rotation vector in degrees, a translation (m) and a scale."""
    R = sim3.exp(np.concatenate([np.radians(rot_deg), np.zeros(4)]))[:3, :3]
    return sim3.make(R, t, s)


def keyframe(kid: int, T_wc: np.ndarray, P: np.ndarray, T_init: np.ndarray | None = None) -> Keyframe:
    """Keyframe ``kid`` whose canonical points are the world points ``P`` seen from ``T_wc``
    (camera-to-world; its scale is the unit of the points), starting at ``T_init`` (default ``T_wc``)."""
    X = torch.as_tensor(sim3.act(sim3.inverse(T_wc), P).reshape(H, W, 3), dtype=torch.float32)
    frame = Frame(index=kid, timestamp=float(kid), rgb=np.zeros((H, W, 3), np.uint8), camera=CAMERA)
    T0 = T_wc if T_init is None else T_init
    return Keyframe(kid, frame, np.asarray(T0, dtype=np.float64).copy(),
                    CanonicalPointmap(X=X, C_sum=torch.full((H, W), 3.0), N=1))


def edge(i: int, j: int, kind: EdgeKind = EdgeKind.LOOP, shuffle_seed: int | None = None) -> Edge:
    """Exact matches pixel k <-> pixel k between keyframes i and j, or random ones (a false edge)."""
    n = H * W
    idx = torch.arange(n, dtype=torch.int32)
    if shuffle_seed is not None:
        idx = torch.as_tensor(np.random.default_rng(shuffle_seed).permutation(n), dtype=torch.int32)
    inv = torch.argsort(idx).int()
    ok = torch.ones(n, dtype=torch.bool)
    Q = torch.full((n,), 2.0, dtype=torch.float16)
    return Edge(i, j, idx, ok, Q, inv, ok.clone(), Q.clone(), kind)


def pose_error(T: np.ndarray, T_ref: np.ndarray) -> float:
    """Norm of the tangent-space difference of two poses."""
    return float(np.linalg.norm(sim3.log(sim3.inverse(T_ref) @ T)))
