"""The few array operations the kernels need, for numpy arrays and torch tensors alike.

The residual maths (:mod:`factors.kernels`, :mod:`factors.robust`, :mod:`factors.sim3`) is
written once against these functions. numpy is always there; torch is never imported here: a
value is a tensor only if torch is already loaded (the caller made it), and :func:`torch` imports
it on demand, for the torch backend, with an error naming the extra to install.
"""

from __future__ import annotations

import sys
from types import ModuleType
from typing import Any, Sequence

import numpy as np

#: What to install for tensor inputs, float32 or GPU kernels.
TORCH_EXTRA = "pip install 'gtsam-dense-factors[torch]'"


def is_tensor(x: Any) -> bool:
    """Whether ``x`` is a torch tensor (without importing torch)."""
    t = sys.modules.get("torch")
    return t is not None and isinstance(x, t.Tensor)


def is_torch_dtype(x: Any) -> bool:
    """Whether ``x`` is a torch dtype (without importing torch)."""
    t = sys.modules.get("torch")
    return t is not None and isinstance(x, t.dtype)


def torch(why: str = "the torch backend") -> ModuleType:
    """The torch module, imported now; ImportError naming the extra when it is not installed."""
    try:
        import torch as module
    except ImportError:
        raise ImportError(f"{why} needs torch, which is not installed: {TORCH_EXTRA}") from None
    return module


def namespace(x: Any) -> ModuleType:
    """``torch`` for a tensor, else ``numpy``: both have the element-wise functions used here
    (``where``, ``log``, ``log1p``, ``sqrt``, ``sign``, ``isfinite``, ``ones_like``, ``zeros_like``)."""
    return sys.modules["torch"] if is_tensor(x) else np


def as_like(a: Any, like: Any) -> Any:
    """``a`` in the array type, dtype and device of ``like``."""
    if is_tensor(like):
        return sys.modules["torch"].as_tensor(a, dtype=like.dtype, device=like.device)
    if is_tensor(a):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=like.dtype)


def to_numpy(x: Any) -> np.ndarray:
    """A float64 numpy array of ``x``."""
    if is_tensor(x):
        x = x.detach().cpu().double().numpy()
    return np.asarray(x, dtype=np.float64)


def float64(x: Any) -> Any:
    """``x`` as float64, in its own array type."""
    return x.double() if is_tensor(x) else np.asarray(x, dtype=np.float64)


def clamp_min(x: Any, lo: float) -> Any:
    """Element-wise ``max(x, lo)``."""
    return x.clamp_min(lo) if is_tensor(x) else np.maximum(x, lo)


def norm(x: Any, eps: float = 1e-12) -> Any:
    """Euclidean norm over the last axis, kept as a size-1 axis, clamped below at ``eps``."""
    if is_tensor(x):
        return sys.modules["torch"].linalg.norm(x, dim=-1, keepdim=True).clamp_min(eps)
    return np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), eps)


def cat(xs: Sequence[Any], axis: int) -> Any:
    """Concatenate along ``axis``."""
    return sys.modules["torch"].cat(list(xs), dim=axis) if is_tensor(xs[0]) else np.concatenate(xs, axis=axis)


def stack(xs: Sequence[Any], axis: int) -> Any:
    """Stack along a new ``axis``."""
    return sys.modules["torch"].stack(list(xs), dim=axis) if is_tensor(xs[0]) else np.stack(xs, axis=axis)


def cross(a: Any, b: Any) -> Any:
    """Cross product over the last axis (of size 3)."""
    return sys.modules["torch"].linalg.cross(a, b, dim=-1) if is_tensor(a) else np.cross(a, b)


def swap(x: Any) -> Any:
    """Transpose of the last two axes."""
    return x.transpose(-1, -2) if is_tensor(x) else np.swapaxes(x, -1, -2)


def eye(n: int, like: Any) -> Any:
    """(n, n) identity of ``like``'s type, dtype and device."""
    if is_tensor(like):
        return sys.modules["torch"].eye(n, dtype=like.dtype, device=like.device)
    return np.eye(n, dtype=like.dtype)


def empty(shape: tuple, like: Any) -> Any:
    """An uninitialised array of ``shape`` in ``like``'s type, dtype and device."""
    if is_tensor(like):
        return sys.modules["torch"].empty(shape, dtype=like.dtype, device=like.device)
    return np.empty(shape, dtype=like.dtype)


def broadcast_to(x: Any, like: Any) -> Any:
    """``x`` broadcast (read-only) to the shape of ``like``."""
    return x.expand_as(like) if is_tensor(x) else np.broadcast_to(x, like.shape)
