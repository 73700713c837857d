"""A lazily loaded sequence of frames: what every dataset loader returns.

A loader describes the whole recording as a :class:`FrameSource` (file names, timestamps and
ground-truth poses; no pixels). :class:`FrameSequence` selects frames from it (frame range, limit,
stride) and reads each image only when it is asked for, so memory does not grow with the length
of the sequence.
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import cv2
import numpy as np

from gtsam_mamd.data.camera import Camera
from gtsam_mamd.data.frame import Frame
from gtsam_mamd.data.depth_registration import DepthToColour, register_depth
from gtsam_mamd.data.io import read_depth, read_rgb
from gtsam_mamd.errors import DataError


class DataWarning(UserWarning):
    """A dataset oddity that the loader repaired (e.g. extra poses truncated)."""


def warn(message: str) -> None:
    """Emit a :class:`DataWarning`."""
    warnings.warn(message, DataWarning, stacklevel=3)


@dataclass(frozen=True)
class FrameFiles:
    """One frame on disk.

    Attributes:
        timestamp: seconds.
        rgb: colour (or grey) image file.
        depth: depth image file, or None.
        T_wc_gt: (4, 4) float64 ground-truth camera-to-world pose, or None.
    """

    timestamp: float
    rgb: Path
    depth: Optional[Path] = None
    T_wc_gt: Optional[np.ndarray] = field(default=None, compare=False)


class FrameSource(ABC):
    """All frames of one recording, in order, before any selection.

    Attributes:
        format: the dataset format name (``replica_multiagent``, ``tum``...).
        root: the folder or video file it was read from.
        camera: intrinsics at the original resolution (raw, possibly distorted).
        calibrated: whether ``camera`` is a real calibration (False: a nominal guess).
        always_undistort: images must be undistorted even in uncalibrated mode (EuRoC, as
            MASt3R-SLAM's ``EurocDataset``).
        square: square images go to the network square, not cropped to 4:3 (Aria, as the
            paper runs it); ``dataset.square_ok`` overrides it.
    """

    format: str
    root: Path
    camera: Camera
    calibrated: bool = True
    always_undistort: bool = False
    square: bool = False

    @abstractmethod
    def __len__(self) -> int: ...

    @abstractmethod
    def timestamp(self, k: int) -> float:
        """Timestamp of frame k in seconds."""

    @abstractmethod
    def pose(self, k: int) -> Optional[np.ndarray]:
        """Ground-truth (4, 4) camera-to-world pose of frame k, or None."""

    @abstractmethod
    def read(self, k: int) -> tuple[np.ndarray, Optional[np.ndarray], str]:
        """Frame k's (H, W, 3) uint8 RGB, (H, W) float32 depth in metres or None, and its file name."""

    @property
    @abstractmethod
    def has_depth(self) -> bool: ...


class FileSource(FrameSource):
    """Frames stored as image files, listed by :class:`FrameFiles` s."""

    def __init__(self, fmt: str, root: Path, camera: Camera, records: list[FrameFiles],
                 depth_scale: Optional[float] = None, grey: bool = False, calibrated: bool = True,
                 always_undistort: bool = False, square: bool = False,
                 registration: Optional[DepthToColour] = None):
        if not records:
            raise DataError(f"no images found in {root}")
        if any(r.depth is not None for r in records) and depth_scale is None:
            raise ValueError("depth files given without a depth scale")
        self.format, self.root, self.camera = fmt, root, camera
        self.records = records
        self.depth_scale = depth_scale
        self.grey = grey
        self.calibrated = calibrated
        self.always_undistort = always_undistort
        self.square = square
        #: the depth camera when depth is not registered to colour (``K_depth.txt``), else None
        self.registration = registration

    def __len__(self) -> int:
        return len(self.records)

    def timestamp(self, k: int) -> float:
        return self.records[k].timestamp

    def pose(self, k: int) -> Optional[np.ndarray]:
        return self.records[k].T_wc_gt

    @property
    def has_depth(self) -> bool:
        return any(r.depth is not None for r in self.records)

    def read(self, k: int) -> tuple[np.ndarray, Optional[np.ndarray], str]:
        rec = self.records[k]
        rgb = read_rgb(rec.rgb, grey=self.grey)
        if (rgb.shape[1], rgb.shape[0]) != self.camera.size:
            raise DataError(f"{rec.rgb}: image is {rgb.shape[1]}x{rgb.shape[0]} but the camera of "
                            f"{self.root} is {self.camera.width}x{self.camera.height}")
        depth = None
        if rec.depth is not None and self.registration is not None:
            depth = register_depth(read_depth(rec.depth, self.depth_scale), self.registration, self.camera.K,
                                   rgb.shape[:2])
        elif rec.depth is not None:
            depth = read_depth(rec.depth, self.depth_scale, shape=rgb.shape[:2])
        return rgb, depth, str(rec.rgb)


class VideoSource(FrameSource):
    """Frames of a video file decoded with OpenCV; timestamps are ``index / fps``.

    Reading frames in increasing order decodes sequentially (skipping frames with ``grab``);
    going backwards or far ahead seeks. The decoder is reopened after pickling.
    """

    format = "video"
    _MAX_SKIP = 64

    def __init__(self, path: Path, camera: Optional[Camera] = None, rate: Optional[float] = None):
        self.root = path
        self._cap: Optional[cv2.VideoCapture] = None
        cap = self._capture()
        self._count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        self.fps = float(rate) if rate else (fps if fps > 0 else 30.0)
        ok, first = cap.read()
        if not ok or self._count <= 0:
            raise DataError(f"video has no readable frames: {path}")
        self._next = 1
        h, w = first.shape[:2]
        self.calibrated = camera is not None
        self.camera = camera if camera is not None else nominal_camera(w, h)
        if self.camera.size != (w, h):
            raise DataError(f"{path}: video frames are {w}x{h} but the camera given is "
                            f"{self.camera.width}x{self.camera.height}")

    def _capture(self) -> cv2.VideoCapture:
        if self._cap is None:
            cap = cv2.VideoCapture(str(self.root))
            if not cap.isOpened():
                raise DataError(f"cannot open video (corrupt or unsupported codec): {self.root}")
            self._cap, self._next = cap, 0
        return self._cap

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_cap": None}

    def __len__(self) -> int:
        return self._count

    def timestamp(self, k: int) -> float:
        return k / self.fps

    def pose(self, k: int) -> Optional[np.ndarray]:
        return None

    @property
    def has_depth(self) -> bool:
        return False

    def read(self, k: int) -> tuple[np.ndarray, Optional[np.ndarray], str]:
        cap = self._capture()
        if not (self._next <= k < self._next + self._MAX_SKIP):
            cap.set(cv2.CAP_PROP_POS_FRAMES, k)
            self._next = k
        while self._next < k:
            cap.grab()
            self._next += 1
        ok, img = cap.read()
        self._next = k + 1
        if not ok:
            raise DataError(f"{self.root}: cannot decode frame {k} of {self._count}")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB), None, f"{self.root}#{k}"


def nominal_camera(width: int, height: int) -> Camera:
    """A stand-in pinhole camera for uncalibrated input: f = max(W, H), principal point at the centre."""
    f = float(max(width, height))
    return Camera(int(width), int(height), f, f, (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True)
class Selection:
    """Which frames of a source a sequence uses, applied in this order.

    Attributes:
        start, stop: the frame range ``[start, stop)`` of the source (stop None = to the end).
        limit: at most this many frames of that range (the dataset's frame limit).
        stride: keep every ``stride``-th frame of those (``dataset.subsample``).
        max_frames: at most this many frames in the end (``dataset.max_frames``).
    """

    start: int = 0
    stop: Optional[int] = None
    limit: Optional[int] = None
    stride: int = 1
    max_frames: Optional[int] = None

    def indices(self, n: int, where: str) -> list[int]:
        """The selected source indices of a source with ``n`` frames; ``where`` names it in errors."""
        if self.stride < 1:
            raise DataError(f"{where}: subsample must be >= 1, got {self.stride}")
        if self.start < 0 or (self.stop is not None and self.stop <= self.start):
            raise DataError(f"{where}: invalid frame range start={self.start} stop={self.stop}")
        stop = n if self.stop is None else self.stop
        if stop > n:
            raise DataError(f"{where}: frame range {self.start}-{stop - 1} asked for, but there are "
                            f"only {n} frames (0-{n - 1})")
        ids = list(range(self.start, stop))
        if self.limit is not None:
            ids = ids[: self.limit]
        ids = ids[:: self.stride]
        if self.max_frames is not None:
            ids = ids[: self.max_frames]
        if not ids:
            raise DataError(f"{where}: the selection leaves no frames")
        return ids


class FrameSequence:
    """An ordered, lazily loaded selection of a recording's frames.

    ``len(seq)``, ``seq[i]`` (a :class:`Frame`, read from disk on each call) and iteration are
    supported. ``Frame.index`` is the position in this sequence; timestamps are those of the
    recording (so two sequences cut from one recording share a clock).
    """

    def __init__(self, source: FrameSource, name: str, agent_id: int = 0,
                 selection: Selection = Selection()):
        self.source = source
        self.name = name
        self.agent_id = int(agent_id)
        self.source_indices = selection.indices(len(source), f"sequence '{name}' ({source.root})")

    @property
    def camera(self) -> Camera:
        """Intrinsics at the original resolution."""
        return self.source.camera

    @property
    def format(self) -> str:
        return self.source.format

    @property
    def path(self) -> Path:
        return self.source.root

    @property
    def calibrated(self) -> bool:
        """Whether :attr:`camera` is a real calibration rather than a nominal guess."""
        return self.source.calibrated

    @property
    def always_undistort(self) -> bool:
        """Whether images must be undistorted even in uncalibrated mode (EuRoC)."""
        return self.source.always_undistort

    @property
    def square(self) -> bool:
        """Whether square images go to the network square by default (Aria)."""
        return self.source.square

    @property
    def has_depth(self) -> bool:
        return self.source.has_depth

    @property
    def has_gt(self) -> bool:
        return any(self.source.pose(k) is not None for k in self.source_indices)

    @property
    def timestamps(self) -> np.ndarray:
        """(N,) float64 seconds of the selected frames (reads no images)."""
        return np.array([self.source.timestamp(k) for k in self.source_indices], dtype=np.float64)

    def __len__(self) -> int:
        return len(self.source_indices)

    def __getitem__(self, i: int) -> Frame:
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"sequence indices must be integers, got {type(i).__name__}")
        n = len(self.source_indices)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for sequence '{self.name}' of {n} frames")
        i = int(i) % n
        k = self.source_indices[i]
        rgb, depth, src = self.source.read(k)
        pose = self.source.pose(k)
        return Frame(index=i, timestamp=self.source.timestamp(k), rgb=rgb, camera=self.camera,
                     depth=depth, T_wc_gt=None if pose is None else pose.copy(), source=src)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self.source_indices)):
            yield self[i]

    def gt_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth of the selected frames that have it.

        Returns:
            timestamps (M,) float64 seconds and camera-to-world poses (M, 4, 4) float64.

        Raises:
            DataError: when the sequence has no ground truth.
        """
        pairs = [(self.source.timestamp(k), self.source.pose(k)) for k in self.source_indices]
        pairs = [(t, T) for t, T in pairs if T is not None]
        if not pairs:
            raise DataError(f"sequence '{self.name}' ({self.path}) has no ground-truth poses")
        return (np.array([t for t, _ in pairs], dtype=np.float64),
                np.array([T for _, T in pairs], dtype=np.float64).reshape(-1, 4, 4))

    def __repr__(self) -> str:
        return (f"FrameSequence(name={self.name!r}, format={self.format!r}, agent_id={self.agent_id}, "
                f"frames={len(self)}, path='{self.path}')")
