"""Keyframe payloads out of the active memory while the keyframes are inactive.

A keyframe's payload is what only matching and the graph read: its canonical pointmap (``X``,
``C_sum``), its image and its prior encoding (arrays and device tensors); its pose, id and
retrieval descriptors stay. An edge's payload is its dense matches (:data:`EDGE_ARRAYS`); it goes
out with the later of its two keyframes and comes back when a solve uses the edge
(:meth:`KeyframePayloads.require_edges`), so that neither grows with the run. With the windowed solve (``local_opt.window``), keyframes outside the
window are inactive until retrieval proposes them as loop candidates, relocalisation matches
against them, or a whole-graph solve or a publication needs them; the agent then asks for them
with :meth:`KeyframePayloads.require` and gives them back with :meth:`KeyframePayloads.release`.

Where a payload goes: on an accelerator, to CPU memory in fp16 (the canonical points and
confidences; a lossy 2x saving on top of freeing the device); on the CPU, to one uncompressed
``.npy`` archive per keyframe in a temporary folder (exact, out of memory). A keyframe is never
offloaded twice, and loading it restores it exactly as it was (up to fp16 on accelerators).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
import torch

from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.graph.edges import Edge

#: The per-pixel arrays of an :class:`~gtsam_mamd.graph.edges.Edge` (its payload).
EDGE_ARRAYS = ("idx_i2j", "valid_j", "Q_j", "idx_j2i", "valid_i", "Q_i")


class KeyframePayloads:
    """The offloaded payloads of one agent's keyframes and edges.

    Args:
        keyframes: the agent's keyframe list (indexed by keyframe id; shared, not copied).
        device: the active device of the pointmaps.
        enabled: offload at all (False: :meth:`release` does nothing).
        edges: the agent's edge list (shared, not copied; an edge leaves it only after :meth:`forget_edges`).
    """

    def __init__(self, keyframes: list[Keyframe], device: torch.device, enabled: bool = True,
                 edges: Optional[list[Edge]] = None):
        self.keyframes = keyframes
        self.edges = edges if edges is not None else []
        self.device = torch.device(device)
        self.enabled = enabled
        self._away: dict[int, dict] = {}
        #: id(edge) -> where its matches went (edges stay in the list while away)
        self._edges_away: dict[int, dict] = {}
        self._dir: Optional[tempfile.TemporaryDirectory] = None
        self.offloads = 0
        self.loads = 0
        self.edge_offloads = 0

    def _path(self, name: str) -> Path:
        if self._dir is None:
            self._dir = tempfile.TemporaryDirectory(prefix="mamd-payloads-")
        return Path(self._dir.name) / name

    @property
    def resident_edges(self) -> int:
        """Edges whose matches are in active memory."""
        return len(self.edges) - len(self._edges_away)

    @property
    def resident(self) -> int:
        """Keyframes whose payload is in active memory."""
        return len(self.keyframes) - len(self._away)

    def release(self, ids: Iterable[int]) -> None:
        """Move the payloads of keyframes ``ids`` out of active memory (those already out are skipped)."""
        if not self.enabled:
            return
        for k in ids:
            if k in self._away:
                continue
            kf = self.keyframes[k]
            pm, frame, enc = kf.pointmap, kf.frame, kf.frame.encoding
            if self.device.type != "cpu":
                self._away[k] = {"X": pm.X.half().cpu(), "C_sum": pm.C_sum.half().cpu()}
            else:
                path = self._path(f"kf{k}.npz")
                arrays = {"X": pm.X.numpy(), "C_sum": pm.C_sum.numpy(), "rgb": frame.rgb}
                if enc is not None:
                    arrays.update({f"enc_{name}": a for name, a in enc.arrays.items()})
                np.savez(path, **arrays)
                self._away[k] = {"path": path, "X_dtype": pm.X.dtype, "C_dtype": pm.C_sum.dtype}
                frame.rgb = None
                if enc is not None:
                    enc.arrays.clear()
            if enc is not None:
                enc.tensors.clear()
            pm.X = pm.C_sum = None
            self.offloads += 1
        self._release_edges()

    def _release_edges(self) -> None:
        """Move out the matches of every edge whose two keyframes are both out."""
        for e in self.edges:
            if id(e) in self._edges_away or e.i not in self._away or e.j not in self._away:
                continue
            tensors = {a: getattr(e, a) for a in EDGE_ARRAYS}
            if self.device.type != "cpu":
                self._edges_away[id(e)] = {a: t.cpu() for a, t in tensors.items()}
            else:
                path = self._path(f"edge{self.edge_offloads}.npz")
                np.savez(path, **{a: t.numpy() for a, t in tensors.items()})
                self._edges_away[id(e)] = {"path": path}
            for a in EDGE_ARRAYS:
                setattr(e, a, None)
            self.edge_offloads += 1

    def require_edges(self, edges: Iterable[Edge]) -> None:
        """Bring the matches of ``edges`` (members of the edge list) back into active memory."""
        for e in edges:
            away = self._edges_away.pop(id(e), None)
            if away is None:
                continue
            if "path" not in away:
                for a in EDGE_ARRAYS:
                    setattr(e, a, away[a].to(self.device))
            else:
                with np.load(away["path"]) as z:
                    for a in EDGE_ARRAYS:
                        setattr(e, a, torch.from_numpy(z[a]))
                away["path"].unlink()

    def forget_edges(self, edges: Iterable[Edge]) -> None:
        """Drop the offloaded matches of ``edges``, which are leaving the edge list (call before removing them)."""
        for e in edges:
            away = self._edges_away.pop(id(e), None)
            if away is not None and "path" in away:
                away["path"].unlink()

    def require(self, ids: Iterable[int]) -> None:
        """Bring the payloads of keyframes ``ids`` back into active memory."""
        for k in ids:
            away = self._away.pop(k, None)
            if away is None:
                continue
            kf = self.keyframes[k]
            if "path" not in away:
                kf.pointmap.X = away["X"].to(self.device, torch.float32)
                kf.pointmap.C_sum = away["C_sum"].to(self.device, torch.float32)
            else:
                with np.load(away["path"]) as z:
                    kf.pointmap.X = torch.from_numpy(z["X"]).to(away["X_dtype"])
                    kf.pointmap.C_sum = torch.from_numpy(z["C_sum"]).to(away["C_dtype"])
                    kf.frame.rgb = z["rgb"]
                    if kf.frame.encoding is not None:
                        kf.frame.encoding.arrays.update({n[4:]: z[n] for n in z.files if n.startswith("enc_")})
                away["path"].unlink()
            self.loads += 1

    def require_all(self) -> None:
        """Bring every keyframe's and edge's payload back."""
        self.require(list(self._away))
        self.require_edges(self.edges)
