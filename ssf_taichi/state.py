"""Time-varying simulation state: the device fields of one run (Model/State split).

Contract: `State(model, real, predicted, rotation, predict_tangential)` allocates, for the N
grains and NG geometry particles of a frozen `Model`:
  x, v (N + NG, dim)   position (m) and velocity (m/s); geometry particles after the grains,
  radius (N + NG,) m, tag (N + NG,), inv_mass (N,) 1/kg, f (N, dim) N,
  v_est (N, dim)       predicted v(t) for the normal dashpot (only with a 'predicted' estimate),
  w, tq (N, s)         spin (rad/s) and torque (N m), s = 1 in 2D, 3 in 3D (only with rotation),
  inv_inertia (N,)     1/(kg m^2) (only with rotation), ov_track (N,) deepest overlap / contact
                       distance since the last guard check,
  geom_ref (NG, dim), geom_motion (NG,)  reference positions and motion index of geometry,
and loads the model's initial arrays. Physics modules declare their own per-grain fields with
`add(owner, name, dtype, components=1)`; the State allocates and records them (`fields()`), so
that the run can size, save and restore every field in one place; `grain_fields()` are those
with one entry per grain (what reordering moves). Nothing here runs a kernel.
"""

import numpy as np
import taichi as ti

from .constants import INERTIA_FACTOR


@ti.data_oriented
class State:
    def __init__(self, model, real, predicted: bool, rotation: bool, predict_tangential: bool):
        self.dim = d = model.dim
        self.n, self.ng = model.n_grains, model.n_geometry
        self.nt = self.n + self.ng
        self.real = real
        self.predicted, self.rotation = predicted, rotation
        self.predict_tangential = predict_tangential
        self.spin_n = 1 if d == 2 else 3
        N, NT = max(self.n, 1), max(self.nt, 1)
        self.x = ti.Vector.field(d, real, NT)
        self.v = ti.Vector.field(d, real, NT)
        self.f = ti.Vector.field(d, real, N)
        self.radius = ti.field(real, NT)
        self.inv_mass = ti.field(real, N)
        self.tag = ti.field(ti.i32, NT)
        self.ov_track = ti.field(real, N)
        self.v_est = ti.Vector.field(d, real, N) if predicted else None
        self.w = self.tq = self.w_est = self.inv_inertia = None
        if rotation:
            mk = lambda: ti.Vector.field(self.spin_n, real, N)  # 2D spin is a 1-vector
            self.w, self.tq = mk(), mk()
            self.w_est = mk() if predict_tangential else None
            self.inv_inertia = ti.field(real, N)
        self.geom_ref = ti.Vector.field(d, real, self.ng) if self.ng else None
        self.geom_motion = ti.field(ti.i32, self.ng) if self.ng else None
        self._module_fields: dict[tuple[str, str], tuple] = {}
        self._load(model)

    # -- module fields --------------------------------------------------------------------
    def add(self, owner: str, name: str, dtype, components: int = 1, size: int | None = None):
        """Allocate a per-grain field (size N unless given) for module `owner` and record it."""
        key = (owner, name)
        if key in self._module_fields:
            raise ValueError(f"field {name!r} of {owner!r} declared twice")
        n = max(self.n if size is None else int(size), 1)
        fld = ti.field(dtype, n) if components == 1 else ti.Vector.field(components, dtype, n)
        self._module_fields[key] = (fld, dtype, components, n, size is None)
        return fld

    def fields(self) -> dict:
        """Every field of the state: core fields by name, module fields as 'owner.name'."""
        core = {k: getattr(self, k) for k in ("x", "v", "f", "radius", "inv_mass", "tag", "ov_track",
                                              "v_est", "w", "tq", "w_est", "inv_inertia",
                                              "geom_ref", "geom_motion")
                if getattr(self, k) is not None}
        core.update({f"{o}.{n}": v[0] for (o, n), v in self._module_fields.items()})
        return core

    def grain_fields(self) -> list:
        """The fields with one entry per grain (core fields and module fields of the default
        size): what reordering the grains moves (reorder.py); geometry entries follow them."""
        core = [getattr(self, k) for k in ("x", "v", "f", "radius", "inv_mass", "tag", "ov_track",
                                           "v_est", "w", "tq", "w_est", "inv_inertia")]
        return ([f for f in core if f is not None]
                + [v[0] for v in self._module_fields.values() if v[4]])

    def nbytes(self) -> int:
        return sum(_field_bytes(fld) for fld in self.fields().values())

    # -- loading --------------------------------------------------------------------------
    def _load(self, model):
        n, ng, d = self.n, self.ng, self.dim
        NT = max(self.nt, 1)
        x = np.zeros((NT, d))
        v = np.zeros_like(x)
        r = np.zeros(NT)
        tag = np.zeros(NT, np.int32)
        x[:n], v[:n], r[:n], tag[:n] = model.x, model.v, model.radius, model.tag
        if ng:
            x[n:n + ng] = model.geometry_positions(0.0)
            r[n:n + ng], tag[n:n + ng] = model.geom_radius, model.geom_tag
            self.geom_ref.from_numpy(np.asarray(model.geom_ref, float))
            self.geom_motion.from_numpy(np.asarray(model.geom_motion, np.int32))
        self.x.from_numpy(x)
        self.v.from_numpy(v)
        self.radius.from_numpy(r)
        self.tag.from_numpy(tag)
        self.f.fill(0)
        self.ov_track.fill(0)
        self.set_mass(np.asarray(model.mass, float), r[:n])
        if self.predicted:
            self.v_est.from_numpy(v[:max(n, 1)])
        if self.rotation:
            w = np.zeros((max(n, 1), self.spin_n))
            w[:n] = np.asarray(model.w).reshape(n, self.spin_n)
            self.w.from_numpy(w)
            self.tq.fill(0)
            if self.predict_tangential:
                self.w_est.from_numpy(w)

    def set_mass(self, mass: np.ndarray, radius: np.ndarray):
        """Write inverse masses (and inertias, solid spheres) for the grains."""
        n = self.n
        im = np.ones(max(n, 1))
        im[:n] = 1.0 / mass
        self.inv_mass.from_numpy(im)
        if self.rotation:
            ii = np.ones(max(n, 1))
            ii[:n] = 1.0 / (INERTIA_FACTOR * mass * radius ** 2)
            self.inv_inertia.from_numpy(ii)


def _field_bytes(fld) -> int:
    """Bytes of a scalar, vector or matrix field."""
    import math
    comps = getattr(fld, "n", 1) * getattr(fld, "m", 1)
    return math.prod(fld.shape) * comps * (8 if fld.dtype in (ti.f64, ti.i64) else 4)
