"""Force terms: what the step body sums (docs/model.md section 1).

Contract: a force term is a `@ti.data_oriented` object with
  - `name` (str) and `bind(sim)`: called once by the Simulation, which passes itself (state
    fields `sim.s`, neighbour list `sim.nl`, material, dt); the term allocates what it needs,
  - `apply(t, dt)` (`@ti.func` of top-level loops): ADD its forces (N) into `s.f[i]` and torques
    (N m) into `s.tq[i]` of the grains (the Simulation has set f = m g and tq = 0 before the
    first term); it may read every state field and must not move particles,
  - `stats(i, t, dt)` (`@ti.func`, optional through `has_stats`): (deepest overlap / contact
    distance, contacts with tangential slip, of them in the viscous branch) of grain i, for the
    diagnostics pass only (never in the step),
  - `dt_limit(material)` (s or None): a bound on the DEM step this term's stiffness imposes,
  - `per_grain` (bool; `PerGrainTerm` sets it) with `add_grain(i, t, dt)` and `finish_grain(i)`
    (`@ti.func`s): the same forces one grain at a time, writing only grain i's own entries (and slots it owns), for the
    parallel kernel's fused loops (`add_grain` in the force loop, `finish_grain` in the
    integration loop, after every `add_grain`); terms without it keep their own loop there.
The Simulation sums a compile-time list of terms; a physics module adds its own terms through
`PhysicsModule.force_terms(model)` without editing the engine.

Terms here: `PairContacts` (grain-grain, each pair once along the Verlet list; reactions stored
directly in serial kernels, gathered through the reverse list in parallel ones, both
reproducible), `GeometryContacts` (grains against prescribed-motion geometry particles;
`normal_only` for blades), `WallContacts` (analytic walls of the model), `ExternalForce` (a
per-grain force field a module writes). All use the pure laws of contact.py.
"""

import taichi as ti

from .contact import normal_force, spin_velocity, tangential_force, torque, viscous_coefficient
from .material import BED_FACTOR
from .neighbours import PART_STRIDE


@ti.data_oriented
class ForceTerm:
    name = "term"
    has_stats = False
    per_grain = False

    def bind(self, sim) -> None:
        self.sim = sim
        self.s = sim.s
        self.mat = sim.material

    def dt_limit(self, material) -> float | None:
        return None

    def nbytes(self) -> int:
        return 0


@ti.data_oriented
class PerGrainTerm(ForceTerm):
    """A term that computes grain by grain (`add_grain`); `apply` is its own loop over them."""
    per_grain = True

    @ti.func
    def finish_grain(self, i):
        pass

    @ti.func
    def apply(self, t, dt):
        for i in range(self.s.n):
            self.add_grain(i, t, dt)


@ti.data_oriented
class _ContactTerm(PerGrainTerm):
    """Shared contact evaluation: normal spring-dashpot plus regularised Coulomb friction."""
    has_stats = True
    track_overlap = True
    geometry_term = False   # contacts with geometry particles (their friction: Material.geometry_friction)

    def bind(self, sim):
        super().bind(sim)
        self.nl = sim.nl
        m = self.mat
        self.bed = BED_FACTOR[bool(m.rotation)]
        self.spin_factor = m.spin_factor

    @ti.func
    def vel_n(self, i):
        """Grain velocity used by the normal dashpot (lagged or predicted, Material)."""
        v = self.s.v[i]
        if ti.static(self.s.predicted):
            v = self.s.v_est[i]
        return v

    @ti.func
    def vel_t(self, i):
        """Grain velocity used by the tangential law (lagged unless 'predicted_all')."""
        v = self.s.v[i]
        if ti.static(self.s.predict_tangential):
            v = self.s.v_est[i]
        return v

    @ti.func
    def spin(self, i):
        w = self.s.w[i]
        if ti.static(self.s.predict_tangential):
            w = self.s.w_est[i]
        return w

    @ti.func
    def scan(self, i, t, dt):
        """(force, torque, deepest overlap, slipping contacts, viscous contacts) of grain i from
        this term; terms that visit each contact from one grain only implement it."""
        raise NotImplementedError

    @ti.func
    def add_to_grain(self, i, fi, tqi, ov):
        """Add a term's force and torque on grain i and track its deepest overlap. Plain
        load-and-store, not `+=` (an atomic in a parallel loop): only grain i's own loop
        iteration writes its entries."""
        s = self.s
        s.f[i] = s.f[i] + fi
        if ti.static(s.rotation):
            s.tq[i] = s.tq[i] + tqi
        if ti.static(self.track_overlap):
            s.ov_track[i] = ti.max(s.ov_track[i], ov)

    @ti.func
    def add_grain(self, i, t, dt):
        fi, tqi, ov, _nt, _nv = self.scan(i, t, dt)
        self.add_to_grain(i, fi, tqi, ov)

    @ti.func
    def stats(self, i, t, dt):
        _f, _tq, ov, nt, nv = self.scan(i, t, dt)
        return ov, nt, nv

    @ti.func
    def law(self, delta, n, vrel_n, vrel_t, mu, g, normal_only: ti.template()):
        """(contact force on i, tangential part, 1 if viscous branch, 1 if slipping);
        g: the viscous coefficient for this step (kg/s)."""
        fn = normal_force(delta, vrel_n.dot(n), self.mat.k_n, self.mat.eta_n,
                          ti.static(self.mat.clamp_normal))
        ft = ti.zero(n)
        visc = 0
        has_t = 0
        if ti.static(not normal_only):
            vt = vrel_t - vrel_t.dot(n) * n
            f_cap = fn   # Coulomb cap mu |F_n| (thesis Eq. 2.4) or mu max(F_n, 0) (Material.friction_cap)
            if ti.static(self.mat.friction_cap == "compressive"):
                f_cap = ti.max(fn, 0.0)
            ft, visc = tangential_force(vt, f_cap, mu, g)
            if vt.norm_sqr() > 0:
                has_t = 1
        return fn * n + ft, ft, visc, has_t

    @ti.func
    def gamma_step(self, kind: ti.template(), i, im_j, dt):
        """Viscous coefficient (kg/s) over this step for a contact of grain i (kind 0: with a
        grain of inverse mass im_j, 1: with a wall or geometry particle): precomputed by the
        Simulation when all grains have one mass, else per contact (contact.viscous_coefficient)."""
        grain_pair = ti.static(kind == 0 or (self.geometry_term and self.mat.geometry_friction == "grain"))
        gamma = self.mat.gamma_pp if ti.static(grain_pair) else self.mat.gamma_pw
        g = gamma
        # the table holds [grain pair, wall material]; grain material against an infinite-mass
        # body is the explicit gamma_pp (= table[0]) or, exponential, computed per contact
        if ti.static((self.sim.uniform_mass or not self.mat.exponential_friction)
                     and not (kind == 1 and grain_pair and self.mat.exponential_friction)):
            g = self.sim.gamma_eff[ti.static(0 if grain_pair else 1)]
        else:
            inv_m_t = (self.s.inv_mass[i] + im_j) * ti.static(self.spin_factor)
            g = viscous_coefficient(gamma, inv_m_t, dt, self.bed, True)
        return g

    @ti.func
    def with_body(self, i, j, dt, kind: ti.template(), normal_only: ti.template()):
        """Contact of grain i with particle j (kind 0: a grain, its spin counts; kind 1: a
        geometry particle, infinite mass, no spin). Returns (in contact, force on i, n x F_t,
        overlap / contact distance, viscous flag, slipping flag). Partner velocities are read
        only for touching pairs."""
        s = self.s
        dx = s.x[i] - s.x[j]
        ri = s.radius[i]
        rj = s.radius[j]
        rs = ri + rj
        d2 = dx.norm_sqr()
        fc = ti.zero(dx)
        tn = ti.Vector.zero(s.real, s.spin_n)
        ov = 0.0
        visc = 0
        has_t = 0
        hit = 0
        if d2 < rs * rs and d2 > 0:
            hit = 1
            dist = ti.sqrt(d2)
            n = dx / dist
            delta = rs - dist
            vj_n = s.v[j]
            vj_t = vj_n
            im_j = 0.0
            mu = self.mat.mu_pw
            if ti.static(kind == 1 and self.geometry_term and self.mat.geometry_friction == "grain"):
                mu = self.mat.mu_pp
            if ti.static(kind == 0):
                vj_n = self.vel_n(j)
                vj_t = self.vel_t(j)
                im_j = s.inv_mass[j]
                mu = self.mat.mu_pp
            vrel_t = self.vel_t(i) - vj_t
            if ti.static(s.rotation):
                vrel_t += spin_velocity(self.spin(i), -ri * n)
                if ti.static(kind == 0):
                    vrel_t -= spin_velocity(self.spin(j), rj * n)
            g = self.gamma_step(kind, i, im_j, dt)
            fc_, ft, visc_, has_t_ = self.law(delta, n, self.vel_n(i) - vj_n, vrel_t, mu, g, normal_only)
            fc, visc, has_t = fc_, visc_, has_t_
            if ti.static(s.rotation):
                tn = torque(n, ft)
            ov = delta / rs
        return hit, fc, tn, ov, visc, has_t


@ti.data_oriented
class PairContacts(_ContactTerm):
    """Grain-grain contacts along the half Verlet list (mu_pp, gamma_pp). Reactions on j: stored
    directly (serial kernel), kept per pair and gathered (gather=True, the parallel kernel), or,
    for the partitioned kernel (ghost = P partitions of the VerletList), stored directly when j
    lies in i's partition (only that partition's task writes its grains) and otherwise into i's
    partition's ghost buffer gf / gt[home_i * N + j], which j's partition adds and zeroes after
    the barrier (`finish_grain`) up to the highest grain that received one (gmax). Pairs have
    j > i, so ghosts only go to later partitions."""
    name = "pairs"

    #: what only the parallel (gather=True) or partitioned (ghost=P) kernel builds: see
    #: VerletList.KERNEL_SPECIFIC
    KERNEL_SPECIFIC = ("gather", "pf", "ptn", "ghost", "gf", "gt", "gmax")

    def __init__(self, gather: bool = False, ghost: int = 0):
        self.gather = bool(gather)
        self.ghost = int(ghost)

    def bind(self, sim):
        super().bind(sim)
        if self.gather:
            n = max(self.s.n, 1) * self.nl.cap
            self.pf = ti.Vector.field(self.s.dim, self.s.real, n)
            self.ptn = ti.Vector.field(self.s.spin_n, self.s.real, n) if self.s.rotation else None
        if self.ghost > 1:
            n = max(self.s.n, 1) * (self.ghost - 1)
            self.gf = ti.Vector.field(self.s.dim, self.s.real, n)
            self.gt = ti.Vector.field(self.s.spin_n, self.s.real, n) if self.s.rotation else None
            # highest grain that received a ghost from each partition this step (-1: none)
            self.gmax = ti.field(ti.i32, self.ghost)
            self.gmax.fill(-1)

    def nbytes(self) -> int:
        b = 8 if self.s.real == ti.f64 else 4
        per = b * (self.s.dim + (self.s.spin_n if self.s.rotation else 0))
        slots = self.nl.cap if self.gather else max(self.ghost - 1, 0)
        return max(self.s.n, 1) * slots * per

    @ti.func
    def pair(self, i, j, dt):
        return self.with_body(i, j, dt, 0, False)

    @ti.func
    def grain(self, i, dt):
        """All pairs (i, j > i) of grain i's list: force and torque on i, reactions stored into
        j directly (or the pair forces kept for the gather)."""
        s = self.s
        nl = self.nl
        fi = ti.zero(s.f[i])
        tqi = ti.Vector.zero(s.real, s.spin_n)
        ri = s.radius[i]
        ov = 0.0
        h = 0    # partitioned kernel: i's partition and the first grain beyond it
        hi = 0
        if ti.static(self.ghost > 1):
            h = nl.home[i]
            hi = nl.bounds[h + 1]
        for k in range(nl.n_nbr[i]):
            j = nl.nbr[i * nl.cap + k]
            hit, fc, tn, ovk, _v, _h = self.pair(i, j, dt)
            fi += fc
            if ti.static(s.rotation):
                tqi -= ri * tn
            if ti.static(self.gather):
                p = nl.slot(i, k)
                self.pf[p] = fc
                if ti.static(s.rotation):
                    self.ptn[p] = tn
            elif hit:
                if ti.static(self.ghost > 1):
                    # plain load-and-store (`-=` is an atomic in a parallel loop): only the
                    # partition of i writes these entries
                    if j < hi:
                        s.f[j] = s.f[j] - fc
                        if ti.static(s.rotation):
                            s.tq[j] = s.tq[j] - s.radius[j] * tn
                    else:
                        q = h * s.n + j
                        self.gmax[h] = ti.max(self.gmax[h], j)
                        self.gf[q] = self.gf[q] - fc
                        if ti.static(s.rotation):
                            self.gt[q] = self.gt[q] - s.radius[j] * tn
                else:
                    s.f[j] -= fc
                    if ti.static(s.rotation):
                        s.tq[j] -= s.radius[j] * tn
            ov = ti.max(ov, ovk)
        self.add_to_grain(i, fi, tqi, ov)

    @ti.func
    def add_grain(self, i, t, dt):
        self.grain(i, dt)

    @ti.func
    def begin_partition(self, p):
        """Partitioned kernel, before partition p's forces: its ghosts start empty (the other
        partitions read gmax[p] only after the next barrier)."""
        if ti.static(self.ghost > 1):
            self.gmax[p] = -1

    @ti.func
    def finish_grain(self, j):
        """Gathered reactions of grain j (the pairs i < j that hold j), parallel kernels only."""
        if ti.static(self.gather):
            s = self.s
            nl = self.nl
            fj = ti.zero(s.f[j])
            tqj = ti.Vector.zero(s.real, s.spin_n)
            for q in range(nl.n_rev[j]):
                p = nl.rev[j * nl.rcap + q]
                fj -= self.pf[p]
                if ti.static(s.rotation):
                    tqj -= self.ptn[p]
            s.f[j] = s.f[j] + fj   # j's own iteration: no atomic needed
            if ti.static(s.rotation):
                s.tq[j] = s.tq[j] + s.radius[j] * tqj
        if ti.static(self.ghost > 1):
            s = self.s
            fj = ti.zero(s.f[j])
            tqj = ti.Vector.zero(s.real, s.spin_n)
            for h in range(self.nl.home[j]):
                if j > self.gmax[h]:
                    continue   # partition h wrote no ghost this far up (all above are zero)
                q = h * s.n + j
                fj += self.gf[q]
                self.gf[q] = ti.zero(fj)
                if ti.static(s.rotation):
                    tqj += self.gt[q]
                    self.gt[q] = ti.zero(tqj)
            s.f[j] = s.f[j] + fj
            if ti.static(s.rotation):
                s.tq[j] = s.tq[j] + tqj

    @ti.func
    def apply(self, t, dt):
        s = self.s
        if ti.static(self.ghost > 1):   # one task per partition (its stores are plain)
            for q in range(self.ghost * PART_STRIDE):
                if q % PART_STRIDE == 0:
                    p = q // PART_STRIDE
                    self.begin_partition(p)
                    for i in range(self.nl.bounds[p], self.nl.bounds[p + 1]):
                        self.grain(i, dt)
        else:
            for i in range(s.n):
                self.grain(i, dt)
        if ti.static(self.gather or self.ghost > 1):
            for j in range(s.n):
                self.finish_grain(j)

    @ti.func
    def stats(self, i, t, dt):
        nl = self.nl
        ov = 0.0
        nt = 0
        nv = 0
        for k in range(nl.n_nbr[i]):
            hit, _f, _tn, ovk, v, h = self.pair(i, nl.nbr[i * nl.cap + k], dt)
            ov = ti.max(ov, ovk)
            nt += h
            nv += v
        return ov, nt, nv


@ti.data_oriented
class GeometryContacts(_ContactTerm):
    """Grains against prescribed-motion geometry particles (mu_pw, gamma_pw, or mu_pp, gamma_pp with
    Material.geometry_friction = 'grain'; infinite mass).
    normal_only: no tangential force (a blade that only pushes)."""
    name = "geometry"
    geometry_term = True

    def __init__(self, normal_only: bool = False):
        self.normal_only = bool(normal_only)

    @ti.func
    def body(self, i, j, dt):
        return self.with_body(i, j, dt, 1, self.normal_only)

    @ti.func
    def scan(self, i, t, dt):
        nl = self.nl
        s = self.s
        fi = ti.zero(s.f[i])
        tqi = ti.Vector.zero(s.real, s.spin_n)
        ov = 0.0
        nt = 0
        nv = 0
        for k in range(nl.n_gnbr[i]):
            _hit, fc, tn, ovk, v, h = self.body(i, nl.gnbr[i * nl.gcap + k], dt)
            fi += fc
            if ti.static(s.rotation):
                tqi -= s.radius[i] * tn
            ov = ti.max(ov, ovk)
            nt += h
            nv += v
        return fi, tqi, ov, nt, nv


def wall_mu(wall, mat) -> float:
    """Coulomb coefficient (-) of grains against `wall`: its own `mu` where it has one (Plane),
    else the material's mu_pw."""
    mu = getattr(wall, "mu", None)
    return mat.mu_pw if mu is None else mu


@ti.data_oriented
class WallContacts(_ContactTerm):
    """Grains against the model's analytic walls (mu_pw or the wall's own mu, gamma_pw; the wall
    has infinite mass). The overlap reported is relative to the grain diameter."""
    name = "walls"

    def __init__(self, walls):
        self.walls = list(walls)

    @ti.func
    def wall(self, i, w: ti.template(), t, dt):
        s = self.s
        xi = s.x[i]
        ri = s.radius[i]
        gap, n, vw = w.query(xi, t)
        delta = ri - gap
        fc = ti.zero(xi)
        tn = ti.Vector.zero(s.real, s.spin_n)
        visc = 0
        has_t = 0
        ov = 0.0
        if delta > 0:
            vrel_t = self.vel_t(i) - vw
            if ti.static(s.rotation):
                vrel_t += spin_velocity(self.spin(i), -ri * n)
            g = self.gamma_step(1, i, 0.0, dt)
            mu = ti.static(wall_mu(w, self.mat))
            fc, ft, visc, has_t = self.law(delta, n, self.vel_n(i) - vw, vrel_t, mu, g, False)
            if ti.static(s.rotation):
                tn = torque(n, ft)
            ov = delta / (2 * ri)
        return fc, tn, ov, visc, has_t

    @ti.func
    def scan(self, i, t, dt):
        s = self.s
        fi = ti.zero(s.f[i])
        tqi = ti.Vector.zero(s.real, s.spin_n)
        ov = 0.0
        nt = 0
        nv = 0
        for w in ti.static(self.walls):
            fc, tn, ovk, v, h = self.wall(i, w, t, dt)
            fi += fc
            if ti.static(s.rotation):
                tqi -= s.radius[i] * tn
            ov = ti.max(ov, ovk)
            nt += h
            nv += v
        return fi, tqi, ov, nt, nv


@ti.data_oriented
class ExternalForce(PerGrainTerm):
    """A per-grain force field `f_ext` (N, dim) in N that a module or the user writes (e.g. gas
    drag); added every step. `set(f)` writes it from numpy."""
    name = "external"

    def bind(self, sim):
        super().bind(sim)
        dim = self.s.dim
        self.f_ext = self.s.add("external", "f_ext", self.s.real, dim)

    def set(self, f):
        import numpy as np
        a = np.zeros((max(self.s.n, 1), self.s.dim))
        a[:self.s.n] = f
        self.f_ext.from_numpy(a)

    @ti.func
    def add_grain(self, i, t, dt):
        self.s.f[i] = self.s.f[i] + self.f_ext[i]
