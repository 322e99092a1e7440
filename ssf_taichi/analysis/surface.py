"""Dynamic angle of the free surface of a 2D drum bed (thesis ch. 2, Fig. 2.5; docs/model.md
section 3.3).

Contract
--------
Pure numpy; reads grain positions (m, lab frame, (x, z) with z up) and radii, never simulation
state.

The surface is found column by column: the bed's horizontal extent (1st to 99th percentile of
the grain centres' x) is cut to its central `core` fraction, so that the curved ends where the
surface meets the wall do not count, and divided into columns of width `bin_width` (default 2 mean grain diameters). In
each column the grains are taken from the bottom up and the surface is the top (z + r) of the
last grain before a vertical gap wider than `gap` (default 2 mean diameters): grains in flight
above the bed or carried up by a baffle, separated from the bed by such a gap, do not count. The
angle is that of the least-squares line through the column tops, in degrees, counted positive when
the surface rises in the direction the drum wall moves at the bottom (omega > 0, counter-clockwise
in (x, z): the bed rises towards +x), so a rolling bed gives a positive angle whatever the sense
of rotation.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["surface_angle", "surface_points"]


def surface_points(x, radius, core: float = 0.6, bin_width: float | None = None, gap: float | None = None):
    """(column centres, surface heights) in m of the bed's free surface; see the module doc.

    x: grain positions (N, 2), m. radius: grain radii (N,) or a scalar, m. core: central fraction
    of the bed's horizontal extent that is used, in (0, 1]. Columns with no grain are left out."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"surface_points: x must have shape (N, 2), got {x.shape}")
    if not 0.0 < core <= 1.0:
        raise ValueError(f"surface_points: core must be in (0, 1], got {core}")
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(x),))
    if len(x) == 0:
        return np.zeros(0), np.zeros(0)
    d = 2.0 * float(r.mean())
    w = bin_width if bin_width is not None else 2.0 * d
    g = gap if gap is not None else 2.0 * d
    lo, hi = (float(q) for q in np.quantile(x[:, 0], [0.01, 0.99]))   # a few stray grains do not widen it
    mid, half = 0.5 * (lo + hi), 0.5 * core * (hi - lo)
    n_bins = max(1, int(math.floor(2 * half / w)))
    edges = mid - half + w * np.arange(n_bins + 1)
    k = np.searchsorted(edges, x[:, 0], side="right") - 1
    inside = (k >= 0) & (k < n_bins)
    top = x[:, 1] + r
    centres, heights = [], []
    for b in range(n_bins):
        tb = np.sort(top[inside & (k == b)])
        if len(tb) == 0:
            continue
        jumps = np.nonzero(np.diff(tb) > g)[0]
        heights.append(tb[jumps[0]] if len(jumps) else tb[-1])
        centres.append(0.5 * (edges[b] + edges[b + 1]))
    return np.asarray(centres), np.asarray(heights)


def surface_angle(x, radius, omega_sign: float = 1.0, core: float = 0.6, bin_width: float | None = None,
                  gap: float | None = None) -> float:
    """Angle (deg) of the least-squares line through the free surface (see the module doc);
    nan with fewer than 3 columns. omega_sign: sign of the drum's angular velocity (> 0:
    counter-clockwise in (x, z))."""
    c, h = surface_points(x, radius, core=core, bin_width=bin_width, gap=gap)
    if len(c) < 3:
        return float("nan")
    slope = np.polyfit(c, h, 1)[0]
    return math.degrees(math.atan(slope)) * (1.0 if omega_sign >= 0 else -1.0)
