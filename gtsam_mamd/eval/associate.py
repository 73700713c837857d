"""Timestamp association of two trajectories, with the semantics of evo's ``nearest_time`` sync.

``evo_ape tum GT EST`` pairs poses as ``evo.core.sync.associate_trajectories`` does, and the
numbers we report must agree with it, so this module reproduces its rules exactly:

- the trajectory with fewer poses is the one whose poses are all tried (when both have the same
  number, the estimate is); each of its stamps is matched to the nearest stamp of the other one;
- a match counts when ``|t_short - t_long| <= max_diff``; on an exact tie the earlier stamp wins;
- matches are **not** made unique: two stamps of the short trajectory may share one pose of the
  long one (as in evo);
- when the long trajectory's stamps are not sorted, the nearest stamp is found by a full scan
  (the first of several equally near stamps wins), as evo's fallback does.

``offset`` is added to the estimate's stamps before matching (evo's ``--t_offset``).

The loaders' per-image lookup of depth and poses is another rule
(:func:`gtsam_mamd.data.associate.nearest_stamp`: every image is the query, whatever the lengths).
"""

from __future__ import annotations

import numpy as np

from gtsam_mamd.errors import DataError


def match_nearest(stamps_short: np.ndarray, stamps_long: np.ndarray,
                  max_diff: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Indices pairing each stamp of ``stamps_short`` with its nearest stamp in ``stamps_long``.

    Args:
        stamps_short: (N,) seconds; each is tried once, in order.
        stamps_long: (M,) seconds, searched for the nearest stamp.
        max_diff: the largest accepted ``|difference|`` in seconds.

    Returns:
        Two (K,) int arrays of indices into ``stamps_short`` and ``stamps_long``, K <= N.
    """
    short = np.asarray(stamps_short, dtype=np.float64).reshape(-1)
    long = np.asarray(stamps_long, dtype=np.float64).reshape(-1)
    if len(short) == 0 or len(long) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if np.all(np.diff(long) >= 0):
        hi = np.minimum(np.searchsorted(long, short, side="right"), len(long) - 1)
        diff_hi = long[hi] - short
        lo = hi - 1
        diff_lo = np.where(hi > 0, short - long[np.maximum(lo, 0)], np.inf)
        take_hi = (diff_hi <= max_diff) & (diff_hi < diff_lo)
        take_lo = ~take_hi & (diff_lo <= max_diff) & (diff_lo <= diff_hi)
        in_range = (short >= long[0] - max_diff) & (short <= long[-1] + max_diff)
        keep = in_range & (take_hi | take_lo)
        idx_long = np.where(take_hi, hi, lo)
        return np.flatnonzero(keep), idx_long[keep].astype(np.int64)
    diffs = np.abs(long[None, :] - short[:, None])
    nearest = np.argmin(diffs, axis=1)
    keep = diffs[np.arange(len(short)), nearest] <= max_diff
    return np.flatnonzero(keep), nearest[keep].astype(np.int64)


def associate(stamps_gt: np.ndarray, stamps_est: np.ndarray, max_diff: float = 0.01,
              offset: float = 0.0, what: str = "trajectories") -> tuple[np.ndarray, np.ndarray]:
    """Pair ground-truth and estimated poses by timestamp, as ``evo_ape`` does.

    Args:
        stamps_gt: (N,) ground-truth stamps in seconds.
        stamps_est: (M,) estimated stamps in seconds.
        max_diff: the largest accepted time difference in seconds (evo's ``--t_max_diff``).
        offset: seconds added to the estimate's stamps (evo's ``--t_offset``).
        what: names the pair in the error message (e.g. the two file paths).

    Returns:
        (K,) indices into the ground truth and (K,) indices into the estimate, K >= 1.

    Raises:
        DataError: when no pair of stamps is within ``max_diff``.
    """
    gt = np.asarray(stamps_gt, dtype=np.float64).reshape(-1)
    est = np.asarray(stamps_est, dtype=np.float64).reshape(-1) + float(offset)
    if len(est) > len(gt):
        idx_gt, idx_est = match_nearest(gt, est, max_diff)
    else:
        idx_est, idx_gt = match_nearest(est, gt, max_diff)
    if len(idx_gt) == 0:
        raise DataError(f"{what}: no timestamps match within {max_diff} s (time offset {offset} s); "
                        f"ground truth spans [{_span(gt)}], estimate [{_span(est)}]")
    return idx_gt, idx_est


def _span(stamps: np.ndarray) -> str:
    if len(stamps) == 0:
        return "no poses"
    return f"{stamps.min():.6f}, {stamps.max():.6f}"
