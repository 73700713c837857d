"""The ``dataset`` section: which frames, and how they are brought to the network resolution."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

#: How an image reaches the network size (``dataset.resize``): ``crop`` keeps the aspect ratio (the long
#: side to ``img_size``, then a centre crop to multiples of 16, as MASt3R-SLAM's code); ``stretch`` resizes
#: straight to ``img_size`` x ``img_size`` (the paper's 512x512 for ReplicaMultiagent's 1200x680 images).
Resize = Literal["crop", "stretch"]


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
    #: ``crop`` (aspect ratio kept, as MASt3R-SLAM) or ``stretch`` (``img_size`` x ``img_size``, as the paper
    #: runs ReplicaMultiagent: 1200x680 to 512x512), see :data:`Resize`.
    resize: Resize = "crop"
