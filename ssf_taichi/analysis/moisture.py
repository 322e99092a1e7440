"""Moisture gradients and water uptake read off the spray runs (thesis ch. 5, Figs. 5.9, 5.10;
docs/model.md section 6.6).

Contract
--------
Pure functions of the profile snapshots the water module writes (dicts with `total_uL` (slice
means, uL per grain), `sd_uL` (their standard deviations), `count` (grains per slice) and
`bed_mean_uL` (the mean over all grains)) and of the water totals over time; no state.

- gradient index G = max_k |m_k - M| / M: the largest relative departure of a sampled slice mean
  m_k from the bed mean M (empty slices are skipped);
- sampling scatter s = max_k 2 sd_k / sqrt(n_k) / M: the 95 % half-width of a slice mean from the
  grain-to-grain spread of the grains it averages (the model's counterpart of the thesis' error
  bars of triplicate samples; a sample averages several grains);
- the gradient is gone at the first snapshot time (from `after` on) from which G <= s at that
  and every later snapshot;
- levelling of a series (Fig. 5.10's absorbed volume during continuous spraying): the ratio of
  its least-squares slope in a late window to that in an early window (1 = straight line,
  0 = levelled off).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["gradient_index", "sampling_scatter", "gradient_gone_time", "slope_ratio"]


def _arrays(p: dict):
    m = np.asarray(p["total_uL"], float)
    sd = np.asarray(p["sd_uL"], float)
    n = np.asarray(p["count"], float)
    ok = (n > 0) & np.isfinite(m)
    return m[ok], sd[ok], n[ok], float(p["bed_mean_uL"])


def gradient_index(p: dict) -> float:
    """max_k |m_k - M| / M (-); nan when no slice holds a grain or the bed holds no water."""
    m, _sd, _n, mean = _arrays(p)
    if not len(m) or not mean > 0:
        return math.nan
    return float(np.max(np.abs(m - mean)) / mean)


def sampling_scatter(p: dict) -> float:
    """max_k 2 sd_k / sqrt(n_k) / M (-): the 95 % half-width of a slice mean, relative."""
    m, sd, n, mean = _arrays(p)
    if not len(m) or not mean > 0:
        return math.nan
    return float(np.max(2.0 * sd / np.sqrt(n)) / mean)


def gradient_gone_time(profiles: dict, after: float = 0.0) -> float | None:
    """First snapshot time t >= after (s) with G <= s there and at every later snapshot; None if
    the gradient is still there at the last one. profiles: {time_s: profile dict}."""
    times = sorted(float(t) for t in profiles if float(t) >= after)
    by_t = {float(t): v for t, v in profiles.items()}
    gone = None
    for t in times:
        p = by_t[t]
        if gradient_index(p) <= sampling_scatter(p):
            if gone is None:
                gone = t
        else:
            gone = None
    return gone


def slope_ratio(t, y, early: tuple, late: tuple) -> float:
    """Least-squares slope of y(t) over the `late` window (t0, t1) / that over `early` (-)."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)

    def slope(w):
        sel = (t >= w[0]) & (t <= w[1]) & np.isfinite(y)
        if sel.sum() < 2:
            raise ValueError(f"slope_ratio: fewer than 2 samples in the window {w} s")
        return np.polyfit(t[sel], y[sel], 1)[0]
    s0 = slope(early)
    if s0 == 0:
        raise ValueError(f"slope_ratio: the series is flat in the early window {early} s")
    return float(slope(late) / s0)
