"""Prescribed rigid motions of walls and geometry particles (docs/model.md sections 1.5 and 2.3).

Contract (the `Motion` protocol): a motion is a frozen, hashable object with
  - `dim` (2 or 3),
  - `pose(t)` (`@ti.func`): the motion's state at time t (s) as a small vector (a rotation's
    cos and sin), computed once per step, and `place(pose, ref)` (`@ti.func`): where the
    material point whose position at t = 0 is `ref` (m) is in that pose;
    `position(ref, t) = place(pose(t), ref)`,
  - `velocity(x, t)` (`@ti.func`): velocity (m/s) of the material point now at x,
  - `position_np(ref, t)` / `velocity_np(x, t)`: the same on the host, arrays (N, dim),
  - `describe()`: a JSON-able dict.
The engine moves geometry particles with `position` (their velocity over a step is
(position(t + dt) - position(t)) / dt, exact for the chord) and walls report `velocity` at the
contact point. `Rotation` is the only motion the drums need; a helical blade is a Rotation about
the vertical axis; `Translation` shows the protocol for another kind (a plate pushed at a
constant velocity).
2D coordinates are (x, z) with z up; 3D are (x, y, z) with z up.
"""

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti


def _unit(v) -> tuple:
    v = np.asarray(v, dtype=float)
    return tuple(float(c) for c in v / np.linalg.norm(v))


@dataclass(frozen=True)
class Rotation:
    """Rigid rotation about an axis through `center` (m) at `omega` (rad/s, right-handed about
    `axis` in 3D; counter-clockwise in the x-z view in 2D). Angle at time t is omega * t."""
    center: tuple
    omega: float = 0.0
    axis: tuple = (0.0, 1.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(float(c) for c in self.center))
        object.__setattr__(self, "axis", _unit(self.axis))
        object.__setattr__(self, "omega", float(self.omega))

    @property
    def dim(self) -> int:
        return len(self.center)

    @property
    def moving(self) -> bool:
        return self.omega != 0.0

    # -- device ---------------------------------------------------------------------------
    @ti.func
    def pose(self, t):
        th = self.omega * t
        return ti.Vector([ti.cos(th), ti.sin(th)])

    @ti.func
    def position(self, ref, t):
        return self.place(self.pose(t), ref)

    @ti.func
    def place(self, pose, ref):
        c = ti.Vector(self.center)
        r = ref - c
        cs, sn = pose[0], pose[1]
        out = ref
        if ti.static(self.dim == 2):
            out = c + ti.Vector([cs * r[0] - sn * r[1], sn * r[0] + cs * r[1]])
        else:
            a = ti.Vector(self.axis)
            out = c + r * cs + a.cross(r) * sn + a * r.dot(a) * (1 - cs)
        return out

    @ti.func
    def velocity(self, x, t):
        r = x - ti.Vector(self.center)
        v = ti.zero(x)
        if ti.static(self.dim == 2):
            v = self.omega * ti.Vector([-r[1], r[0]])
        else:
            v = self.omega * ti.Vector(self.axis).cross(r)
        return v

    # -- host -----------------------------------------------------------------------------
    def position_np(self, x: np.ndarray, t: float) -> np.ndarray:
        """Positions (N, dim) of material points whose t=0 positions are x."""
        c = np.asarray(self.center)
        th = self.omega * t
        r = np.asarray(x, dtype=float) - c
        cs, sn = math.cos(th), math.sin(th)
        if self.dim == 2:
            return c + np.stack([cs * r[:, 0] - sn * r[:, 1], sn * r[:, 0] + cs * r[:, 1]], axis=1)
        a = np.asarray(self.axis)
        return c + r * cs + np.cross(a, r) * sn + np.outer(r @ a, a) * (1 - cs)

    rotate_np = position_np  # the name the drums and renderers use

    def velocity_np(self, x: np.ndarray, t: float = 0.0) -> np.ndarray:
        r = np.asarray(x, dtype=float) - np.asarray(self.center)
        if self.dim == 2:
            return self.omega * np.stack([-r[:, 1], r[:, 0]], axis=1)
        return self.omega * np.cross(np.asarray(self.axis), r)

    def describe(self) -> dict:
        return {"type": "rotation", "center_m": self.center, "axis": self.axis,
                "omega_rad_s": self.omega}


@dataclass(frozen=True)
class Translation:
    """Rigid translation at constant velocity `u` (m/s): position(ref, t) = ref + u t."""
    u: tuple

    def __post_init__(self):
        object.__setattr__(self, "u", tuple(float(c) for c in self.u))

    @property
    def dim(self) -> int:
        return len(self.u)

    @property
    def moving(self) -> bool:
        return any(c != 0.0 for c in self.u)

    @ti.func
    def pose(self, t):
        return ti.Vector([t, 0.0])

    @ti.func
    def place(self, pose, ref):
        return ref + ti.Vector(self.u) * pose[0]

    @ti.func
    def position(self, ref, t):
        return self.place(self.pose(t), ref)

    @ti.func
    def velocity(self, x, t):
        return ti.Vector(self.u) + ti.zero(x)

    def position_np(self, x, t):
        return np.asarray(x, float) + np.asarray(self.u) * t

    rotate_np = position_np

    def velocity_np(self, x, t=0.0):
        return np.broadcast_to(np.asarray(self.u), np.shape(x)).copy()

    def describe(self) -> dict:
        return {"type": "translation", "velocity_m_s": self.u}
