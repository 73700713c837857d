"""Exports of a run for other tools (``gtsam-mamd export RUN --format F --out DIR``).

RUN is a submap or a fused folder (:mod:`.scene` reads either). Formats:

- ``colmap``: a COLMAP workspace (:mod:`.colmap`);
- ``nerfstudio``: ``transforms.json`` with images, depth and initial points (:mod:`.nerfstudio`);
- ``depth``: per-keyframe depth and confidence PNGs (:mod:`.depth`);
- ``ply``: the map and one cloud per agent (:mod:`.points`);
- ``tum``, ``kitti``: every frame's pose per agent (:mod:`.trajectories`).

Every file is written atomically (temporary name, then rename; one PUT on object stores), and
``export.json`` last: the source, the format, the files, and whether the units are metres or
the run is scale-ambiguous (uncalibrated monocular), with any ground-truth alignment applied.
"""

FORMATS = ("colmap", "nerfstudio", "depth", "ply", "tum", "kitti")
#: Points on every DEFAULT_STRIDE-th pixel of each keyframe, in both directions.
DEFAULT_STRIDE = 4
EXPORT_JSON = "export.json"
