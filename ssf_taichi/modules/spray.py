"""Where sprayed water lands (docs/model.md section 6.3, thesis ch. 5): 2D ray casting, numpy only.

Contract:
  `SprayParams` (frozen): rate, on/off times, nozzle position, rays and the wall share.
  `surface_weights(x, r, nozzle, n_rays, upper_half)` -> (N,) spray weights summing to 1 (or all
      zero if no ray hits a grain): `n_rays` rays leave the nozzle evenly over 360 degrees and each
      wets the first grain it meets, so a grain's weight is the angle it shows the nozzle: shielded
      grains get less or nothing (the thesis' "more and less shielded" surface particles). With
      `upper_half`, only the rays whose hit point lies in the higher half of the wetted surface
      (hit height >= the median over the hitting rays) count: the nozzles cover the upper half.
  `deposit(params, x, r, wall_ids, t0, t1)` -> (N,) volumes (m^3) landing in [t0, t1): the sprayed
      volume rate * |[t0,t1) & [t_on,t_off)| split (1 - wall_fraction) over the surface weights and
      wall_fraction equally over `wall_ids` (grains touching the wall; the nozzles also wet the
      wall); a share with no receiver goes to the other, so the sum is exactly the sprayed volume
      (to round-off) whenever any grain receives.
Ray casting is 2D (discs in the x-z plane); a 3D bed raises SSFInputError.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import SSFInputError


@dataclass(frozen=True)
class SprayParams:
    """rate_m3_s: sprayed volume rate, m^3/s (the 2D model's: experimental rate x N_model /
    N_experiment). t_on_s, t_off_s: spraying window, s. nozzle: (x, z) m (the hollow drum axis).
    n_rays: rays over 360 degrees (exposure resolution). wall_fraction: share of the spray that
    lands on grains touching the wall, - (**Decision**, the thesis gives no split: 0.2).
    upper_half: restrict the surface spray to the higher half of the wetted surface.
    walls: names of the walls whose contact grains receive the wall share (None: all)."""
    rate_m3_s: float
    t_on_s: float = 0.0
    t_off_s: float = math.inf
    nozzle: tuple = (0.0, 0.0)
    n_rays: int = 1440
    wall_fraction: float = 0.2
    upper_half: bool = True
    walls: tuple | None = None

    def __post_init__(self):
        if self.rate_m3_s < 0:
            raise SSFInputError(f"spray rate must be >= 0 m^3/s; got {self.rate_m3_s}")
        if not 0.0 <= self.wall_fraction <= 1.0:
            raise SSFInputError(f"spray wall_fraction must be in [0, 1]; got {self.wall_fraction}")
        if self.n_rays < 8:
            raise SSFInputError(f"spray n_rays must be >= 8; got {self.n_rays}")
        if self.t_off_s < self.t_on_s:
            raise SSFInputError(f"spray t_off = {self.t_off_s} s is before t_on = {self.t_on_s} s")

    def volume(self, t0: float, t1: float) -> float:
        """Volume (m^3) sprayed during [t0, t1)."""
        return self.rate_m3_s * max(0.0, min(t1, self.t_off_s) - max(t0, self.t_on_s))


def first_hits(x, r, nozzle, n_rays: int):
    """For rays at angles 2 pi k / n_rays from `nozzle`: index of the first grain hit (-1: none)
    and the hit point (n_rays, 2). Each grain is tested only against the rays inside the angle it
    subtends (a few per grain), so the cost is O(N) rather than O(N n_rays)."""
    x = np.asarray(x, float)
    r = np.asarray(r, float)
    if x.ndim != 2 or x.shape[1] != 2:
        raise SSFInputError("spray ray casting is 2D only (discs in the x-z plane)")
    p = np.asarray(nozzle, float)
    step = 2 * np.pi / n_rays
    ang = step * np.arange(n_rays)
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    c = x - p
    dist = np.hypot(c[:, 0], c[:, 1])
    ok = dist > r                                     # a grain around the nozzle is skipped
    theta = np.arctan2(c[:, 1], c[:, 0])
    half = np.arcsin(np.clip(r / np.where(ok, dist, 1.0), 0.0, 1.0))
    k_lo = np.ceil((theta - half) / step).astype(np.int64)
    k_hi = np.floor((theta + half) / step).astype(np.int64)
    cnt = np.where(ok, np.maximum(k_hi - k_lo + 1, 0), 0)
    gi = np.repeat(np.arange(len(x)), cnt)
    k = k_lo[gi] + np.arange(len(gi)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    k %= n_rays
    b = (dirs[k] * c[gi]).sum(1)                      # projection on the ray
    h2 = (c[gi] ** 2).sum(1) - b * b                  # squared miss distance
    rr = r[gi] ** 2
    hit_ok = (h2 <= rr) & (b > 0)
    t = np.where(hit_ok, b - np.sqrt(np.maximum(rr - h2, 0.0)), np.inf)
    hit = np.full(n_rays, -1)
    dist_hit = np.full(n_rays, np.inf)
    if len(t):
        order = np.lexsort((t, k))                    # by ray, nearest first
        first = order[np.r_[True, k[order][1:] != k[order][:-1]]]
        good = np.isfinite(t[first])
        hit[k[first][good]] = gi[first][good]
        dist_hit[k[first][good]] = t[first][good]
    pts = p + dirs * np.where(np.isfinite(dist_hit), dist_hit, 0.0)[:, None]
    return hit, pts


def surface_weights(x, r, nozzle, n_rays: int, upper_half: bool = True) -> np.ndarray:
    n = len(x)
    w = np.zeros(n)
    if n == 0:
        return w
    hit, pts = first_hits(x, r, nozzle, n_rays)
    use = hit >= 0
    if upper_half and use.any():
        z = pts[use, 1]
        use &= pts[:, 1] >= np.median(z)
    if use.any():
        np.add.at(w, hit[use], 1.0)
        w /= w.sum()
    return w


def deposit(params: SprayParams, x, r, wall_ids, t0: float, t1: float) -> np.ndarray:
    n = len(x)
    out = np.zeros(n)
    vol = params.volume(t0, t1)
    if vol == 0.0 or n == 0:
        return out
    w = surface_weights(x, r, params.nozzle, params.n_rays, params.upper_half)
    wall_ids = np.unique(np.asarray(wall_ids, int))
    f_wall = params.wall_fraction
    if len(wall_ids) == 0:
        f_wall = 0.0
    if not w.any():
        f_wall = 1.0 if len(wall_ids) else 0.0
    out += (1.0 - f_wall) * vol * w
    if f_wall > 0:
        out[wall_ids] += f_wall * vol / len(wall_ids)
    return out
