"""Pointmap fusion (MASt3R-SLAM's ``Frame.update_pointmap``) against hand computations, for every mode of
``fusion.FILTERING_MODES`` and both ``FILTERING_SCORES``.

The canonical map is two pixels wide; each update's expected state is written out by hand.
"""

from __future__ import annotations

import math

import pytest
import torch

from gtsam_mamd.frontend.fusion import FILTERING_MODES, CanonicalPointmap, map_score

X0 = [[[1.0, 0.0, 2.0], [0.0, 1.0, 1.0]]]
C0 = [[2.0, 4.0]]
X1 = [[[3.0, 0.0, 2.0], [0.0, 1.0, 3.0]]]
C1 = [[6.0, 1.0]]


def t(values) -> torch.Tensor:
    return torch.as_tensor(values, dtype=torch.float64)


def fused(mode: str, updates) -> CanonicalPointmap:
    pm = CanonicalPointmap.first(t(X0), t(C0))
    for X, C in updates:
        pm.update(t(X), t(C), mode)
    return pm


def test_every_mode_is_covered():
    assert set(FILTERING_MODES) == {"weighted_pointmap", "weighted_spherical", "best_score", "first", "recent",
                                    "indep_conf"}


def test_first_observation():
    pm = CanonicalPointmap.first(t(X0), t(C0))
    assert pm.N == 1 and pm.score == 2.0  # torch's median of an even count is the lower middle value
    torch.testing.assert_close(pm.X, t(X0))
    torch.testing.assert_close(pm.C_mean, t(C0))


def test_weighted_pointmap():
    pm = fused("weighted_pointmap", [(X1, C1)])
    # pixel 0: (2 [1, 0, 2] + 6 [3, 0, 2]) / 8 = [2.5, 0, 2]; pixel 1: (4 [0, 1, 1] + 1 [0, 1, 3]) / 5
    torch.testing.assert_close(pm.X, t([[[2.5, 0.0, 2.0], [0.0, 1.0, 1.4]]]))
    torch.testing.assert_close(pm.C_sum, t([[8.0, 5.0]]))
    assert pm.N == 2
    torch.testing.assert_close(pm.C_mean, t([[4.0, 2.5]]))
    # a third observation keeps averaging with the summed weights: pixel 0 (8 * 2.5 + 2 * 0.5) / 10
    pm.update(t([[[0.5, 0.0, 2.0], [0.0, 1.0, 1.4]]]), t([[2.0, 5.0]]), "weighted_pointmap")
    torch.testing.assert_close(pm.X[0, 0], t([2.1, 0.0, 2.0]))
    torch.testing.assert_close(pm.C_sum, t([[10.0, 10.0]]))
    assert pm.N == 3


def test_weighted_spherical():
    pm = fused("weighted_spherical", [(X1, C1)])
    # pixel 0: points in the x-z plane (phi = 0): r = sqrt(5), sqrt(13); theta = atan2(x, z)
    r = (2 * math.sqrt(5) + 6 * math.sqrt(13)) / 8
    theta = (2 * math.atan2(1, 2) + 6 * math.atan2(3, 2)) / 8
    # pixel 1: in the y-z plane (phi = pi/2): r = sqrt(2), sqrt(10); theta = atan2(y, z)
    r1 = (4 * math.sqrt(2) + 1 * math.sqrt(10)) / 5
    theta1 = (4 * math.atan2(1, 1) + 1 * math.atan2(1, 3)) / 5
    expected = t([[[r * math.sin(theta), 0.0, r * math.cos(theta)],
                   [0.0, r1 * math.sin(theta1), r1 * math.cos(theta1)]]])
    torch.testing.assert_close(pm.X, expected)
    torch.testing.assert_close(pm.C_sum, t([[8.0, 5.0]]))
    assert pm.N == 2


def test_best_score_replaces_the_whole_map_only_when_the_median_confidence_is_higher():
    pm = fused("best_score", [(X1, C1)])
    # median(C1) = 1 (the lower middle of [1, 6]) is below the stored 2: nothing changes
    torch.testing.assert_close(pm.X, t(X0))
    torch.testing.assert_close(pm.C_mean, t(C0))
    assert pm.N == 2 and pm.score == 2.0
    pm.update(t(X1), t([[6.0, 5.0]]), "best_score")  # median 5 > 2: the whole map is replaced
    torch.testing.assert_close(pm.X, t(X1))
    torch.testing.assert_close(pm.C_mean, t([[6.0, 5.0]]))
    assert pm.N == 3 and pm.score == 5.0


def test_best_score_with_the_mean_score():
    pm = CanonicalPointmap.first(t(X0), t(C0), score="mean")
    assert pm.score == 3.0
    pm.update(t(X1), t(C1), "best_score", score="mean")  # mean(C1) = 3.5 > 3 (its median 1 would not be)
    torch.testing.assert_close(pm.X, t(X1))
    torch.testing.assert_close(pm.C_mean, t(C1))
    assert pm.score == 3.5


def test_map_score_rejects_an_unknown_score():
    assert map_score(t(C1), "median") == 1.0 and map_score(t(C1), "mean") == 3.5
    with pytest.raises(ValueError, match="unknown filtering_score 'max'.*median, mean"):
        CanonicalPointmap.first(t(X0), t(C0), score="max")


def test_first_keeps_the_first_tracked_observation():
    # MASt3R-SLAM's N_updates == 1 case: the first tracked observation replaces the initial map
    X2 = [[[7.0, 0.0, 7.0], [0.0, 7.0, 7.0]]]
    pm = fused("first", [(X1, C1), (X2, [[9.0, 9.0]])])
    torch.testing.assert_close(pm.X, t(X1))
    torch.testing.assert_close(pm.C_mean, t(C1))
    assert pm.N == 3 and pm.updates == 2


def test_recent_keeps_the_last_map():
    pm = fused("recent", [(X1, C1)])
    torch.testing.assert_close(pm.X, t(X1))
    torch.testing.assert_close(pm.C_mean, t(C1))
    assert pm.N == 2


def test_indep_conf_replaces_per_pixel_where_more_confident():
    pm = fused("indep_conf", [(X1, C1)])
    # pixel 0: 6 > 2, replaced; pixel 1: 1 < 4, kept
    torch.testing.assert_close(pm.X, t([[[3.0, 0.0, 2.0], [0.0, 1.0, 1.0]]]))
    torch.testing.assert_close(pm.C_mean, t([[6.0, 4.0]]))
    # the comparison is against the kept point's confidence, not the growing sum
    pm.update(t([[[9.0, 0.0, 9.0], [0.0, 9.0, 9.0]]]), t([[5.0, 4.5]]), "indep_conf")
    torch.testing.assert_close(pm.X, t([[[3.0, 0.0, 2.0], [0.0, 9.0, 9.0]]]))
    torch.testing.assert_close(pm.C_mean, t([[6.0, 4.5]]))
    assert pm.N == 3


@pytest.mark.parametrize("mode", FILTERING_MODES)
def test_non_finite_observations_change_nothing_at_their_pixels(mode):
    X = t([[[float("nan"), 0.0, 1.0], [0.0, 1.0, 3.0]]])
    C = t([[100.0, float("inf")]])  # pixel 0 has a NaN point, pixel 1 an infinite confidence
    pm = fused(mode, [(X, C)])
    assert torch.isfinite(pm.X).all() and torch.isfinite(pm.C_sum).all()
    torch.testing.assert_close(pm.X, t(X0))
    assert pm.N == 2
    if mode.startswith("weighted"):
        torch.testing.assert_close(pm.C_sum, t(C0))


def test_unknown_mode_is_an_error():
    pm = CanonicalPointmap.first(t(X0), t(C0))
    with pytest.raises(ValueError, match="unknown filtering_mode 'median'.*weighted_pointmap"):
        pm.update(t(X1), t(C1), "median")
