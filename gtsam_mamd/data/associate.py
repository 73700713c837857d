"""Sensor-stream association for the loaders: for each image, the nearest sample of another stream.

A loader pairs every colour image with a depth image or a ground-truth pose by
:func:`nearest_stamp`: one answer per image (``-1`` when nothing is within ``max_dt``), in any
order of the reference stamps, ties going to the earlier stamp. This is not the evaluation's
pairing of two trajectories (:func:`gtsam_mamd.eval.associate.associate`), which follows evo's
rules (the shorter trajectory is the query side, unmatched poses are dropped) so that our ATE
agrees with ``evo_ape``.
"""

from __future__ import annotations

import numpy as np


def nearest_stamp(query: np.ndarray, reference: np.ndarray, max_dt: float) -> np.ndarray:
    """For each query time, the index of the nearest reference time, or -1 if none is within max_dt.

    Args:
        query: (N,) seconds.
        reference: (M,) seconds, in any order.
        max_dt: the largest accepted difference in seconds.

    Returns:
        (N,) int64 indices into ``reference``.
    """
    query = np.asarray(query, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    out = np.full(query.shape, -1, dtype=np.int64)
    if reference.size == 0 or query.size == 0:
        return out
    order = np.argsort(reference, kind="stable")
    ref = reference[order]
    hi = np.clip(np.searchsorted(ref, query), 1, len(ref) - 1) if len(ref) > 1 else np.zeros(query.shape, int)
    lo = np.maximum(hi - 1, 0)
    pick = np.where(np.abs(ref[lo] - query) <= np.abs(ref[hi] - query), lo, hi)
    ok = np.abs(ref[pick] - query) <= max_dt
    out[ok] = order[pick[ok]]
    return out
