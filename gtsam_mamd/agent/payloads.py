"""Keyframe payloads out of the active memory while the keyframes are inactive.

A keyframe's payload is what only matching and the graph read: its canonical pointmap (``X``,
``C_sum``), its image and its prior encoding (arrays and device tensors); its pose, id and
retrieval descriptors stay. With the windowed solve (``local_opt.window``), keyframes outside the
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


class KeyframePayloads:
    """The offloaded payloads of one agent's keyframes.

    Args:
        keyframes: the agent's keyframe list (indexed by keyframe id; shared, not copied).
        device: the active device of the pointmaps.
        enabled: offload at all (False: :meth:`release` does nothing).
    """

    def __init__(self, keyframes: list[Keyframe], device: torch.device, enabled: bool = True):
        self.keyframes = keyframes
        self.device = torch.device(device)
        self.enabled = enabled
        self._away: dict[int, dict] = {}
        self._dir: Optional[tempfile.TemporaryDirectory] = None
        self.offloads = 0
        self.loads = 0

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
                if self._dir is None:
                    self._dir = tempfile.TemporaryDirectory(prefix="mamd-payloads-")
                path = Path(self._dir.name) / f"kf{k}.npz"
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
        self.require(list(self._away))
