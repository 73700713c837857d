"""Pointmap geometry shared by tracking, the keyframe graphs and map export."""

from __future__ import annotations

import torch


def pixel_grid(H: int, W: int, dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
    """(H, W, 2) pixel coordinates ``(u, v) = (column, row)`` at integer pixel centres."""
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype, device=device), torch.arange(W, dtype=dtype, device=device),
                          indexing="ij")
    return torch.stack([u, v], dim=-1)


def constrain_to_rays(X: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Calibrated pointmap: keep each point's z, put it on its pixel's ray (MASt3R-SLAM's
    ``constrain_points_to_ray``, ``geometry.py``).

    Args:
        X: (..., H, W, 3) points in the camera.
        K: (3, 3) intrinsics at the pointmap's resolution.

    Returns:
        (..., H, W, 3) ``z K^-1 [u, v, 1]``.
    """
    K = torch.as_tensor(K, dtype=X.dtype, device=X.device)
    H, W = X.shape[-3], X.shape[-2]
    uv = pixel_grid(H, W, X.dtype, X.device)
    z = X[..., 2]
    x = (uv[..., 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[..., 1] - K[1, 2]) / K[1, 1] * z
    return torch.stack([x, y, z], dim=-1)
