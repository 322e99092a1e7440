"""Moisture-gradient read-outs of the spray runs (ssf_taichi.analysis.moisture) and the slice
spread of the depth profile (modules.sampling), on synthetic data with known answers."""
import math

import numpy as np
import pytest

from ssf_taichi.analysis import gradient_gone_time, gradient_index, sampling_scatter, slope_ratio
from ssf_taichi.modules.sampling import depth_profile


def prof(means, sds, counts, bed):
    return dict(total_uL=means, sd_uL=sds, count=counts, bed_mean_uL=bed)


def test_gradient_index_and_scatter_values():
    p = prof([2.0, 1.0, 1.5, np.nan], [0.4, 0.2, 0.3, np.nan], [16, 25, 4, 0], 1.6)
    assert gradient_index(p) == pytest.approx(0.6 / 1.6, rel=1e-12)          # the top slice
    # 2 sd / sqrt(n): 0.2, 0.08, 0.3 -> the largest, over the bed mean
    assert sampling_scatter(p) == pytest.approx(0.3 / 1.6, rel=1e-12)
    assert math.isnan(gradient_index(prof([1.0], [0.1], [0], 1.0)))            # no grain sampled
    assert math.isnan(sampling_scatter(prof([1.0], [0.1], [3], 0.0)))          # no water


def test_gradient_gone_time_needs_every_later_snapshot():
    flat = prof([1.0, 1.02], [0.2, 0.2], [10, 10], 1.0)     # G 0.02 <= s 0.126
    steep = prof([1.5, 0.5], [0.1, 0.1], [10, 10], 1.0)     # G 0.5 > s 0.063
    assert gradient_gone_time({80: steep, 180: steep, 240: flat, 480: flat}, after=80) == 240
    assert gradient_gone_time({80: steep, 180: flat, 240: steep, 480: flat}) == 480
    assert gradient_gone_time({80: steep, 240: steep}) is None
    assert gradient_gone_time({40: flat, 80: steep, 120: flat}, after=80) == 120


def test_slope_ratio_of_a_levelling_series():
    t = np.linspace(0, 160, 161)
    y = 10 * (1 - np.exp(-t / 30))                          # levels off
    r = slope_ratio(t, y, (0, 40), (120, 160))
    expected = (np.polyfit(t[120:], y[120:], 1)[0]) / np.polyfit(t[:41], y[:41], 1)[0]
    assert r == pytest.approx(expected, rel=1e-12) and r < 0.1
    assert slope_ratio(t, 3 * t + 1, (0, 40), (120, 160)) == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(ValueError, match="fewer than 2"):
        slope_ratio(t, y, (0, 40), (200, 300))


def test_depth_profile_slice_spread():
    """Grains on the bed axis (vertical, below the centre) in 2 slices: the mean and sd of each."""
    z = -np.linspace(0.05, 0.14, 10)
    x = np.column_stack([np.zeros(10), z])
    v = np.arange(10.0)
    out = depth_profile(x, v, 0.15, 2, 0.01, grain_radius=0.0)
    # slices from the surface (z = -0.05) to the wall (0.15 from the centre): 0.05 m each
    sel = [(-z - 0.05) < 0.05, (-z - 0.05) >= 0.05]
    for b in range(2):
        assert out["count"][b] == sel[b].sum()
        assert out["mean"][b] == pytest.approx(v[sel[b]].mean(), rel=1e-12)
        assert out["sd"][b] == pytest.approx(v[sel[b]].std(), rel=1e-12)
