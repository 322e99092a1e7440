"""Model builder: host-side lists of grains, geometry particles and walls (Warp-style builder).

Contract: a scene calls `ModelBuilder(dim, material)`, adds grains (`add_grains`), prescribed-
motion geometry particles (`add_geometry`), walls (`add_wall`) and opt-in physics modules
(`add_module`), then `finalize()` validates everything (overlaps, out-of-domain particles,
radii against the grid cell) and returns an immutable `Model`. `Simulation(model)` turns it
into device fields. Nothing here touches Taichi fields, so a Model can be built before
`runtime.init()` and inspected in tests.
Shapes: positions (N, dim) m, velocities (N, dim) m/s, spins (N,) rad/s in 2D or (N, 3) in 3D,
radii (N,) m, masses (N,) kg, tags (N,) int.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .constants import SKIN_FRACTION
from .errors import SSFInputError
from .material import Material
from .walls import Rotation

from .constants import GRAVITY  # noqa: E402,F401 - re-exported (tests import model.GRAVITY)
SETTLED_OVERLAP_TOLERANCE = 0.5  # = Simulation's default overlap_limit


@dataclass(frozen=True)
class Model:
    """Frozen description of a simulation: what the scene built (grains' initial state, geometry,
    motions, walls, modules, grid box). Its arrays are read-only; a Simulation copies them into
    its State. Use `dataclasses.replace(model, ...)` for a variant."""
    dim: int
    material: Material
    x: np.ndarray
    v: np.ndarray
    w: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    tag: np.ndarray
    geom_ref: np.ndarray
    geom_radius: np.ndarray
    geom_motion: np.ndarray
    geom_tag: np.ndarray
    motions: list
    walls: list
    modules: list
    gravity: tuple
    lo: tuple
    hi: tuple
    cell_size: float
    cell_capacity: int
    info: dict = field(default_factory=dict)

    @property
    def n_grains(self) -> int:
        return len(self.x)

    @property
    def n_geometry(self) -> int:
        return len(self.geom_ref)

    def geometry_positions(self, t: float) -> np.ndarray:
        out = np.empty_like(self.geom_ref)
        for k, mot in enumerate(self.motions):
            sel = self.geom_motion == k
            if sel.any():
                out[sel] = mot.rotate_np(self.geom_ref[sel], t)
        return out

    def module(self, name):
        for m in self.modules:
            if m.name == name:
                return m
        return None


def geometry_per_cell(model: Model, h: float, n_poses: int = 16) -> int:
    """The most geometry particles in one grid cell of edge h (m): counted at `n_poses` poses
    over one turn of the fastest rotation (one pose if nothing turns) and for the 2^dim grids
    shifted by half a cell, since the geometry turns through the fixed grid. A helix or a sheet
    at an angle to the grid packs more particles into a cell than one along its axes."""
    if not model.n_geometry or not np.isfinite(model.geom_ref).all():
        return 0        # no geometry, or a bad one that the validation names
    om = max((abs(getattr(m, "omega", 0.0)) for m in model.motions), default=0.0)
    times = [0.0] if om == 0 else [2 * np.pi * k / (n_poses * om) for k in range(n_poses)]
    d = model.geom_ref.shape[1]
    shifts = np.array(np.meshgrid(*[(0.0, 0.5)] * d, indexing="ij")).reshape(d, -1).T
    best = 0
    for t in times:
        p = model.geometry_positions(t) / h
        for s in shifts:
            idx = np.floor(p + s).astype(np.int64)
            idx -= idx.min(axis=0)
            key = np.ravel_multi_index(idx.T, tuple(idx.max(axis=0) + 1))
            best = max(best, int(np.bincount(key).max()))
    return best


class ModelBuilder:
    def __init__(self, dim: int, material: Material, gravity: float = GRAVITY):
        if dim not in (2, 3):
            raise SSFInputError(f"dim must be 2 or 3; got {dim}")
        self.dim = dim
        self.material = material
        g = [0.0] * dim
        g[-1] = -float(gravity)
        self.gravity = tuple(g)
        self._grains = []
        self._geom = []
        self.motions: list[Rotation] = []
        self.walls = []
        self.modules = []
        self.info = {}

    # -- grains ---------------------------------------------------------------------------
    def add_grains(self, x, v=None, radius=None, mass=None, tag=None, w=None):
        x = np.atleast_2d(np.asarray(x, dtype=float))
        n = len(x)
        if x.size == 0:
            return self
        if x.shape[1] != self.dim:
            raise SSFInputError(f"grain positions must have shape (N, {self.dim}); got {x.shape}")
        mat = self.material
        arr = lambda a, default, shape: (np.broadcast_to(np.asarray(a, dtype=float), shape).copy()
                                         if a is not None else np.full(shape, default, dtype=float))
        wshape = (n,) if self.dim == 2 else (n, 3)
        self._grains.append(dict(
            x=x, v=arr(v, 0.0, (n, self.dim)), radius=arr(radius, mat.radius, (n,)),
            mass=arr(mass, mat.mass, (n,)), w=arr(w, 0.0, wshape),
            tag=(np.broadcast_to(np.asarray(tag, dtype=np.int32), (n,)).copy()
                 if tag is not None else np.zeros(n, np.int32))))
        return self

    # -- geometry particles ---------------------------------------------------------------
    def add_motion(self, rotation: Rotation) -> int:
        if rotation.dim != self.dim:
            raise SSFInputError(f"rotation centre must have {self.dim} components")
        self.motions.append(rotation)
        return len(self.motions) - 1

    def add_geometry(self, x_ref, radius=None, motion: int | None = None, tag: int = -1):
        """Geometry particles whose positions at time t are motions[motion] applied to x_ref."""
        x_ref = np.atleast_2d(np.asarray(x_ref, dtype=float))
        if x_ref.size == 0:
            return self
        if motion is None:
            motion = self.add_motion(Rotation(center=(0.0,) * self.dim, omega=0.0))
        n = len(x_ref)
        r = np.full(n, self.material.radius) if radius is None else np.broadcast_to(radius, (n,))
        self._geom.append(dict(x=x_ref, radius=np.asarray(r, float), motion=np.full(n, motion, np.int32),
                               tag=np.full(n, tag, np.int32)))
        return self

    def add_wall(self, wall):
        if wall.dim != self.dim:
            raise SSFInputError(f"wall {wall.name!r} is {wall.dim}D in a {self.dim}D model")
        self.walls.append(wall)
        return self

    def add_module(self, module):
        if any(m.name == module.name for m in self.modules):
            raise SSFInputError(f"physics module {module.name!r} added twice")
        self.modules.append(module)
        return self

    # -- finalise -------------------------------------------------------------------------
    def _cat(self, parts, key, shape_tail, dtype=float):
        if not parts:
            return np.zeros((0,) + shape_tail, dtype=dtype)
        return np.concatenate([p[key] for p in parts]).astype(dtype)

    def finalize(self, lo=None, hi=None, cell_size=None, cell_capacity: int | None = None,
                 check_overlap: bool = True, overlap_tolerance: float = 0.1) -> Model:
        """Validate and freeze. lo/hi: grid box (m); default from the walls' bounds.

        Initial overlaps deeper than `overlap_tolerance` x contact distance (grain pairs) or
        x diameter (walls), i.e. beyond what a settled bed carries, are refused with the
        offending particle ids.
        """
        d = self.dim
        g, q = self._grains, self._geom
        x = self._cat(g, "x", (d,))
        model = Model(
            dim=d, material=self.material, x=x, v=self._cat(g, "v", (d,)),
            w=self._cat(g, "w", () if d == 2 else (3,)), radius=self._cat(g, "radius", ()),
            mass=self._cat(g, "mass", ()), tag=self._cat(g, "tag", (), np.int32),
            geom_ref=self._cat(q, "x", (d,)), geom_radius=self._cat(q, "radius", ()),
            geom_motion=self._cat(q, "motion", (), np.int32), geom_tag=self._cat(q, "tag", (), np.int32),
            motions=list(self.motions), walls=list(self.walls), modules=list(self.modules),
            gravity=self.gravity, lo=(), hi=(), cell_size=0.0, cell_capacity=0, info=dict(self.info))
        if np.any(model.radius <= 0) or np.any(model.mass <= 0):
            raise SSFInputError("grain radius and mass must be > 0")
        if not np.all(np.isfinite(x)) or not np.all(np.isfinite(model.v)):
            raise SSFInputError("grain positions and velocities must be finite")
        # grid box
        if lo is None or hi is None:
            boxes = [w.bounds() for w in self.walls if w.bounds() is not None]
            pts = [x] if len(x) else []
            if len(model.geom_ref):
                pts.append(model.geom_ref)
            if boxes:
                blo = np.min([b[0] for b in boxes], axis=0)
                bhi = np.max([b[1] for b in boxes], axis=0)
            elif pts:
                allp = np.concatenate(pts)
                blo, bhi = allp.min(0), allp.max(0)
            else:
                blo, bhi = -np.ones(d), np.ones(d)
            lo = blo if lo is None else lo
            hi = bhi if hi is None else hi
        rmax = max(model.radius.max(initial=0), model.geom_radius.max(initial=0))
        if not rmax > 0:  # no particle at all (an empty drum): size the grid for the material's grains
            rmax = self.material.radius
        # default cell: the Verlet list's cut-off, a diameter plus the skin (plain floats: readable messages)
        h = float(cell_size) if cell_size else 2 * float(rmax) * (1.0 + SKIN_FRACTION)
        if h < 2 * rmax * (1 - 1e-9):
            raise SSFInputError(f"cell_size must be >= the largest diameter {2 * rmax:.4g} m; got {h:.4g} m")
        margin = h
        put = lambda k, v: object.__setattr__(model, k, v)  # noqa: E731 - building the frozen Model
        put("lo", tuple(float(c) - margin for c in np.asarray(lo, float)))
        put("hi", tuple(float(c) + margin for c in np.asarray(hi, float)))
        put("cell_size", h)
        if cell_capacity is None:
            # spheres of diameter >= 2 r_min in a cube of edge h, twice; a cell the geometry
            # cuts holds its geometry particles (counted over a turn) and half the grains
            rmin = min(model.radius.min(initial=rmax), model.geom_radius.min(initial=rmax))
            per_axis = int(np.floor(h / (2 * rmin * 0.8))) + 1
            cell_capacity = max(8, 2 * per_axis ** d)
            geo = geometry_per_cell(model, h)
            if geo:
                cell_capacity = max(cell_capacity, per_axis ** d + int(np.ceil(1.25 * geo)))
        put("cell_capacity", int(cell_capacity))
        if self.info.get("settled"):
            # grains from our own settling run carry the overlaps of a loaded bed (a grain resting
            # on a baffle tip under an arch: > 10 %); that run's guard bounded them by the run-time
            # overlap limit, which is what is checked here
            overlap_tolerance = max(overlap_tolerance, SETTLED_OVERLAP_TOLERANCE)
        self._validate(model, check_overlap, overlap_tolerance)
        for k in ("x", "v", "w", "radius", "mass", "tag", "geom_ref", "geom_radius", "geom_motion", "geom_tag"):
            getattr(model, k).flags.writeable = False
        return model

    def _validate(self, model: Model, check_overlap: bool, tol: float):
        x, r = model.x, model.radius
        if len(x) == 0:
            return
        # the grid's outer layer of cells is an empty margin: grains must start inside it
        eps_box = 1e-9 * model.cell_size
        lo = np.asarray(model.lo) + model.cell_size
        hi = np.asarray(model.hi) - model.cell_size
        out = np.where(np.any((x < lo - eps_box) | (x > hi + eps_box), axis=1))[0]
        if len(out):
            raise SSFInputError(f"{len(out)} grains lie outside the domain box "
                                f"{[round(float(c), 6) for c in lo]}..{[round(float(c), 6) for c in hi]} m "
                                f"(first: particle {out[0]} at {x[out[0]].round(5).tolist()})")
        for wall in model.walls:
            gap = wall.gap_np(x, 0.0)
            bad = np.where(r - gap > tol * 2 * r)[0]
            if len(bad):
                i = bad[0]
                raise SSFInputError(
                    f"{len(bad)} grains overlap or lie beyond wall {wall.name!r} at t = 0 "
                    f"(first: particle {i}, centre {gap[i]:.4g} m from the wall, radius {r[i]:.4g} m); "
                    f"allowed: overlap <= {tol:g} x diameter")
        if check_overlap:
            from scipy.spatial import cKDTree
            allx = np.concatenate([x, model.geometry_positions(0.0)]) if model.n_geometry else x
            allr = np.concatenate([r, model.geom_radius]) if model.n_geometry else r
            tree = cKDTree(allx)
            pairs = tree.query_pairs(2 * allr.max(), output_type="ndarray")
            if len(pairs):
                pairs = pairs[pairs[:, 0] < len(x)]
                dist = np.linalg.norm(allx[pairs[:, 0]] - allx[pairs[:, 1]], axis=1)
                limit = (allr[pairs[:, 0]] + allr[pairs[:, 1]]) * (1 - tol)
                bad = pairs[dist < limit]
                if len(bad):
                    i, j = bad[0]
                    raise SSFInputError(
                        f"{len(bad)} initial particle pairs overlap by more than {tol:.0%} of the "
                        f"contact distance (first: particles {i} and {j}); allowed: overlap <= "
                        f"{tol:.0%}. Use the fill-and-settle procedure or space the particles.")
