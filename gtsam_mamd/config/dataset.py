"""The ``dataset`` section: which frames, and how they are brought to the network resolution."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass
class DatasetConfig:
    """Input handling (MASt3R-SLAM's ``dataset`` section; docs/fidelity.md)."""

    subsample: int = 1
    max_frames: Optional[int] = None
    img_size: int = 512
    center_principle_point: bool = True
    #: Square images to the network square (True) or cropped to 4:3 as MASt3R-SLAM's code (False);
    #: None: the sequence's default (square for Aria, as the paper runs it).
    square_ok: Optional[bool] = None
