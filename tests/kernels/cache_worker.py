"""One process of the cold-cache race test: use every compiled kernel in a given order and compare
each result with the torch path.

    python cache_worker.py ray_small,pixel_large,match,refine,track_ray,track_pixel,ray_large,pixel_small

Prints one line of JSON: for each use, the largest relative difference to the torch path (0 where
the outputs are integers and equal). Any crash of a compiled kernel kills the process instead.

With ``--together DIR N K`` the process runs its first K uses, waits in DIR until N processes have
done so, and from then on meets the others before each numba cache write (numba #10128's
reproducer synchronises there too): processes that compile the same function at the same time
then write its cache files in an interleaved order, as they would by chance on a busy machine.
A process gives up waiting after :data:`WAIT_BUDGET` seconds in all, so that one that compiles
alone (behind the project's cache lock) is only delayed.
"""

from __future__ import annotations

import json
import os
import random
import sys
import time
from pathlib import Path
from typing import Optional

import gtsam
import numpy as np
import torch

from factors import PixelDepthFactor, RayFactor, sim3
from gtsam_mamd import kernels
from gtsam_mamd.frontend.matching import match, refine_matches
from gtsam_mamd.frontend.pose import PixelResidual, RayResidual


def _pose(rng: np.random.Generator, step: float) -> np.ndarray:
    return sim3.retract(np.eye(4), np.r_[rng.normal(size=6) * step, 0.02])


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.normal(size=(n, 3)) * [1.0, 0.7, 0.3] + [0.0, 0.0, 3.0]


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def _factor_use(kind: str, n: int, rng: np.random.Generator) -> float:
    T_12 = _pose(rng, 0.05)
    X_2 = _points(rng, n)
    X_1 = sim3.act(T_12, X_2) + rng.normal(size=(n, 3)) * 0.002
    q = rng.uniform(0.5, 2.0, n)
    values = gtsam.Values()
    values.insert(1, sim3.to_gtsam(np.eye(4)))
    values.insert(2, sim3.to_gtsam(sim3.retract(T_12, rng.normal(size=7) * 0.01)))
    if kind == "ray":
        make = lambda backend: RayFactor(1, 2, X_1, X_2, q, backend=backend)  # noqa: E731
    else:
        K = gtsam.Cal3_S2(300.0, 300.0, 0.0, 160.0, 120.0)
        uv = X_1[:, :2] / X_1[:, 2:] * 300.0 + [160.0, 120.0]
        make = lambda backend: PixelDepthFactor(1, 2, X_2, uv, np.log(X_1[:, 2]), q, K,  # noqa: E731
                                                size=(320, 240), backend=backend)
    fast, ref = make("auto"), make("torch")
    worst = _rel(fast.error(values), ref.error(values))
    A, b = fast.linearize(values).jacobian()
    A_ref, b_ref = ref.linearize(values).jacobian()
    return max(worst, _rel(A.T @ A, A_ref.T @ A_ref), _rel(A.T @ b, A_ref.T @ b_ref))


def _both(fn):
    with kernels.backend("torch"):
        ref = fn()
    with kernels.backend("auto"):
        out = fn()
    return ref, out


def _pointmaps(rng: np.random.Generator, H: int = 24, W: int = 32):
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    X11 = np.stack(((u - W / 2) / 30.0, (v - H / 2) / 30.0, np.ones_like(u, dtype=float)), -1) * 2.0
    X11[..., 2] += 0.1 * np.sin(u / 5.0) * np.cos(v / 4.0)
    X21 = sim3.act(_pose(rng, 0.01), X11.reshape(-1, 3)).reshape(H, W, 3)
    D = rng.normal(size=(H, W, 24))
    D /= np.linalg.norm(D, axis=-1, keepdims=True)
    return (torch.from_numpy(a)[None] for a in (X11, X21, D, D + rng.normal(size=D.shape) * 0.05))


def _match_use(rng: np.random.Generator) -> float:
    X11, X21, D11, D21 = _pointmaps(rng)
    ref, out = _both(lambda: match(X11, X21))
    assert torch.equal(ref.valid, out.valid), "match: valid masks differ"
    assert torch.equal(ref.idx[ref.valid], out.idx[out.valid]), "match: indices differ"
    return 0.0


def _refine_use(rng: np.random.Generator) -> float:
    _, _, D11, D21 = _pointmaps(rng)
    H, W = D11.shape[1:3]
    p1 = torch.stack((torch.randint(0, W, (1, H * W)), torch.randint(0, H, (1, H * W))), dim=-1)
    for dtype in (torch.float32, torch.float64):
        ref, out = _both(lambda: refine_matches(D11.to(dtype), D21.to(dtype), p1))
        assert torch.equal(ref, out), f"refine ({dtype}): pixels differ"
    return 0.0


def _track_use(kind: str, rng: np.random.Generator) -> float:
    n = 3000
    X_f = torch.from_numpy(_points(rng, n))
    T = _pose(rng, 0.02)
    X_k = torch.from_numpy(sim3.act(T, X_f.numpy()) * (1 + 0.01 * rng.normal(size=(n, 1))))
    sqrt_q = torch.from_numpy(rng.uniform(0.0, 1.5, n))
    if kind == "ray":
        residual = RayResidual(X_k, X_f, sqrt_q, 0.003, 0.05)
    else:
        K = torch.tensor([[60.0, 0.0, 47.5], [0.0, 60.0, 35.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
        uv = X_k[:, :2] / X_k[:, 2:] * 60.0 + torch.tensor([47.5, 35.5], dtype=torch.float64)
        residual = PixelResidual(X_f, uv, torch.log(X_k[:, 2]), sqrt_q, K, (96, 72), 1.0, 0.05, -10.0, 1e-6)
    (G_ref, c_ref), (G, c) = _both(lambda: residual.gram(T, 1.345, "huber", torch.float64))
    return max(_rel(G, G_ref), _rel(c, c_ref))


#: The uses, by name: each compiled kernel module, and the factors' serial (small) and
#: multi-threaded (large) kernels separately, so that each can come first.
USES = {
    "ray_small": lambda rng: _factor_use("ray", 2000, rng),
    "ray_large": lambda rng: _factor_use("ray", 30000, rng),
    "pixel_small": lambda rng: _factor_use("pixel", 2000, rng),
    "pixel_large": lambda rng: _factor_use("pixel", 30000, rng),
    "match": _match_use,
    "refine": _refine_use,
    "track_ray": lambda rng: _track_use("ray", rng),
    "track_pixel": lambda rng: _track_use("pixel", rng),
}


#: Seconds a ``--together`` process waits for the others in all, at its cache writes.
WAIT_BUDGET = 15.0


def _meet(folder: Path, name: str, n: int, deadline: float) -> None:
    """Mark ``name`` as reached by this process and wait until n processes have (or the deadline)."""
    (folder / f"{name}.{os.getpid()}").touch()
    while len(list(folder.glob(f"{name}.*"))) < n and time.monotonic() < deadline:
        time.sleep(0.005)


def _meet_at_cache_writes(folder: Path, n: int) -> None:
    """Make every numba cache write of this process first meet the other processes' same write."""
    from numba.core import caching

    save, seen, deadline = caching.IndexDataCacheFile.save, {}, time.monotonic() + WAIT_BUDGET

    def met_save(self, key, data):
        name = Path(self._index_path).name
        seen[name] = seen.get(name, 0) + 1
        _meet(folder, f"save-{name}-{seen[name]}", n, deadline)
        time.sleep(random.uniform(0.0, 0.02))  # either process may write first
        return save(self, key, data)

    caching.IndexDataCacheFile.save = met_save


def main(order: list[str], together: Optional[tuple[Path, int, int]] = None) -> dict:
    """Run the uses in ``order``; returns {use: largest relative difference to torch}.

    ``together``: (folder, n, k) to run the first k uses, meet n processes in the folder, and
    meet them again at every cache write after that.
    """
    rng = np.random.default_rng(0)
    result = {}
    for i, name in enumerate(order):
        if together is not None and i == together[2]:
            folder, n, _ = together
            _meet(folder, "start", n, time.monotonic() + 600.0)
            _meet_at_cache_writes(folder, n)
        result[name] = USES[name](rng)
    return result


if __name__ == "__main__":
    args = sys.argv[1:]
    together = None
    if len(args) == 5 and args[1] == "--together":
        together = (Path(args[2]), int(args[3]), int(args[4]))
    print(json.dumps(main(args[0].split(","), together)))
