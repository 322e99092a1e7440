"""Initial packings for the fill-and-settle procedure (the thesis drops grains into the drum
and lets them settle) and for reading particle files.

Contract: lattice functions return the n lowest (smallest z) non-overlapping lattice sites
(m, shape (n, dim)) inside the region, at `spacing` x diameter, jittered by a seeded random
amount far smaller than the gap, and clear of any `exclude` particles (baffles). They raise
SSFInputError naming `n_particles` when the region cannot hold n grains.
`load_particle_file(path, dim)` reads CSV (header with x, y[, z], radius[, vx, vy, vz][, tag]) or NPZ
with the same keys; in 2D the columns are x and y (vertical) and are returned as (x, z).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import SSFInputError


def _lowest(points: np.ndarray, n: int, what: str, exclude=None, clearance=0.0) -> np.ndarray:
    if exclude is not None and len(exclude[0]) and len(points):
        from scipy.spatial import cKDTree
        ex, er = exclude
        tree = cKDTree(ex)
        dist, idx = tree.query(points, k=1)
        points = points[dist > er[idx] + clearance]
    if len(points) < n:
        raise SSFInputError(f"n_particles = {n} does not fit in the {what} at this spacing "
                            f"(room for {len(points)}); allowed: n_particles <= {len(points)}")
    order = np.lexsort((points[:, 0], points[:, -1]))
    return points[order[:n]]


def _jitter(points, d, rng, amount=0.02):
    return points + rng.uniform(-amount * d, amount * d, size=points.shape)


def hex_in_circle(radius: float, n: int, d: float, spacing: float = 1.04, center=(0.0, 0.0),
                  rng=None, exclude=None) -> np.ndarray:
    """2D hexagonal lattice inside a circle of `radius` (m) with grain diameter d (m)."""
    rng = rng or np.random.default_rng(0)
    s = spacing * d
    rows = int(2 * radius / (s * 0.866)) + 2
    cols = int(2 * radius / s) + 2
    j, i = np.meshgrid(np.arange(rows), np.arange(-cols // 2 - 1, cols // 2 + 2), indexing="ij")
    x = i * s + (j % 2) * s / 2
    z = -radius + d / 2 + j * s * 0.866
    pts = np.stack([x.ravel(), z.ravel()], 1)
    inside = np.hypot(pts[:, 0], pts[:, 1]) <= radius - 0.5 * s
    pts = _lowest(pts[inside], n, f"drum of radius {radius} m", exclude, 0.5 * s)
    return _jitter(pts, d, rng) + np.asarray(center)


def cubic_in_cylinder(radius: float, length: float, n: int, d: float, spacing: float = 1.04,
                      rng=None, exclude=None) -> np.ndarray:
    """3D simple-cubic lattice inside a cylinder about the y axis, |y| <= length/2."""
    rng = rng or np.random.default_rng(0)
    s = spacing * d
    ax = np.arange(-radius + 0.5 * s, radius, s)
    ay = np.arange(-length / 2 + 0.5 * s, length / 2 - 0.5 * s + 1e-12, s)
    X, Y, Z = np.meshgrid(ax, ay, ax, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    inside = np.hypot(pts[:, 0], pts[:, 2]) <= radius - 0.5 * s
    pts = _lowest(pts[inside], n, f"drum of radius {radius} m and length {length} m", exclude, 0.5 * s)
    return _jitter(pts, d, rng)


def cubic_in_cone(r_min: float, r_max: float, height: float, n: int, d: float, spacing: float = 1.15,
                  rng=None, exclude=None, jitter: float = 0.07) -> np.ndarray:
    """3D simple-cubic lattice inside a cone about the z axis (radius r_min at z = -height/2,
    r_max at +height/2), clear of the wall by half a lattice spacing, filled from the bottom.
    The jitter (x d, below half the gap between sites) breaks the lattice, so the grains settle
    into a random packing instead of stacking in columns."""
    rng = rng or np.random.default_rng(0)
    s = spacing * d
    ax = np.arange(-r_max + 0.5 * s, r_max, s)
    az = np.arange(-height / 2 + 0.5 * s, height / 2 - 0.5 * s + 1e-12, s)
    X, Y, Z = np.meshgrid(ax, ax, az, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    R = r_min + (r_max - r_min) / height * (pts[:, 2] + height / 2)
    cos_a = height / np.hypot(height, r_max - r_min)
    inside = (R - np.hypot(pts[:, 0], pts[:, 1])) * cos_a >= 0.5 * s
    pts = _lowest(pts[inside], n, f"cone of radii {r_min}..{r_max} m and height {height} m", exclude, 0.5 * s)
    return _jitter(pts, d, rng, min(jitter, 0.45 * (spacing - 1.0)))


def lattice_in_box(lo, hi, n: int, d: float, spacing: float = 1.04, rng=None) -> np.ndarray:
    """Square (2D) or cubic (3D) lattice in the box lo..hi (m), filled from the floor up."""
    rng = rng or np.random.default_rng(0)
    s = spacing * d
    axes = [np.arange(l + 0.5 * s, h - 0.5 * s + 1e-12, s) for l, h in zip(lo, hi)]
    if any(len(a) == 0 for a in axes):
        raise SSFInputError("box is smaller than one grain diameter; enlarge box size")
    grids = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([g.ravel() for g in grids], 1)
    return _jitter(_lowest(pts, n, f"box {tuple(lo)}..{tuple(hi)} m"), d, rng)


def load_particle_file(path: str | Path, dim: int) -> dict:
    """Read grains from CSV or NPZ. Returns dict x (N, dim), radius (N,), v (N, dim) or None,
    tag (N,) or None."""
    path = Path(path)
    if not path.exists():
        raise SSFInputError(f"init_file {str(path)!r} does not exist")
    if path.suffix.lower() == ".npz":
        data = dict(np.load(path))
    elif path.suffix.lower() in (".csv", ".txt"):
        arr = np.genfromtxt(path, delimiter=",", names=True)
        if arr.dtype.names is None:
            raise SSFInputError(f"init_file {path}: needs a header row naming x, y[, z], radius")
        data = {k: np.atleast_1d(arr[k]) for k in arr.dtype.names}
    else:
        raise SSFInputError(f"init_file must be .csv or .npz; got {path.name!r}")
    names = ["x", "y", "z"][:dim]
    missing = [k for k in names + ["radius"] if k not in data]
    if missing:
        raise SSFInputError(f"init_file {path}: missing column(s) {', '.join(missing)}; "
                            f"expected {', '.join(names)}, radius and optional v{'/v'.join(names)}")
    x = np.stack([np.asarray(data[k], float) for k in names], 1)
    vnames = ["v" + k for k in names]
    v = np.stack([np.asarray(data[k], float) for k in vnames], 1) if all(k in data for k in vnames) else None
    r = np.asarray(data["radius"], float)
    if np.any(r <= 0) or not np.all(np.isfinite(x)):
        raise SSFInputError(f"init_file {path}: radius must be > 0 and positions finite")
    tag = np.asarray(data["tag"], np.int32) if "tag" in data else None
    return dict(x=x, radius=r, v=v, tag=tag)
