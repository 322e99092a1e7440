"""The flowing layer and the wall slip of a rotating drum from stored positions (docs/model.md
section 3.5).

Contract
--------
`FlowingLayer(omega_rad_s, radius_m, wall_band_m, centre=(0, 0))` is fed frames in time order
(`add(t_s, x)`, x (N, 2) m in the lab frame, the drum turning counter-clockwise for omega > 0
as drum2d does). For each interval it takes every grain's angular rate about the drum axis in
units of the drum's, q = dtheta / (omega dt) (+1: turning with the drum as a solid body). A grain
enters the flowing layer when q < -0.5 (carried back down the slope, against the rotation, at
half the drum's rate or more) and leaves it when q > 0 (carried up with the drum again): the
hysteresis keeps grains at the edge of the layer from flickering in and out. `result()`:
  flowing_fraction    mean over the intervals of the fraction of grains in the layer,
  passes_per_rotation mean number of entries per grain and drum rotation (a grain in the layer
                      in the first interval counts as one entry),
  core_fraction       fraction of grains that never entered it,
  wall_rate           median over the intervals of the median q of the grains within
                      wall_band_m of the mantle and not in the layer: 1 when the bed turns with
                      the wall, < 1 when it slips along it,
  rotations, intervals.
Pure numpy; frames must be close enough that a grain turns by less than half a revolution
between two of them (the drum2d runs store every 0.01 rotation).
*Why:* mixing in a rolling drum happens in the flowing layer (thesis ch. 2: "mixing mainly
occurs at the surface of the bed"), so passes through it per rotation separate a difference in
kinematics from one in the entropy read-out; the thesis' small baffles "followed the same path
as the wheat grains and the wall", i.e. the bed turned with the wall, which wall_rate measures.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FlowingLayer"]

ENTER_BELOW = -0.5
LEAVE_ABOVE = 0.0


class FlowingLayer:
    def __init__(self, omega_rad_s: float, radius_m: float, wall_band_m: float, centre=(0.0, 0.0)):
        if not omega_rad_s:
            raise ValueError("omega_rad_s must be non-zero: a drum at rest has no flowing layer")
        if not radius_m > 0 or not 0 < wall_band_m < radius_m:
            raise ValueError(f"radius_m must be > 0 and 0 < wall_band_m < radius_m; got {radius_m}, {wall_band_m}")
        self.omega, self.R, self.band = float(omega_rad_s), float(radius_m), float(wall_band_m)
        self.c = np.asarray(centre, float)
        self._last = None
        self._fractions, self._wall = [], []
        self._entries = self._ever = self._state = None
        self._t0 = self._t1 = None

    def add(self, t_s: float, x) -> None:
        r = np.asarray(x, float) - self.c
        if self._last is None:
            self._last, self._t0 = (t_s, r), t_s
            return
        t_prev, r_prev = self._last
        dt = t_s - t_prev
        if not dt > 0:
            raise ValueError(f"frames must be in increasing time; got {t_prev} then {t_s}")
        cross = r_prev[:, 0] * r[:, 1] - r_prev[:, 1] * r[:, 0]
        dot = (r_prev * r).sum(1)
        q = np.arctan2(cross, dot) / (self.omega * dt)
        if self._state is None:
            self._state = np.zeros(len(q), bool)
            self._entries = np.zeros(len(q), np.int64)
            self._ever = np.zeros(len(q), bool)
        enter = ~self._state & (q < ENTER_BELOW)
        leave = self._state & (q > LEAVE_ABOVE)
        self._entries += enter
        self._state = (self._state | enter) & ~leave
        self._ever |= self._state
        self._fractions.append(float(self._state.mean()))
        wall = (np.hypot(r[:, 0], r[:, 1]) > self.R - self.band) & ~self._state
        if wall.any():
            self._wall.append(float(np.median(q[wall])))
        self._last, self._t1 = (t_s, r), t_s

    def result(self) -> dict:
        if not self._fractions:
            raise ValueError("at least two frames are needed")
        rot = abs(self.omega) * (self._t1 - self._t0) / (2 * np.pi)
        return dict(flowing_fraction=float(np.mean(self._fractions)),
                    passes_per_rotation=float(self._entries.mean() / rot),
                    core_fraction=float(1.0 - self._ever.mean()),
                    wall_rate=float(np.median(self._wall)) if self._wall else None,
                    rotations=float(rot), intervals=len(self._fractions))
