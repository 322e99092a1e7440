"""Sampling particle scalar fields at sensors and along depth profiles (numpy only).

Contract:
  `point_means(x, values, points, radius)` -> (n_points,) mean of `values` (N,) over the grains
      whose centres x (N, dim) lie within `radius` (m) of each point (m, shape (n_points, dim)),
      or the nearest grain's value when none does (a sensor tip in a void reads its neighbour).
  `bed_axis(x, center)` -> unit vector (dim,) from the drum centre through the bed centroid: the
      normal of a drum bed's free surface (the chord is perpendicular to it in 2D).
  `depth_profile(x, values, radius_drum, n_bins, half_width, center, grain_radius)` -> dict
      depth_m (n_bins,) bin centres measured from the free surface inwards, along the bed axis,
      mean (n_bins,) of values, sd (n_bins,) their standard deviation (ddof 0), count (n_bins,): grains within `half_width` (m) of the axis line,
      binned in n_bins equal slices from the free surface to the wall (the thesis' four or five
      equidistant samples perpendicular to the bed surface, Fig. 5.2). Empty bins give NaN.
"""
from __future__ import annotations

import numpy as np


def point_means(x, values, points, radius: float) -> np.ndarray:
    x = np.asarray(x, float)
    v = np.asarray(values, float)
    pts = np.atleast_2d(np.asarray(points, float))
    out = np.full(len(pts), np.nan)
    if len(x) == 0:
        return out
    for k, p in enumerate(pts):
        d = np.linalg.norm(x - p, axis=1)
        sel = d <= radius
        out[k] = v[sel].mean() if sel.any() else v[np.argmin(d)]
    return out


def bed_axis(x, center=None) -> np.ndarray:
    x = np.asarray(x, float)
    c = np.zeros(x.shape[1]) if center is None else np.asarray(center, float)
    g = x.mean(0) - c
    n = np.linalg.norm(g)
    if n == 0:
        e = np.zeros(x.shape[1])
        e[-1] = -1.0
        return e
    return g / n


def depth_profile(x, values, radius_drum: float, n_bins: int, half_width: float,
                  center=None, grain_radius: float = 0.0) -> dict:
    x = np.asarray(x, float)
    v = np.asarray(values, float)
    c = np.zeros(x.shape[1]) if center is None else np.asarray(center, float)
    e = bed_axis(x, c)
    r = x - c
    s = r @ e                                   # distance along the bed axis from the centre
    lat = np.linalg.norm(r - np.outer(s, e), axis=1)
    band = lat <= half_width
    out = dict(depth_m=np.full(n_bins, np.nan), mean=np.full(n_bins, np.nan), sd=np.full(n_bins, np.nan),
               count=np.zeros(n_bins, int), axis=e)
    if not band.any():
        return out
    s0 = s[band].min() - grain_radius           # free surface on the axis line
    edges = np.linspace(s0, radius_drum, n_bins + 1)
    k = np.clip(np.searchsorted(edges, s[band], side="right") - 1, 0, n_bins - 1)
    vb = v[band]
    for b in range(n_bins):
        sel = k == b
        out["count"][b] = int(sel.sum())
        if sel.any():
            out["mean"][b] = vb[sel].mean()
            out["sd"][b] = vb[sel].std()
    out["depth_m"] = 0.5 * (edges[:-1] + edges[1:]) - s0
    return out
