"""Input data: cameras and frames, dataset loaders, the sequence registry, preprocessing.

- :mod:`~gtsam_mamd.data.registry`: ``resolve_sequence`` / ``open_sequence`` (``--seq NAME``).
- :mod:`~gtsam_mamd.data.sequence`: the lazy :class:`~gtsam_mamd.data.sequence.FrameSequence`.
- :mod:`~gtsam_mamd.data.loaders`: one loader per on-disk format, and format detection.
- :mod:`~gtsam_mamd.data.preprocess`: frames to the network resolution (MASt3R's resize and crop).
"""
