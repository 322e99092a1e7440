"""Geometry-particle arrays for drum internals (docs/model.md section 2.3).

Contract: functions return reference positions (m, shape (M, dim)) of overlapping geometry
particles at t = 0 in the drum frame (2D: (x, z) about the drum centre; 3D: drum axis along y,
centre at the origin). Particles sit `spacing` x d apart so that the surface a grain feels is
smooth to within a small fraction of d. Shapes:
  - straight baffles: `n` plates normal to the mantle, evenly spaced in angle starting at the
    top (angle pi/2), reaching from the wall inwards by `height`, one particle thick (about
    the 5 mm plates of ch. 2); 3D plates run the full drum length.
  - curved baffles (ch. 3, a Decision, docs/model.md section 2.3): a helical strip on the
    mantle of radial height `height` whose angular position turns by `twist` (default a quarter
    turn) over the drum length, i.e. theta(y) = theta0 + twist * (y / L + 1/2).
"""
from __future__ import annotations

import numpy as np


def _radial_line(R, height, d, spacing):
    s = spacing * d
    r_out = R - 0.5 * d
    r_in = max(R - height + 0.5 * d, 0.5 * d)
    n = max(1, int(np.ceil((r_out - r_in) / s)) + 1)
    return np.linspace(r_out, r_in, n)


def straight_2d(R: float, n: int, height: float, d: float, spacing: float = 0.5) -> np.ndarray:
    if n <= 0 or height <= 0:
        return np.zeros((0, 2))
    rho = _radial_line(R, height, d, spacing)
    out = []
    for k in range(n):
        th = np.pi / 2 + 2 * np.pi * k / n
        out.append(np.stack([rho * np.cos(th), rho * np.sin(th)], 1))
    return np.concatenate(out)


def straight_3d(R: float, L: float, n: int, height: float, d: float, spacing: float = 0.5) -> np.ndarray:
    if n <= 0 or height <= 0:
        return np.zeros((0, 3))
    rho = _radial_line(R, height, d, spacing)
    s = spacing * d
    ys = np.linspace(-L / 2 + 0.5 * d, L / 2 - 0.5 * d, max(2, int(np.ceil((L - d) / s)) + 1))
    out = []
    for k in range(n):
        th = np.pi / 2 + 2 * np.pi * k / n
        Rr, Y = np.meshgrid(rho, ys, indexing="ij")
        out.append(np.stack([Rr.ravel() * np.cos(th), Y.ravel(), Rr.ravel() * np.sin(th)], 1))
    return np.concatenate(out)


def curved_3d(R: float, L: float, n: int, height: float, d: float, twist: float = np.pi / 2,
              spacing: float = 0.5) -> np.ndarray:
    if n <= 0 or height <= 0:
        return np.zeros((0, 3))
    rho = _radial_line(R, height, d, spacing)
    s = spacing * d
    # arc length along the helix at the mantle is longer than L: sample finely enough there
    helix_len = np.hypot(L, twist * R)
    ys = np.linspace(-L / 2 + 0.5 * d, L / 2 - 0.5 * d, max(2, int(np.ceil(helix_len / s)) + 1))
    out = []
    for k in range(n):
        th0 = np.pi / 2 + 2 * np.pi * k / n
        Rr, Y = np.meshgrid(rho, ys, indexing="ij")
        th = th0 + twist * (Y / L + 0.5)
        th = th.ravel()
        out.append(np.stack([Rr.ravel() * np.cos(th), Y.ravel(), Rr.ravel() * np.sin(th)], 1))
    return np.concatenate(out)
