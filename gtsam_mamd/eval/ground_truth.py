"""Each agent's ground truth for the evaluation of a run: its sequence re-opened from the manifest, or a
TUM file per agent (``--gt``); and the reference cloud of its keyframes' measured depth.

Each agent's sequence is re-opened from its manifest (``sequence`` name, format, path; registered names
resolved against ``data_root``) with the run's ``dataset.subsample`` and ``max_frames``; ``gt`` overrides
the poses with one TUM file per agent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import cv2
import numpy as np

from gtsam_mamd.data.preprocess import undistortion
from gtsam_mamd.data.registry import SequenceSpec, open_sequence, resolve_sequence
from gtsam_mamd.data.sequence import FrameSequence
from gtsam_mamd.errors import DataError, MamdError
from gtsam_mamd.eval.associate import associate
from gtsam_mamd.eval.ate import MAX_DIFF, Trajectory
from gtsam_mamd.eval.recon import backproject_depths
from gtsam_mamd.server.format import Run, RunAgent
from gtsam_mamd.submap.format import Manifest


@dataclass
class GroundTruth:
    """An agent's ground-truth poses and, when it could be opened, its sequence (for depth)."""

    trajectory: Trajectory
    sequence: Optional[FrameSequence] = None
    spec: Optional[SequenceSpec] = None
    note: str = ""


def _open_agent_sequence(manifest: Manifest, data_root: Optional[Union[str, Path]]
                         ) -> tuple[SequenceSpec, FrameSequence]:
    seq = manifest.sequence
    if seq is None or not (seq.name or seq.path):
        raise DataError("its manifest names no sequence")
    spec = resolve_sequence(seq.name if seq.registered else seq.path, data_root=data_root, fmt=seq.format)
    return spec, open_sequence(spec, manifest.config.dataset)


def locate_ground_truth(agent: RunAgent, data_root: Optional[Union[str, Path]] = None,
                        gt_file: Optional[Union[str, Path]] = None) -> GroundTruth:
    """An agent's ground truth: its sequence re-opened from the manifest, or the TUM ``gt_file``.

    With ``gt_file`` the sequence is still opened when possible, for the depth of the
    reconstruction metrics; the poses then come from the file.

    Raises:
        DataError: naming the agent, when neither the sequence nor ``gt_file`` gives poses.
    """
    spec = seq = None
    note = ""
    if agent.manifest is not None:
        try:
            spec, seq = _open_agent_sequence(agent.manifest, data_root)
        except MamdError as exc:
            if gt_file is None:
                raise DataError(f"agent {agent.name}: cannot locate its ground truth: {exc}; or pass "
                                f"--gt {agent.name}=TUM_FILE") from None
            note = f"sequence not opened ({exc})"
    elif gt_file is None:
        raise DataError(f"agent {agent.name}: the run has no manifest that names its sequence; pass "
                        f"--gt {agent.name}=TUM_FILE")
    else:
        note = "no manifest, so no sequence to take depth from"
    if gt_file is not None:
        return GroundTruth(Trajectory.read(gt_file), seq, spec, note)
    if not seq.has_gt:
        raise DataError(f"agent {agent.name}: sequence '{spec.name}' ({spec.path}) has no ground-truth poses; "
                        f"pass --gt {agent.name}=TUM_FILE")
    ts, poses = seq.gt_trajectory()
    return GroundTruth(Trajectory(ts, poses, f"ground truth of {spec.name} ({spec.path})"), seq, spec)


def keyframe_gt_cloud(sequence: FrameSequence, gt: Trajectory, keyframe_stamps: np.ndarray,
                      voxel: Optional[float] = None) -> np.ndarray:
    """The reference cloud of one agent: the GT depth of its keyframes back-projected with GT poses.

    Args:
        sequence: the agent's sequence (depth and camera at the original resolution; a distorted
            camera's depth is undistorted first).
        gt: ground-truth poses, paired with the keyframes by timestamp (evo's 0.01 s).
        keyframe_stamps: (K,) seconds.
        voxel: voxel size of the result in metres (None: every valid pixel, as the paper).

    Returns:
        (M, 3) float64 world points in metres.
    """
    if not sequence.has_depth:
        raise DataError(f"sequence '{sequence.name}' ({sequence.path}) has no depth")
    what = f"keyframes vs sequence '{sequence.name}'"
    i_seq, _ = associate(sequence.timestamps, keyframe_stamps, MAX_DIFF, what=what)
    i_seq = np.unique(i_seq)
    i_gt, i_frame = associate(gt.timestamps, sequence.timestamps[i_seq], MAX_DIFF, what=f"{gt.name} vs {what}")
    camera = sequence.camera
    remap = undistortion(camera) if camera.distorted else None
    depths = []
    for k in i_seq[i_frame]:
        depth = sequence[int(k)].depth
        if depth is None:
            raise DataError(f"sequence '{sequence.name}': frame {int(k)} has no depth")
        if remap is not None:
            depth = cv2.remap(depth.astype(np.float32), remap[1], remap[2], cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        depths.append(depth)
    cam = camera if remap is None else remap[0]
    return backproject_depths(depths, cam, gt.poses[i_gt], voxel=voxel)


def _gt_files(gt: Union[Mapping[str, Union[str, Path]], Sequence[str], None],
              names: Sequence[str]) -> dict[str, Path]:
    """``--gt`` as agent -> file: ``NAME=FILE`` items, or plain files in the run's agent order."""
    if gt is None:
        return {}
    if isinstance(gt, Mapping):
        items = {str(k): Path(v) for k, v in gt.items()}
    else:
        named = [g for g in gt if "=" in str(g)]
        if named and len(named) != len(gt):
            raise DataError("--gt: give either NAME=FILE for each file or plain files in the agents' order, not both")
        if named:
            items = {str(g).split("=", 1)[0]: Path(str(g).split("=", 1)[1]) for g in gt}
        else:
            if len(gt) != len(names):
                raise DataError(f"--gt: {len(gt)} files for {len(names)} agents ({', '.join(names)}); give one "
                                f"per agent or NAME=FILE")
            items = dict(zip(names, (Path(g) for g in gt)))
    unknown = sorted(set(items) - set(names))
    if unknown:
        raise DataError(f"--gt: no agent {', '.join(unknown)} in the run (agents: {', '.join(names)})")
    for name, path in items.items():
        if not path.is_file():
            raise DataError(f"--gt: ground-truth file of agent {name} not found: {path}")
    return items


def ground_truths(run: Run, data_root: Optional[Union[str, Path]] = None,
                  gt: Union[Mapping[str, Union[str, Path]], Sequence[str], None] = None) -> dict[str, GroundTruth]:
    """Every agent's ground truth (see :func:`locate_ground_truth`; ``gt`` as in :func:`evaluate_run`)."""
    gt_files = _gt_files(gt, list(run.agents))
    return {n: locate_ground_truth(a, data_root, gt_files.get(n)) for n, a in run.agents.items()}
