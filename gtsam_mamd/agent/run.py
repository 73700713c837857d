"""Run one agent on a sequence and publish its submap (``gtsam-mamd agent``)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Union

import gtsam
import numpy as np
import torch

from gtsam_mamd import __version__
from gtsam_mamd.agent.base_map import BaseMap
from gtsam_mamd.agent.slam import AgentSLAM
from gtsam_mamd.config import Config
from gtsam_mamd.data.preprocess import network_frames
from gtsam_mamd.data.registry import SequenceSpec, open_sequence
from gtsam_mamd.errors import DataError, MapError
from gtsam_mamd.kinds import STATUS_CODES
from gtsam_mamd.observe import Observer
from gtsam_mamd.prior.base import PointmapPrior
from gtsam_mamd.progress import Progress
from gtsam_mamd.submap.format import AgentInfo, Manifest, PriorInfo, RunCounts, SequenceInfo, SubmapData
from gtsam_mamd.submap.writer import write_localization, write_submap
from gtsam_mamd.timing import StageTimer

#: Stages that run the network (excluded from "FPS without the network").
NETWORK_STAGES = ("prior",)


@dataclass
class AgentRun:
    """What a finished agent run produced."""

    slam: AgentSLAM
    manifest: Manifest
    out: str


def frame_arrays(slam: AgentSLAM) -> dict[str, np.ndarray]:
    """Every frame's record as ``frames.npz`` stores it: ``frame_index``, ``timestamp`` (seconds),
    ``kf``, ``T_kf`` (F, 4, 4) and ``status`` codes (F,)."""
    frames = slam.frames
    return {"frame_index": np.array([r.index for r in frames], dtype=np.int64),
            "timestamp": np.array([r.timestamp for r in frames], dtype=np.float64),
            "kf": np.array([r.kf for r in frames], dtype=np.int64),
            "T_kf": np.array([r.T_kf for r in frames], dtype=np.float64).reshape(-1, 4, 4),
            "status": np.array([STATUS_CODES[r.status] for r in frames], dtype=np.int8)}


def submap_from_slam(slam: AgentSLAM, manifest: Manifest, point_dtype: type = np.float16) -> SubmapData:
    """The agent's state as plain submap arrays.

    ``point_dtype``: storage type of the canonical pointmaps ``X`` and confidences ``C`` (float16,
    the submap format's; ``bench/precision.py`` compares float32). Every keyframe's payload is
    brought back for it (see :mod:`gtsam_mamd.agent.payloads`).
    """
    slam.payloads.require_all()
    kfs = slam.keyframes
    enc_keys = sorted(kfs[0].frame.encoding.arrays) if kfs else []
    return SubmapData(
        manifest=manifest,
        kf_id=np.array([k.id for k in kfs], dtype=np.int64),
        frame_index=np.array([k.frame.index for k in kfs], dtype=np.int64),
        timestamp=np.array([k.frame.timestamp for k in kfs], dtype=np.float64),
        T_wc=np.array([k.T_wc for k in kfs], dtype=np.float64).reshape(-1, 4, 4),
        X=np.stack([k.pointmap.X.cpu().numpy() for k in kfs]).astype(point_dtype),
        C=np.stack([k.pointmap.C_mean.cpu().numpy() for k in kfs]).astype(point_dtype),
        N=np.array([k.pointmap.N for k in kfs], dtype=np.int32),
        rgb=np.stack([k.frame.rgb for k in kfs]),
        encodings={key: [k.frame.encoding.arrays[key] for k in kfs] for key in enc_keys},
        retrieval=[k.frame.encoding.retrieval for k in kfs],
        frames=frame_arrays(slam),
        edges=[{"i": e.i, "j": e.j, "kind": e.kind, "match_frac": round(e.match_frac, 4)} for e in slam.edges],
        retrieval_index=slam.index, retrieval_rows=_retrieval_rows(kfs))


def _retrieval_rows(kfs) -> Optional[tuple[str, list[np.ndarray]]]:
    """The keyframes' retrieval descriptors as rows of one encoding array, when every keyframe has them so."""
    rows = [k.frame.encoding.retrieval_rows for k in kfs]
    if not rows or any(r is None for r in rows) or len({name for name, _ in rows}) != 1:
        return None
    return rows[0][0], [r for _, r in rows]


def build_manifest(slam: AgentSLAM, spec: SequenceSpec, sequence_len: int, prior: PointmapPrior, cfg: Config,
                   timer: StageTimer, wall: float, camera_net, camera_orig, complete: bool,
                   init_from_gt: bool = False) -> Manifest:
    """Everything the server and the evaluation need to know about the run."""
    timings = timer.as_dict()
    network = sum(timings.get(s, 0.0) for s in NETWORK_STAGES)
    n = slam.stats.frames
    caps = prior.capabilities
    return Manifest(
        agent=AgentInfo(slam.agent_id, spec.name),
        sequence=SequenceInfo(spec.name, spec.format, str(spec.path), spec.registered, sequence_len),
        prior=PriorInfo(prior.name, caps.simulated, caps.metric, caps.descriptors, caps.needs_pose_guess),
        use_calib=slam.residual.calibrated, fix_scale=slam.residual.fix_scale, retrieval_method=slam.retrieval.method,
        init_from_gt=bool(init_from_gt), camera=camera_net, camera_original=camera_orig,
        config=dataclasses.replace(cfg, prior=dataclasses.replace(cfg.prior, name=prior.name)),
        software={"gtsam_mamd": __version__, "gtsam": getattr(gtsam, "__version__", "4.3"),
                  "torch": torch.__version__, "device": str(prior.device)},
        complete=complete,
        counts=RunCounts(frames=n, tracked=n - slam.stats.lost, lost=slam.stats.lost,
                         keyframes=0 if slam.localize_only else len(slam.keyframes),
                         edges=len(slam.edges), loop_candidates=slam.stats.loop_candidates,
                         loop_edges=slam.stats.loop_edges, relocalisations=slam.stats.relocalisations,
                         graph_solves=slam.stats.solves, placements=slam.stats.placements,
                         map_edges=slam.stats.map_edges),
        timings=timings, wall_seconds=round(wall, 3), fps=round(n / wall, 3) if wall > 0 else None,
        fps_excluding_network=round(n / (wall - network), 3) if wall - network > 0 else None,
        messages=list(slam.stats.messages), map=slam.map_origin)


def run_agent(spec: SequenceSpec, out: Union[str, Path], prior: PointmapPrior, cfg: Config,
              agent_id: Optional[int] = None, progress: bool = True, publish_every: int = 0,
              on_frame: Optional[Callable[[int], None]] = None, init_from_gt: bool = False,
              viz: Optional[Observer] = None, base: Optional[BaseMap] = None,
              localize_only: bool = False) -> AgentRun:
    """Run SLAM over a sequence and publish the submap at ``out`` (path or fsspec URL).

    Args:
        spec: the resolved sequence.
        prior: the pointmap prior.
        cfg: the run configuration (``dataset`` selects and preprocesses the frames).
        agent_id: id in retrieval and the submap; defaults to the sequence's agent id.
        progress: show the progress on stderr (a bar on a terminal, else a line every
            :data:`~gtsam_mamd.progress.PLAIN_EVERY` frames).
        publish_every: also publish a partial submap every this many keyframes (0: only at the end).
        on_frame: called with each processed frame's index (tests use it to interrupt a run).
        init_from_gt: start from the ground-truth pose of the first frame instead of the identity
            (the shared-origin convention of the MAGiC-SLAM and CP-SLAM benchmarks).
        viz: observes each frame, e.g. logs it for viewing (:mod:`gtsam_mamd.viz`, stage ``viz``); default: nothing.
        base: a fused map to start in (``agent --map``): the agent is placed by its keyframes and
            publishes a submap in the map's frame (:attr:`Manifest.map`).
        localize_only: only localise in ``base``: no keyframe is added and ``out`` receives the
            frames' poses in the map's frame (:func:`~gtsam_mamd.submap.writer.write_localization`).

    Raises:
        MapError: mapping in ``base``, no frame of the sequence could be placed in it.
    """
    seq = open_sequence(spec, cfg.dataset)
    timer = StageTimer()
    T_w0 = None
    if init_from_gt and base is not None:
        raise DataError(f"sequence '{spec.name}': --init-from-gt and --map both set the agent's frame; give one")
    if init_from_gt:
        T_w0 = seq[0].T_wc_gt
        if T_w0 is None:
            raise DataError(f"sequence '{spec.name}': --init-from-gt needs ground-truth poses, and it has none")
    slam = AgentSLAM(prior, cfg, spec.agent_id if agent_id is None else agent_id, timer, T_w0, base, localize_only)
    camera_net = None
    t0 = time.perf_counter()
    published_kfs = 0
    bar = Progress(len(seq), spec.name) if progress else None

    def publish(complete: bool) -> Manifest:
        manifest = build_manifest(slam, spec, len(seq), prior, cfg, timer, time.perf_counter() - t0, camera_net,
                                  seq.camera, complete, init_from_gt)
        with timer.stage("io"):
            if localize_only:
                _, ts, poses = slam.frame_poses()
                frames = {k: v for k, v in frame_arrays(slam).items() if k in ("frame_index", "timestamp", "status")}
                return write_localization(out, manifest, ts, poses, frames)
            write_submap(out, submap_from_slam(slam, manifest))
        slam.release_inactive()
        return manifest

    frames = network_frames(seq, cfg)
    for _ in range(len(seq)):
        with timer.stage("data"):
            net, _ = next(frames)
        camera_net = net.camera
        record = slam.process(net)
        if viz is not None and viz.enabled:
            with timer.stage("viz"):
                viz.agent_frame(spec.name, slam, net, record)
        if bar is not None:
            bar.update(keyframes=len(slam.keyframes), lost=slam.stats.lost)
        if publish_every and not localize_only and len(slam.keyframes) - published_kfs >= publish_every:
            publish(complete=False)
            published_kfs = len(slam.keyframes)
        if on_frame is not None:
            on_frame(net.index)
    if bar is not None:
        bar.close()
    if base is not None and not slam.keyframes:
        raise MapError(f"agent {spec.name}: none of its {len(seq)} frames could be placed in the map {base.url} "
                       "(no retrieved map keyframe passed the relocalisation rule); nothing was published")
    slam.finish()
    if viz is not None and viz.enabled:
        with timer.stage("viz"):
            viz.agent_done(spec.name, slam, seq)
    manifest = publish(complete=True)
    return AgentRun(slam, manifest, str(out))

