"""The server's global keyframe buffer: every valid submap's keyframes under dense global ids.

Each submap is read and verified (:func:`gtsam_mamd.submap.reader.read_submap`) and checked
against the server's run (:func:`check_compatible`: prior, residual model, retrieval method, image
size); one that is missing, incomplete, corrupted, made otherwise or unusable is recorded with its
reason and left out, and the others are still loaded. Every keyframe is rebuilt as a
:class:`~gtsam_mamd.frontend.keyframes.Keyframe` (network-resolution frame with the prior's stored
encoding, agent-frame pose, canonical pointmap), so the shared graph builder and the matcher work on
it exactly as on the agent's own keyframes.

The submaps are read lazily: the keyframes' dense payloads stay in the submap store and are rebuilt
on access, through a cache bounded by ``server.memory_budget`` (:mod:`.payload_cache`); poses and
retrieval descriptors are in memory (:meth:`GlobalBuffer.pose`, :meth:`GlobalBuffer.retrieval`).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Iterable, Optional, Union

import numpy as np
import torch

from gtsam_mamd.data.frame import Frame
from gtsam_mamd.errors import MamdError, SubmapError
from gtsam_mamd.frontend.fusion import CanonicalPointmap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.frontend.residual import ResidualModel
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.server.payload_cache import KeyframeMap, PayloadCache
from gtsam_mamd.submap.format import Manifest, SubmapData
from gtsam_mamd.submap.limits import ReaderLimits
from gtsam_mamd.submap.reader import read_submap

#: (agent name, keyframe id): a keyframe's identity across runs of the server.
KeyframeKey = tuple[str, int]

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


@dataclass
class AgentMap:
    """One agent's loaded submap.

    Attributes:
        name: unique, file-name safe agent name (the manifest's agent name).
        url: where the submap was read.
        index: position in the buffer (0 is the reference agent); its id in the global retrieval index.
        data: the submap's arrays.
        gids: global node id of each of its keyframes, in submap order.
    """

    name: str
    url: str
    index: int
    data: SubmapData
    gids: list[int] = field(default_factory=list)


@dataclass
class Skipped:
    """A submap left out of the fusion, and why."""

    url: str
    reason: str


@dataclass
class GlobalBuffer:
    """Every loaded keyframe under a dense global id.

    Attributes:
        agents: the loaded agents in input order; the first is the reference.
        keyframes: global id -> keyframe (its ``id`` is the global id), ``T_wc`` in its agent's own
            world frame; decoded from the store on access (:class:`~.payload_cache.KeyframeMap`).
        agent_of: global id -> index into ``agents``.
        key_of: global id -> (agent name, keyframe id).
        gid_of: (agent name, keyframe id) -> global id.
        skipped: submaps that were left out.
    """

    agents: list[AgentMap] = field(default_factory=list)
    keyframes: KeyframeMap = field(default_factory=KeyframeMap)
    agent_of: dict[int, int] = field(default_factory=dict)
    key_of: dict[int, KeyframeKey] = field(default_factory=dict)
    gid_of: dict[KeyframeKey, int] = field(default_factory=dict)
    skipped: list[Skipped] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.keyframes)

    def agent(self, gid: int) -> AgentMap:
        """The agent that owns keyframe ``gid``."""
        return self.agents[self.agent_of[gid]]

    def pose(self, gid: int) -> np.ndarray:
        """Keyframe ``gid``'s (4, 4) camera-to-world Sim(3) in its agent's frame (no payload decoded)."""
        return self.keyframes.pose(gid)

    def retrieval(self, gid: int) -> np.ndarray:
        """Keyframe ``gid``'s (T, d) retrieval descriptors (no payload decoded)."""
        return self.keyframes.retrieval(gid)


def _agent_name(data: SubmapData, url: str, taken: set[str]) -> str:
    base = str(data.manifest.agent.name or Path(url.rstrip("/")).name or "agent")
    base = _UNSAFE.sub("_", base).strip("._") or "agent"
    name, n = base, 2
    while name in taken:
        name, n = f"{base}-{n}", n + 1
    return name


def check_compatible(manifest: Manifest, url: str, prior: PointmapPrior, model: ResidualModel,
                     retrieval_method: str, image_size: Optional[tuple[int, int]] = None) -> None:
    """Raise SubmapError, naming the submap and the field, when it was made otherwise than the server's run.

    Args:
        manifest: the submap's manifest.
        prior: the prior the server decodes with.
        model: the server's residual model (``use_calib`` and ``fix_scale``).
        retrieval_method: the server's retrieval method.
        image_size: (W, H) of the keyframes already loaded (the reference submap's), or None.
    """
    fields = [("prior", manifest.prior.name, prior.name, f"run fuse with --prior {manifest.prior.name}"),
              ("use_calib", manifest.use_calib, model.calibrated, "fuse with the agents' configuration (--calib)"),
              ("fix_scale", manifest.fix_scale, model.fix_scale, "fuse with the agents' configuration (fix_scale)"),
              ("retrieval method", manifest.retrieval_method, retrieval_method, "fuse with the agents' configuration")]
    for name, theirs, ours, hint in fields:
        if theirs != ours:
            raise SubmapError(f"{url}: {name} is {theirs!r} in this submap but {ours!r} in the fusion; {hint}")
    if manifest.camera is None:
        raise SubmapError(f"{url}: the manifest has no network-resolution camera")
    size = manifest.camera.size
    if image_size is not None and tuple(size) != tuple(image_size):
        raise SubmapError(f"{url}: image size {size[0]}x{size[1]} differs from the reference submap's "
                          f"{image_size[0]}x{image_size[1]}; run every agent with the same dataset.img_size")


def _check_usable(data: SubmapData, url: str) -> None:
    """Raise SubmapError when the submap's payload cannot be used."""
    if data.num_keyframes == 0:
        raise SubmapError(f"{url}: the submap holds no keyframes")
    K = data.num_keyframes
    for key, arr in data.encodings.items():
        if len(arr) != K:
            raise SubmapError(f"{url}: encoding '{key}' has {len(arr)} entries for {K} keyframes")


def decode_keyframe(data: SubmapData, name: str, prior: PointmapPrior, r: int, gid: int) -> Keyframe:
    """Row ``r`` of the submap as a :class:`Keyframe` with id ``gid`` (its payload read from the store)."""
    device = prior.device
    encoding = prior.encoding_from_arrays({k: v[r] for k, v in data.encodings.items()}, data.retrieval[r])
    frame = Frame(index=int(data.frame_index[r]), timestamp=float(data.timestamp[r]), rgb=data.rgb[r],
                  camera=data.manifest.camera, source=f"{name} keyframe {int(data.kf_id[r])}", encoding=encoding)
    X = torch.as_tensor(data.points(r).astype(np.float32), device=device)  # on the rays when calibrated
    N = max(int(data.N[r]), 1)
    C_sum = torch.as_tensor(data.C[r].astype(np.float32), device=device) * N
    return Keyframe(gid, frame, np.asarray(data.T_wc[r], dtype=np.float64), CanonicalPointmap(X=X, C_sum=C_sum, N=N))


def load_buffer(urls: Iterable[Union[str, os.PathLike]], prior: PointmapPrior, model: ResidualModel,
                retrieval_method: str, limits: Optional[ReaderLimits] = None,
                cache: Optional[PayloadCache] = None) -> GlobalBuffer:
    """Read every submap into one global keyframe buffer.

    Args:
        urls: submap folders (paths or fsspec URLs), the reference agent first.
        prior: the prior that will decode pairs.
        model, retrieval_method: the server's residual model and retrieval method; submaps made
            otherwise (or with another prior, or another image size than the first) are skipped.
        limits: what one (untrusted) submap may make the reader load.
        cache: the decoded keyframes' cache, which bounds their memory (default: unbounded).

    Returns:
        the buffer; unusable submaps are listed in ``skipped`` with the reason, never raised.
    """
    buf = GlobalBuffer(keyframes=KeyframeMap(cache))
    taken: set[str] = set()
    for raw in urls:
        url = os.fspath(raw)
        try:
            data = read_submap(url, limits=limits, lazy=True)
            size = buf.agents[0].data.manifest.camera.size if buf.agents else None
            check_compatible(data.manifest, url, prior, model, retrieval_method, size)
            _check_usable(data, url)
            name = _agent_name(data, url, taken)
            first = len(buf.keyframes)
            # the prior accepts the stored encoding (checked on the first keyframe: every row has the same arrays)
            prior.encoding_from_arrays({k: v[0] for k, v in data.encodings.items()}, data.retrieval[0])
        except MamdError as exc:
            buf.skipped.append(Skipped(url, str(exc)))
            continue
        agent = AgentMap(name, url, len(buf.agents), data)
        for r, kf_id in enumerate(data.kf_id.tolist()):
            gid = first + r
            buf.keyframes.add_lazy(gid, partial(decode_keyframe, data, name, prior, r, gid), data.T_wc[r],
                                   data.retrieval[r])
            buf.agent_of[gid] = agent.index
            buf.key_of[gid] = (name, int(kf_id))
            buf.gid_of[(name, int(kf_id))] = gid
            agent.gids.append(gid)
        buf.agents.append(agent)
        taken.add(name)
    return buf
