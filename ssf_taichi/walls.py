"""Analytic walls behind one interface (docs/model.md section 2.1; taichi_elements-style colliders).

Contract: a wall is an object with
  - `query(x, t)` (`@ti.func`): for a particle centre x (m) at time t (s) returns
    `(gap, n, v_w)`: signed distance (m) from the wall surface to x along the unit normal n that
    points from the wall into the domain, and the velocity (m/s) of the wall material at the
    foot point. Overlap of a particle of radius r is `r - gap`.
  - `gap_np(x, t)` (numpy, shape (N, dim) -> (N,)): same gap on the host, used to refuse
    out-of-domain initial particles.
  - `drawables(t)`: outlines for the renderer; `describe()`: a JSON-able dict; `bounds()`:
    (lo, hi) of the region it encloses, or None if it encloses nothing on its own;
  - optionally `mu`: its own Coulomb coefficient (-), None for the material's mu_pw (Plane).
The kernel loops over a scene's walls with `ti.static`, so each wall type and its parameters are
compile-time constants and a scene pays only for the walls it has.
2D coordinates are (x, z) with z up; 3D are (x, y, z) with z up.
"""

import math
from dataclasses import dataclass, field

import numpy as np
import taichi as ti

from .errors import SSFInputError
from .motions import Rotation  # noqa: F401 - walls take a Motion; re-exported


def _unit(v) -> tuple:
    v = np.asarray(v, dtype=float)
    return tuple(float(c) for c in v / np.linalg.norm(v))


@ti.func
def rotation_velocity(rot: ti.template(), x):
    """Velocity (m/s) of the material point at x (m) of a body moving with motion `rot`."""
    return rot.velocity(x, 0.0)


@ti.data_oriented
class Plane:
    """Half-space wall: the domain is where (x - point) . normal > 0.

    point: a point on the plane (m); normal: into the domain; rotation: optional Rotation whose
    velocity the wall material has (drum end plates: friction against the turning plate).
    mu: Coulomb coefficient (-) of this wall, or None for the material's mu_pw (the viscous
    coefficient stays gamma_pw; mu = 0 makes a frictionless wall, e.g. drum end plates in a
    study of their effect on axial mixing).
    `extent`: optional half-size (m) for drawing only."""

    def __init__(self, point, normal, rotation: Rotation | None = None, name: str = "plane",
                 mu: float | None = None):
        self.point = tuple(float(c) for c in point)
        self.normal = _unit(normal)
        self.rotation = rotation
        self.moving = rotation is not None and rotation.omega != 0.0
        self.name = name
        self.dim = len(self.point)
        if mu is not None and not (math.isfinite(float(mu)) and mu >= 0):
            raise SSFInputError(f"wall {name!r}: friction mu must be a finite number >= 0 (or None "
                                f"for the material's mu_pw); got {mu}")
        self.mu = None if mu is None else float(mu)

    @ti.func
    def query(self, x, t):
        p = ti.Vector(self.point)
        n = ti.Vector(self.normal)
        gap = (x - p).dot(n)
        v = ti.zero(x)
        if ti.static(self.moving):
            v = rotation_velocity(self.rotation, x - gap * n)
        return gap, n, v

    def gap_np(self, x, t=0.0):
        return (np.asarray(x) - np.asarray(self.point)) @ np.asarray(self.normal)

    def drawables(self, t=0.0):
        if self.dim == 2:
            p, n = np.asarray(self.point), np.asarray(self.normal)
            tdir = np.array([-n[1], n[0]])
            a, b = p - 10 * tdir, p + 10 * tdir
            return [("segment", a[0], a[1], b[0], b[1])]
        return []

    def bounds(self):
        return None

    def describe(self):
        d = {"type": "plane", "name": self.name, "point_m": self.point, "normal": self.normal,
             "omega_rad_s": self.rotation.omega if self.rotation else 0.0}
        if self.mu is not None:   # only when set: the settled-bed cache keys of other walls stay
            d["mu"] = self.mu
        return d


@ti.data_oriented
class DrumMantle:
    """Inside of a cylinder (3D) or circle (2D) of `radius` (m) about `rotation.center`, turning
    with `rotation` (wall speed omega R at the mantle, Eq. 3.4). In 3D the axis is
    `rotation.axis`; the mantle is infinite along it (close it with two `Plane` end plates)."""

    def __init__(self, radius: float, rotation: Rotation, name: str = "mantle"):
        self.radius = float(radius)
        self.rotation = rotation
        self.name = name
        self.dim = rotation.dim

    @ti.func
    def query(self, x, t):
        c = ti.Vector(self.rotation.center)
        r = x - c
        if ti.static(self.dim == 3):
            a = ti.Vector(self.rotation.axis)
            r = r - r.dot(a) * a
        rho = r.norm()
        n = ti.zero(x)
        if rho > 0:
            n = -r / rho
        gap = self.radius - rho
        v = rotation_velocity(self.rotation, x - gap * n)
        return gap, n, v

    def gap_np(self, x, t=0.0):
        r = np.asarray(x, dtype=float) - np.asarray(self.rotation.center)
        if self.dim == 3:
            a = np.asarray(_unit(self.rotation.axis))
            r = r - np.outer(r @ a, a)
        return self.radius - np.linalg.norm(r, axis=1)

    def drawables(self, t=0.0):
        c = self.rotation.center
        return [("circle", c[0], c[-1], self.radius)]

    def bounds(self):
        c = np.asarray(self.rotation.center)
        R = self.radius
        if self.dim == 2:
            return c - R, c + R
        return None  # infinite along its axis: the end plates bound it

    def describe(self):
        return {"type": "drum_mantle", "name": self.name, "radius_m": self.radius,
                "center_m": self.rotation.center, "axis": _unit(self.rotation.axis),
                "omega_rad_s": self.rotation.omega}


@ti.data_oriented
class ConeMantle:
    """Inside of a cone about the z axis (3D): radius r_min at z_c - height/2, r_max at
    z_c + height/2 (the helical mixer, ch. 4). The gap of a centre at radius rho and height z is
    the perpendicular distance to the mantle, (R(z) - rho) cos(alpha), alpha the wall angle to
    the vertical, so the overlap of a grain of diameter sigma is sigma/2 - (R(z) - rho) cos(alpha)
    (Eq. 4.6); the normal points into the vessel, (-cos(alpha) e_rho, sin(alpha) e_z). Static."""

    def __init__(self, r_min: float, r_max: float, height: float, z_center: float = 0.0,
                 name: str = "cone"):
        self.r_min, self.r_max, self.height = float(r_min), float(r_max), float(height)
        self.z_center = float(z_center)
        self.slope = (self.r_max - self.r_min) / self.height          # tan(alpha)
        self.alpha = math.atan(self.slope)
        self.cos_a, self.sin_a = math.cos(self.alpha), math.sin(self.alpha)
        self.name = name
        self.dim = 3
        self.rotation = None

    def radius_at(self, z):
        return self.r_min + self.slope * (np.asarray(z, float) - self.z_center + 0.5 * self.height)

    @ti.func
    def query(self, x, t):
        rho = ti.sqrt(x[0] * x[0] + x[1] * x[1])
        R = self.r_min + self.slope * (x[2] - self.z_center + 0.5 * self.height)
        gap = (R - rho) * self.cos_a
        n = ti.zero(x)
        n[2] = self.sin_a
        if rho > 0:
            n[0] = -self.cos_a * x[0] / rho
            n[1] = -self.cos_a * x[1] / rho
        return gap, n, ti.zero(x)

    def gap_np(self, x, t=0.0):
        x = np.asarray(x, dtype=float)
        rho = np.hypot(x[:, 0], x[:, 1])
        return (self.radius_at(x[:, 2]) - rho) * self.cos_a

    def drawables(self, t=0.0):
        z0, z1 = self.z_center - 0.5 * self.height, self.z_center + 0.5 * self.height
        return [("segment", -self.r_min, z0, -self.r_max, z1), ("segment", self.r_min, z0, self.r_max, z1)]

    def bounds(self):
        return ((-self.r_max, -self.r_max, self.z_center - 0.5 * self.height),
                (self.r_max, self.r_max, self.z_center + 0.5 * self.height))

    def describe(self):
        return {"type": "cone_mantle", "name": self.name, "r_min_m": self.r_min, "r_max_m": self.r_max,
                "height_m": self.height, "z_center_m": self.z_center,
                "wall_angle_deg": math.degrees(self.alpha)}
