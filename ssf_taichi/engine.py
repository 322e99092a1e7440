"""DEM engine: device state, one step kernel (parallel or fused), run-time guards.

Contract: `Simulation(model, dt=None, unsafe=False)` allocates the state fields for the grains
and geometry particles of `model`, the cell grid, and the fields of the model's opt-in modules
(only those). `advance(n_steps)` integrates with leap-frog (kick-drift, SPEC section 1):
    v(t+dt/2) = v(t-dt/2) + F(x(t), v*) / m dt,   x(t+dt) = x(t) + v(t+dt/2) dt,
where v* is the lagged v(t-dt/2) or its predicted value at t (Material.velocity_estimate).
Geometry particles sit at their prescribed positions at t with velocity (x(t+dt) - x(t)) / dt;
they push grains and feel nothing. Every `check_every` steps (and at the end of each call) the
guards run: NaN/inf, overlap above `overlap_limit` x contact distance (default 0.5: grains
passing through each other; a grain pinched by a baffle carries 0.25), kinetic-energy runaway, a particle
outside the grid box, and grid-cell overflow each raise `SimulationError` naming step, time and
particle. `state()` returns numpy copies; `contact_stats()` the tangential viscous share.
Small systems on the CPU run many steps in one serial kernel launch (`fused`), large ones one
parallel launch per step: the same step body serves both.
"""

import math

import numpy as np
import taichi as ti

from . import runtime
from .contact import normal_force, spin_velocity, tangential_force, torque
from .errors import SimulationError
from .grid import CellGrid
from .material import choose_dt

# On the CPU the fused serial kernel (each pair once, no atomics) beat the 2-thread parallel
# kernel at every size measured on the 2-core machine (benchmarks/dem_throughput.py:
# 10k / 36k / 100k grains: 7.3 / 7.5 / 7.0 against 4.4 / 6.3 / 6.7 million particle-steps/s),
# so it is the CPU default at any size; GPUs run the parallel kernel.
FUSE_BELOW = 10 ** 9  # particles


@ti.data_oriented
class Simulation:
    def __init__(self, model, dt: float | None = None, unsafe: bool = False,
                 fused: bool | None = None, check_every: int = 200, overlap_limit: float = 0.5,
                 energy_limit_J: float | None = None, half_pairs: bool | None = None):
        self.model = model
        mat = model.material
        self.material = mat
        self.dim = d = model.dim
        self.n = model.n_grains
        self.ng = model.n_geometry
        self.nt = self.n + self.ng
        extra = [m.dt_limit(mat) for m in model.modules]
        self.dt, self.limits = choose_dt(mat, dt, unsafe)
        extra = [e for e in extra if e]
        if extra and dt is None:
            self.dt = min([self.dt] + [0.5 * e for e in extra])
        self.unsafe = unsafe
        self.rotation = bool(mat.rotation)
        self.spin_n = 1 if d == 2 else 3
        # v_est: predicted v(t) for the normal dashpot; the tangential (stiff) term uses it only
        # with 'predicted_all', whose stability region is smaller (see material.py)
        self.predicted = mat.velocity_estimate in ("predicted", "predicted_all")
        self.predict_tangential = mat.velocity_estimate == "predicted_all"
        self.check_every = int(check_every)
        self.overlap_limit = float(overlap_limit)
        arch = runtime.current()["arch"]
        self.fused = (self.nt < FUSE_BELOW and arch == "cpu") if fused is None else bool(fused)
        self.half_pairs = self.fused if half_pairs is None else bool(half_pairs)
        real = runtime.real()
        self.real = real
        N, NT = max(self.n, 1), max(self.nt, 1)
        self.x = ti.Vector.field(d, real, NT)
        self.v = ti.Vector.field(d, real, NT)
        self.f = ti.Vector.field(d, real, N)
        self.radius = ti.field(real, NT)
        self.inv_mass = ti.field(real, N)
        self.tag = ti.field(ti.i32, NT)
        self.v_est = ti.Vector.field(d, real, N) if self.predicted else None
        if self.rotation:
            mk = lambda: ti.Vector.field(self.spin_n, real, N)  # 2D spin is a 1-vector
            self.w, self.tq = mk(), mk()
            self.w_est = mk() if self.predict_tangential else None
            self.inv_inertia = ti.field(real, N)
        if self.ng:
            self.geom_ref = ti.Vector.field(d, real, self.ng)
            self.geom_motion = ti.field(ti.i32, self.ng)
        self.grid = CellGrid(model.lo, model.hi, model.cell_size, NT, model.cell_capacity)
        # diagnostics
        self.nan_idx = ti.field(ti.i32, ())
        self.ke = ti.field(ti.f64, ())
        self.vmax2 = ti.field(ti.f64, ())
        self.max_ov = ti.field(ti.f64, ())
        self.max_ov_idx = ti.field(ti.i32, ())
        self.vmax_idx = ti.field(ti.i32, ())
        # largest overlap / contact distance each grain met since the last check (every step)
        self.ov_track = ti.field(real, N)
        self.n_tan = ti.field(ti.i64, ())
        self.n_visc = ti.field(ti.i64, ())
        self._load(model)
        self.step_count = 0
        self.t0 = 0.0
        self.last_diag = None
        self.energy_limit_J = energy_limit_J if energy_limit_J else self._default_energy_limit()
        for m in model.modules:
            m.build(self)
        for m in model.modules:
            m.initialize(self)
        self._next_update = {m.name: (m.interval_s or 0.0) for m in model.modules}

    # -- set-up -------------------------------------------------------------------------
    def _load(self, model):
        n, ng, d = self.n, self.ng, self.dim
        x = np.zeros((max(self.nt, 1), d))
        v = np.zeros_like(x)
        r = np.zeros(max(self.nt, 1))
        tag = np.zeros(max(self.nt, 1), np.int32)
        x[:n], v[:n], r[:n], tag[:n] = model.x, model.v, model.radius, model.tag
        if ng:
            x[n:n + ng] = model.geometry_positions(0.0)
            r[n:n + ng], tag[n:n + ng] = model.geom_radius, model.geom_tag
            self.geom_ref.from_numpy(model.geom_ref)
            self.geom_motion.from_numpy(model.geom_motion)
        self.x.from_numpy(x)
        self.v.from_numpy(v)
        self.radius.from_numpy(r)
        self.tag.from_numpy(tag)
        im = np.ones(max(n, 1))
        im[:n] = 1.0 / model.mass
        self.inv_mass.from_numpy(im)
        self.f.fill(0)
        self.ov_track.fill(0)
        if self.predicted:
            self.v_est.from_numpy(v[:max(n, 1)])
        if self.rotation:
            w = np.zeros((max(n, 1), self.spin_n))
            w[:n] = model.w.reshape(n, self.spin_n)
            self.w.from_numpy(w)
            self.tq.fill(0)
            if self.predict_tangential:
                self.w_est.from_numpy(w)
            ii = np.ones(max(n, 1))
            ii[:n] = 1.0 / (0.4 * model.mass * model.radius ** 2)
            self.inv_inertia.from_numpy(ii)

    def _default_energy_limit(self) -> float:
        m = self.model
        if self.n == 0:
            return math.inf
        g = abs(m.gravity[-1])
        height = m.hi[-1] - m.lo[-1]
        speeds = [np.abs(mot.omega) * (np.linalg.norm(np.asarray(m.hi) - np.asarray(m.lo)))
                  for mot in m.motions] + [0.0]
        for w in m.walls:
            rot = getattr(w, "rotation", None)
            if rot is not None:
                speeds.append(abs(rot.omega) * (np.linalg.norm(np.asarray(m.hi) - np.asarray(m.lo))))
        v0 = float(np.sqrt((m.v ** 2).sum(1)).max(initial=0.0))
        vs = max(speeds)
        # floor: 1 m/s per grain, so that releasing an accepted initial overlap without gravity
        # or motion is not taken for a blow-up
        per_mass = g * height + 0.5 * v0 ** 2 + 0.5 * vs ** 2 + 0.5 * 1.0 ** 2
        return 10.0 * float(m.mass.sum()) * per_mass

    # -- device functions -----------------------------------------------------------------
    @ti.func
    def _vel_n(self, i):
        """Grain velocity used by the normal dashpot."""
        v = self.v[i]
        if ti.static(self.predicted):
            v = self.v_est[i]
        return v

    @ti.func
    def _vel_t(self, i):
        """Grain velocity used by the tangential law."""
        v = self.v[i]
        if ti.static(self.predict_tangential):
            v = self.v_est[i]
        return v

    @ti.func
    def _spin(self, i):
        w = self.w[i]
        if ti.static(self.predict_tangential):
            w = self.w_est[i]
        return w

    @ti.func
    def _law(self, delta, n, vrel_n, vrel_t, mu, gamma):
        """Force (N) on i from one contact with overlap delta, normal n (towards i), relative
        contact-point velocities for the normal (vrel_n) and tangential (vrel_t) terms; also 1
        if the tangential force is in its viscous branch, and 1 if there is tangential motion."""
        vn = vrel_n.dot(n)
        fn = normal_force(delta, vn, self.material.k_n, self.material.eta_n, ti.static(self.material.clamp_normal))
        vt = vrel_t - vrel_t.dot(n) * n
        ft, visc = tangential_force(vt, fn, mu, gamma)
        has_t = 0
        if vt.norm_sqr() > 0:
            has_t = 1
        return fn * n + ft, ft, visc, has_t

    @ti.func
    def _interactions(self, i, t, stats: ti.template(), half: ti.template()):
        """Total force and torque on grain i at time t, plus contact statistics (if `stats`).

        half: visit each grain pair once (j > i) and push the reaction into f[j] and tq[j]
        (plain stores in the serial fused kernel; atomic adds, whose order depends on thread
        timing, in the parallel kernel when half_pairs=True; the default parallel kernel visits
        both orders and is reproducible bit for bit)."""
        xi = self.x[i]
        ri = self.radius[i]
        vi_n = self._vel_n(i)
        vi_t = self._vel_t(i)
        fi = ti.Vector(self.model.gravity, dt=self.real) / self.inv_mass[i]
        tqi = ti.Vector.zero(self.real, self.spin_n)
        wi = ti.Vector.zero(self.real, self.spin_n)
        if ti.static(self.rotation):
            wi = self._spin(i)
        ov = 0.0
        n_t = 0
        n_v = 0
        cf = self.grid.pcell[i]
        for r in ti.static(self.grid.row_offsets()):
            for k in range(self.grid.start[cf + r - 1], self.grid.start[cf + r + 2]):
                j = self.grid.sorted[k]
                if (j > i) if ti.static(half) else (j != i):
                    dx = xi - self.x[j]
                    rs = ri + self.radius[j]
                    d2 = dx.norm_sqr()
                    if d2 < rs * rs and d2 > 0:
                        dist = ti.sqrt(d2)
                        n = dx / dist
                        delta = rs - dist
                        mu = self.material.mu_pp
                        gamma = self.material.gamma_pp
                        vj_n = self.v[j]
                        vj_t = vj_n
                        if j >= self.n:
                            mu = self.material.mu_pw
                            gamma = self.material.gamma_pw
                        else:
                            vj_n = self._vel_n(j)
                            vj_t = self._vel_t(j)
                        vrel_t = vi_t - vj_t
                        if ti.static(self.rotation):
                            vrel_t += spin_velocity(wi, -ri * n)
                            if j < self.n:
                                vrel_t -= spin_velocity(self._spin(j), self.radius[j] * n)
                        fc, ft, visc, has_t = self._law(delta, n, vi_n - vj_n, vrel_t, mu, gamma)
                        fi += fc
                        if ti.static(self.rotation):
                            tqi += torque(-ri * n, ft)
                        if ti.static(half):
                            if j < self.n:
                                self.f[j] -= fc
                                if ti.static(self.rotation):
                                    self.tq[j] += torque(self.radius[j] * n, -ft)
                        ov = ti.max(ov, delta / rs)
                        if ti.static(stats):
                            n_t += has_t
                            n_v += visc
        for wall in ti.static(self.model.walls):
            gap, n, vw = wall.query(xi, t)
            delta = ri - gap
            if delta > 0:
                vrel_t = vi_t - vw
                if ti.static(self.rotation):
                    vrel_t += spin_velocity(wi, -ri * n)
                fc, ft, visc, has_t = self._law(delta, n, vi_n - vw, vrel_t, self.material.mu_pw,
                                                self.material.gamma_pw)
                fi += fc
                if ti.static(self.rotation):
                    tqi += torque(-ri * n, ft)
                ov = ti.max(ov, delta / (2 * ri))
                if ti.static(stats):
                    n_t += has_t
                    n_v += visc
        return fi, tqi, ov, n_t, n_v

    @ti.func
    def _move_geometry(self, t):
        dt = ti.static(self.dt)
        for g in range(self.ng):
            ref = self.geom_ref[g]
            k = self.geom_motion[g]
            p0 = ref
            p1 = ref
            for q in ti.static(range(len(self.model.motions))):
                if k == q:
                    p0 = self._rotate(self.model.motions[q], ref, t)
                    p1 = self._rotate(self.model.motions[q], ref, t + dt)
            self.x[self.n + g] = p0
            self.v[self.n + g] = (p1 - p0) / dt

    @ti.func
    def _rotate(self, rot: ti.template(), ref, t):
        c = ti.Vector(rot.center, dt=self.real)
        r = ref - c
        th = rot.omega * t
        cs, sn = ti.cos(th), ti.sin(th)
        out = ref
        if ti.static(self.dim == 2):
            out = c + ti.Vector([cs * r[0] - sn * r[1], sn * r[0] + cs * r[1]])
        else:
            a = ti.Vector(rot.axis, dt=self.real)
            out = c + r * cs + a.cross(r) * sn + a * r.dot(a) * (1 - cs)
        return out

    @ti.func
    def _forces(self, t):
        if ti.static(self.half_pairs):
            for i in range(self.n):
                self.f[i] = ti.zero(self.f[i])
                if ti.static(self.rotation):
                    self.tq[i] = ti.zero(self.tq[i])
            for i in range(self.n):
                fi, tqi, ov, _nt, _nv = self._interactions(i, t, False, True)
                self.f[i] += fi
                self.ov_track[i] = ti.max(self.ov_track[i], ov)
                if ti.static(self.rotation):
                    self.tq[i] += tqi
        else:
            for i in range(self.n):
                fi, tqi, ov, _nt, _nv = self._interactions(i, t, False, False)
                self.f[i] = fi
                self.ov_track[i] = ti.max(self.ov_track[i], ov)
                if ti.static(self.rotation):
                    self.tq[i] = tqi

    @ti.func
    def _integrate(self):
        dt = ti.static(self.dt)
        for i in range(self.n):
            a = self.f[i] * self.inv_mass[i]
            vn = self.v[i] + a * dt
            self.v[i] = vn
            self.x[i] += vn * dt
            if ti.static(self.predicted):
                self.v_est[i] = vn + 0.5 * dt * a
            if ti.static(self.rotation):
                al = self.tq[i] * self.inv_inertia[i]
                wn = self.w[i] + al * dt
                self.w[i] = wn
                if ti.static(self.predict_tangential):
                    self.w_est[i] = wn + 0.5 * dt * al

    @ti.func
    def _step_body(self, t):
        if ti.static(self.ng > 0):
            self._move_geometry(t)
        self.grid.build(self.x, self.nt, not self.fused)
        self._forces(t)
        self._integrate()

    @ti.kernel
    def _step_parallel(self, t: ti.f64):
        self._step_body(t)

    @ti.kernel
    def _step_fused(self, t0: ti.f64, n_steps: ti.i32):
        ti.loop_config(serialize=True)
        for s in range(n_steps):
            self._step_body(t0 + s * ti.static(self.dt))

    @ti.kernel
    def _refresh_geometry_and_grid(self, t: ti.f64):
        if ti.static(self.ng > 0):
            self._move_geometry(t)
        self.grid.build(self.x, self.nt, True)

    @ti.kernel
    def _diagnose(self, t: ti.f64):
        self.nan_idx[None] = -1
        self.ke[None] = 0.0
        self.vmax2[None] = 0.0
        self.max_ov[None] = 0.0
        self.max_ov_idx[None] = -1
        self.vmax_idx[None] = -1
        self.n_tan[None] = 0
        self.n_visc[None] = 0
        for i in range(self.n):
            xi, vi = self.x[i], self.v[i]
            bad = 0
            for k in ti.static(range(self.dim)):
                if ti.math.isnan(xi[k]) or ti.math.isinf(xi[k]) or ti.math.isnan(vi[k]) or ti.math.isinf(vi[k]):
                    bad = 1
            if bad:
                ti.atomic_max(self.nan_idx[None], i)
            m = 1.0 / self.inv_mass[i]
            e = 0.5 * m * vi.norm_sqr()
            if ti.static(self.rotation):
                wi = self.w[i]
                e += 0.5 * wi.norm_sqr() / self.inv_inertia[i]
            self.ke[None] += ti.cast(e, ti.f64)
            old_v = ti.atomic_max(self.vmax2[None], ti.cast(vi.norm_sqr(), ti.f64))
            if vi.norm_sqr() > old_v:
                self.vmax_idx[None] = i
            _f, _tq, ov, nt, nv = self._interactions(i, t, True, False)
            ov = ti.max(ov, self.ov_track[i])  # the deepest overlap since the last check
            self.ov_track[i] = 0.0
            old = ti.atomic_max(self.max_ov[None], ti.cast(ov, ti.f64))
            if ov > old:
                self.max_ov_idx[None] = i
            self.n_tan[None] += ti.cast(nt, ti.i64)
            self.n_visc[None] += ti.cast(nv, ti.i64)

    # -- host API -------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.t0 + self.step_count * self.dt

    def _dem_steps(self, n: int):
        if n <= 0:
            return
        if self.fused:
            self._step_fused(self.t, n)
            self.step_count += n
        else:
            for _ in range(n):
                self._step_parallel(self.t)
                self.step_count += 1

    def advance(self, n_steps: int, check: bool = True):
        """Integrate n_steps DEM steps, running module updates and guards on schedule."""
        n_steps = int(n_steps)
        done = 0
        while done < n_steps:
            chunk = min(n_steps - done, self.check_every - self.step_count % self.check_every)
            for m in self.model.modules:
                if m.interval_s:
                    k = int(math.ceil((self._next_update[m.name] - self.t) / self.dt - 1e-9))
                    if k > 0:
                        chunk = min(chunk, k)
            self._dem_steps(chunk)
            done += chunk
            self._run_modules()
            if check and self.step_count % self.check_every == 0:
                self.check()
        if check:
            self.check()

    def _run_modules(self):
        for m in self.model.modules:
            iv = m.interval_s
            if iv is None:
                m.update(self, self.t, self.dt)
            elif self.t >= self._next_update[m.name] - 0.5 * self.dt:
                self._refresh_geometry_and_grid(self.t)
                m.update(self, self.t, iv)
                self._next_update[m.name] += iv

    def run(self, duration_s: float, check: bool = True):
        self.advance(int(round(duration_s / self.dt)), check=check)

    def check(self) -> dict:
        """Run the guards; raise SimulationError on any violation. Returns the diagnostics."""
        self._refresh_geometry_and_grid(self.t)
        self._diagnose(self.t)
        step, t = self.step_count, self.t
        out = self.grid.outside[None]
        if out >= 0:
            xo = self.x[out]
            raise SimulationError(f"a particle left the domain box {self.model.lo}..{self.model.hi} m "
                                  f"(position {[round(float(c), 5) for c in xo]})", step, t, int(out))
        cell = self.grid.overflow_cell[None]
        if cell >= 0:
            first = self.grid.start[cell]
            raise SimulationError(
                f"grid cell {cell} holds {self.grid.count[cell]} particles, above its capacity "
                f"{self.grid.capacity} (grid_cell_capacity): particles are crushed together",
                step, t, int(self.grid.sorted[first]))
        nan = self.nan_idx[None]
        if nan >= 0:
            raise SimulationError("position or velocity became NaN/inf; reduce dt", step, t, int(nan))
        ov = self.max_ov[None]
        if ov > self.overlap_limit:
            raise SimulationError(f"overlap {ov:.3f} of the contact distance exceeds overlap_limit "
                                  f"{self.overlap_limit} (stiffness too low or impact too fast)",
                                  step, t, int(self.max_ov_idx[None]))
        ke = self.ke[None]
        if ke > self.energy_limit_J:
            raise SimulationError(f"kinetic energy {ke:.4g} J exceeds the runaway limit "
                                  f"{self.energy_limit_J:.4g} J: the integration is unstable "
                                  "(the particle named is the fastest)",
                                  step, t, int(self.vmax_idx[None]))
        self.last_diag = dict(step=step, kinetic_energy_J=ke, max_overlap_rel=ov,
                              max_speed_m_s=math.sqrt(self.vmax2[None]),
                              tangential_contacts=int(self.n_tan[None]),
                              viscous_contacts=int(self.n_visc[None]))
        return self.last_diag

    def diagnostics(self) -> dict:
        """Diagnostics of the current state (the last check's if it is current)."""
        if self.last_diag is not None and self.last_diag["step"] == self.step_count:
            return self.last_diag
        return self.check()

    def warmup(self) -> float:
        """Compile the step kernel (JIT) without advancing; returns seconds spent."""
        import time
        t0 = time.perf_counter()
        if self.fused:
            self._step_fused(self.t, 0)
        else:
            self.advance(1, check=False)  # a parallel step kernel compiles on its first step
        ti.sync()
        return time.perf_counter() - t0

    def state(self) -> dict:
        """Numpy copies: x (N, dim) m, v (N, dim) m/s, tag (N,), w spins, geometry positions."""
        n = self.n
        out = dict(x=self.x.to_numpy()[:n], v=self.v.to_numpy()[:n],
                   radius=self.radius.to_numpy()[:n], tag=self.tag.to_numpy()[:n])
        if self.rotation:
            w = self.w.to_numpy()[:n]
            out["w"] = w[:, 0] if self.dim == 2 else w
        if self.ng:
            xa = self.x.to_numpy()
            out["geom_x"] = xa[n:n + self.ng]
            out["geom_radius"] = self.radius.to_numpy()[n:n + self.ng]
        return out

    def set_tags(self, tags: np.ndarray):
        t = self.tag.to_numpy()
        t[:self.n] = tags
        self.tag.from_numpy(t)

    def set_velocities(self, v: np.ndarray, w=None):
        va = self.v.to_numpy()
        va[:self.n] = v
        self.v.from_numpy(va)
        if self.predicted:
            self.v_est.from_numpy(va[:max(self.n, 1)])
        if self.rotation and w is not None:
            wa = self.w.to_numpy()
            wa[:self.n] = np.asarray(w).reshape(self.n, self.spin_n)
            self.w.from_numpy(wa)
            if self.predict_tangential:
                self.w_est.from_numpy(wa)

    def nbytes(self) -> int:
        b = 8 if runtime.current()["precision"] == "f64" else 4
        per = (3 * self.dim + 2) * b + 4
        return self.nt * per + self.grid.nbytes + sum(m.nbytes() for m in self.model.modules)
