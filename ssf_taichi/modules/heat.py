"""Heat conduction between contacting particles and from the wall (docs/model.md section 5, thesis ch. 5).

Contract: `HeatModule(params, T0_K=None)` is a PhysicsModule named 'heat'. Its fields exist only
once a scene has added it (`ModelBuilder.add_module`) and the Simulation calls `build`; they are
float64 whatever the DEM precision (float32 cannot hold 1e-6 K increments on 300 K,
docs/model.md section 5.2):
  T (N,) K          particle temperatures,
  dT, asum (N,)     increment and sum of coefficients (1/s) of the current step (work buffers),
  src (N,) K/s      prescribed heating rates (HeatSource; the needle-probe pen).
Every `dt_h_s` of simulated time (`interval_s`) `update(sim, t, _)` integrates, up to t, the
explicit Eq. 5.3/5.4 (+ Eq. 5.7 for sources):
  T_i += [sum_contacts alpha(T_i,T_j) (T_j - T_i) + sum_wall alpha_wall (T_wall(t0) - T_i) + s_i] dt_h
on the contact set of the current DEM state (ContactSet), every increment computed from the old
temperatures (double buffered: the result does not depend on particle order).
alpha(T_i, T_j) = alpha0 + slope ((T_i + T_j)/2 - T_ref)  (thesis Eq. 7.8, docs/model.md section 5.1:
0.0113 + 9e-5 (T - 273.15 K) 1/s).
Stability: dt_h * sum(alpha) < 1 for every particle, checked a priori at build (densest packing
of equal spheres at the hottest temperature in play; SSFInputError) and exactly on each step
(SimulationError; the refused step leaves T unchanged). Both name dt_h and its allowed range.
Heat content is sum(T) in K per grain heat capacity (alpha already holds m c_p); wall and source
inputs are tallied so `summary` reports the balance residual (`balance_rel_error`).
"""

import math
from dataclasses import asdict, dataclass

import numpy as np
import taichi as ti

from ..errors import SSFInputError, SimulationError
from .base import SteppedModule
from .history import ZERO_C_K
from .sampling import point_means

KISSING = {2: 6, 3: 12}  # most contacts of an equal sphere: a-priori stability bound


@dataclass(frozen=True)
class HeatSource:
    """Prescribed heating dT/dt = rate_K_s (K/s) of `particles` (indices) for t in
    [t_on_s, t_off_s) s (the pen of the needle probe: Q_l / (A rho c_p), Eq. 5.6)."""
    particles: tuple
    rate_K_s: float
    t_on_s: float = 0.0
    t_off_s: float = math.inf

    def fraction(self, t0: float, t1: float) -> float:
        """Share of the step [t0, t1) during which the source is on."""
        return max(0.0, min(t1, self.t_off_s) - max(t0, self.t_on_s)) / (t1 - t0)


@dataclass(frozen=True)
class HeatParams:
    """Heat conduction parameters (SI).

    dt_h_s: heat step, s (thesis: every neighbour-list update, at most 0.1 s).
    alpha0_per_s: contact coefficient at alpha_ref_K, 1/s. alpha_slope_per_s_K: its slope,
      1/(s K) (0 for a constant alpha). alpha_ref_K: K. alpha_wall_per_s: particle-wall, 1/s.
    wall: a history from `history` (K vs s), or None: no wall exchange (adiabatic).
    walls: names of the model walls that exchange heat (None: all); geometry_exchange: geometry
      particles (baffles) are at the wall temperature too.
    T_init_K: initial grain temperature, K (an array given to HeatModule overrides it).
    contact_gap_m: surface gap below which a pair conducts, m (0: overlapping pairs only).
    probes: ((name, point), ...) fixed sensor points (m, lab frame); probe_radius_m: a sensor
      reads the mean of the grains within this distance, m. tracked: ((name, index), ...).
    sources: (HeatSource, ...).
    """
    dt_h_s: float = 0.1
    alpha0_per_s: float = 0.0113
    alpha_slope_per_s_K: float = 9e-5
    alpha_ref_K: float = ZERO_C_K
    alpha_wall_per_s: float = 0.003
    wall: object = None
    walls: tuple | None = None
    geometry_exchange: bool = False
    T_init_K: float = 293.15
    contact_gap_m: float = 0.0
    probes: tuple = ()
    probe_radius_m: float = 4.9e-3
    tracked: tuple = ()
    sources: tuple = ()

    def __post_init__(self):
        if not self.dt_h_s > 0:
            raise SSFInputError(f"heat step dt_h = {self.dt_h_s} s must be > 0 s")
        for name in ("alpha0_per_s", "alpha_wall_per_s", "T_init_K", "probe_radius_m"):
            if getattr(self, name) < 0:
                raise SSFInputError(f"heat parameter {name} = {getattr(self, name)} must be >= 0")

    def alpha(self, T_mean_K):
        """Contact coefficient (1/s) at mean pair temperature T_mean_K (K); clipped at 0."""
        dT = np.asarray(T_mean_K) - self.alpha_ref_K
        return np.maximum(self.alpha0_per_s + self.alpha_slope_per_s_K * dT, 0.0)

    @staticmethod
    def constant_alpha(alpha_per_s: float, **kw) -> "HeatParams":
        return HeatParams(alpha0_per_s=alpha_per_s, alpha_slope_per_s_K=0.0, **kw)

    def describe(self) -> dict:
        d = asdict(self)
        d["wall"] = self.wall.describe() if self.wall is not None else None
        d["sources"] = [dict(particles=list(s.particles), rate_K_s=s.rate_K_s, t_on_s=s.t_on_s,
                             t_off_s=s.t_off_s if math.isfinite(s.t_off_s) else None) for s in self.sources]
        d["probes"] = {name: list(map(float, p)) for name, p in self.probes}
        d["tracked"] = dict(self.tracked)
        return d


@ti.data_oriented
class HeatModule(SteppedModule):
    name = "heat"

    def __init__(self, params: HeatParams | None = None, T0_K=None):
        self.p = params or HeatParams()
        self.T0_K = None if T0_K is None else np.asarray(T0_K, float)
        self.T = None  # nothing is allocated before build()

    # -- build --------------------------------------------------------------------------
    def build(self, sim) -> None:
        p, n = self.p, sim.n
        self.n = n
        names = [w.name for w in sim.model.walls]
        unknown = [w for w in (p.walls or ()) if w not in names]
        if unknown:
            raise SSFInputError(f"heat walls {unknown} are not walls of this model; allowed: {names}")
        exch = [1 if (p.wall is not None and (p.walls is None or w in p.walls)) else 0 for w in names]
        exch.append(1 if (p.wall is not None and p.geometry_exchange) else 0)
        if self.T0_K is not None and self.T0_K.shape != (n,):
            raise SSFInputError(f"initial temperatures must have shape ({n},); got {self.T0_K.shape}")
        for s in p.sources:
            if any(not 0 <= i < n for i in s.particles):
                raise SSFInputError(f"heat source particles {s.particles} outside 0..{n - 1}")
        for _name, i in p.tracked:
            if not 0 <= i < n:
                raise SSFInputError(f"tracked particle {i} outside 0..{n - 1}")
        self._check_a_priori(sim.dim, sum(exch))
        add = lambda name: sim.s.add("heat", name, ti.f64)  # noqa: E731 - per-grain, float64
        self.T = add("T")
        self.dT, self.asum, self.src = add("dT"), add("asum"), add("src")
        self.exch = ti.field(ti.i32, len(exch))
        self.exch.from_numpy(np.asarray(exch, np.int32))
        self.stats = ti.field(ti.f64, 2)   # [max dt_h * sum(alpha), wall heat input of the step]
        self.cs = sim.contact_set(p.contact_gap_m)
        self._exch_any = sum(exch)
        # coefficients as plain floats: compile-time constants of the kernel
        self._a0, self._slope = float(p.alpha0_per_s), float(p.alpha_slope_per_s_K)
        self._ref, self._aw = float(p.alpha_ref_K), float(p.alpha_wall_per_s)

    def _check_a_priori(self, dim: int, n_exch: int):
        p = self.p
        hot = [p.T_init_K] + ([float(self.T0_K.max())] if self.T0_K is not None and self.T0_K.size else [])
        if p.wall is not None:
            hot.append(p.wall.bounds_K()[1])
        a = float(p.alpha(max(hot)))
        if p.alpha_slope_per_s_K < 0:
            a = float(p.alpha(min(hot)))
        bound = p.dt_h_s * (KISSING[dim] * a + min(n_exch, dim) * p.alpha_wall_per_s)
        if bound >= 1.0:
            raise SSFInputError(
                f"heat step dt_h = {p.dt_h_s:g} s is unstable: dt_h * sum(alpha) can reach {bound:.3g} "
                f"({KISSING[dim]} contacts x alpha {a:.4g} 1/s + wall {p.alpha_wall_per_s:g} 1/s) and "
                f"must stay < 1; allowed: 0 < dt_h < {p.dt_h_s / bound:.4g} s")

    def initialize(self, sim) -> None:
        T0 = self.T0_K if self.T0_K is not None else np.full(self.n, self.p.T_init_K)
        self.set_temperatures(T0)
        self.t_int = sim.t          # time up to which T is integrated (s)
        self.sum_T0 = float(T0.sum())
        self.abs_T0 = float(np.abs(T0).sum())
        self.wall_in = 0.0          # K, heat in through the wall (per grain heat capacity)
        self.source_in = 0.0        # K
        self.steps = 0
        self.max_rate_seen = 0.0
        self._src_host = None

    def set_temperatures(self, T_K):
        T = np.zeros(max(self.n, 1))
        T[:self.n] = np.asarray(T_K, float)
        self.T.from_numpy(T)

    def temperatures(self) -> np.ndarray:
        return self.T.to_numpy()[:self.n]

    # -- kernel -------------------------------------------------------------------------
    @ti.func
    def _alpha(self, Ti, Tj):
        # ti.f64(): a bare Python float would become a float32 constant under --precision f32
        return ti.max(ti.f64(self._a0) + ti.f64(self._slope) * (0.5 * (Ti + Tj) - ti.f64(self._ref)), 0.0)

    @ti.kernel
    def _step(self, dt: ti.f64, n_pairs: ti.i32, n_walls: ti.i32, Tw: ti.f64):
        for i in range(self.n):
            self.dT[i] = 0.0
            self.asum[i] = 0.0
        for q in range(n_pairs):
            i, j = self.cs.pair_i[q], self.cs.pair_j[q]
            a = self._alpha(self.T[i], self.T[j])
            flux = a * (self.T[j] - self.T[i]) * dt
            self.dT[i] += flux
            self.dT[j] -= flux
            self.asum[i] += a
            self.asum[j] += a
        self.stats[1] = 0.0
        for q in range(n_walls):
            i, k = self.cs.wall_i[q], self.cs.wall_k[q]
            if self.exch[k]:
                aw = ti.f64(self._aw)
                flux = aw * (Tw - self.T[i]) * dt
                self.dT[i] += flux
                self.asum[i] += aw
                self.stats[1] += flux
        self.stats[0] = 0.0
        for i in range(self.n):
            ti.atomic_max(self.stats[0], self.asum[i] * dt)
        for i in range(self.n):
            if self.stats[0] < 1.0:  # refuse an unstable step: T stays as it was
                self.T[i] += self.dT[i] + self.src[i] * dt

    # -- host ---------------------------------------------------------------------------
    def _sources(self, t0: float, t1: float) -> float:
        rates = np.zeros(max(self.n, 1))
        for s in self.p.sources:
            rates[list(s.particles)] += s.rate_K_s * s.fraction(t0, t1)
        if self._src_host is None or not np.array_equal(rates, self._src_host):
            self.src.from_numpy(rates)
            self._src_host = rates
        return float(rates.sum())

    @property
    def step_s(self) -> float:
        return self.p.dt_h_s

    def own_step(self, sim, t0: float, dt: float) -> None:
        Tw = self.p.wall(t0) if self.p.wall is not None else 0.0
        src_total = self._sources(t0, t0 + dt)
        self._step(dt, self.cs.n_pairs[None], self.cs.n_walls[None], Tw)
        rate, wall_step = self.stats.to_numpy()
        if rate >= 1.0:
            i = int(np.argmax(self.asum.to_numpy()[:self.n]))
            raise SimulationError(
                f"heat step dt_h = {dt:g} s is unstable here: dt_h * sum(alpha) = {rate:.3g} >= 1 "
                f"(particle {i}, {self.asum[i]:.4g} 1/s summed over its contacts); allowed: "
                f"dt_h < {dt / rate:.4g} s", sim.step_count, t0, i)
        self.max_rate_seen = max(self.max_rate_seen, rate)
        self.wall_in += float(wall_step)
        self.source_in += src_total * dt

    # -- outputs ------------------------------------------------------------------------
    def metrics(self, sim) -> dict:
        T = self.temperatures()
        row = {"heat_T_mean_C": float(T.mean()) - ZERO_C_K if len(T) else "",
               "heat_T_min_C": float(T.min()) - ZERO_C_K if len(T) else "",
               "heat_T_max_C": float(T.max()) - ZERO_C_K if len(T) else "",
               "heat_T_wall_C": self.p.wall(sim.t) - ZERO_C_K if self.p.wall is not None else ""}
        if self.p.probes and len(T):
            x = sim.x.to_numpy()[:self.n]
            vals = point_means(x, T, [pt for _n, pt in self.p.probes], self.p.probe_radius_m)
            for (name, _pt), v in zip(self.p.probes, vals):
                row[f"heat_T_{name}_C"] = float(v) - ZERO_C_K
        for name, i in self.p.tracked:
            row[f"heat_T_{name}_C"] = float(T[i]) - ZERO_C_K
        return row

    def balance(self) -> dict:
        T = self.temperatures()
        content = float(T.sum())
        resid = content - self.sum_T0 - self.wall_in - self.source_in
        return dict(heat_content_K=content, initial_content_K=self.sum_T0, wall_input_K=self.wall_in,
                    source_input_K=self.source_in, balance_residual_K=resid,
                    balance_rel_error=abs(resid) / self.abs_T0 if self.abs_T0 else 0.0)

    def summary(self, sim) -> dict:
        T = self.temperatures()
        out = dict(steps=self.steps, integrated_to_s=self.t_int, adiabatic=self._exch_any == 0,
                   T_mean_K=float(T.mean()) if len(T) else None,
                   T_min_K=float(T.min()) if len(T) else None, T_max_K=float(T.max()) if len(T) else None,
                   max_dt_alpha_sum=self.max_rate_seen, contacts=int(self.cs.n_pairs[None]),
                   wall_contacts=int(self.cs.n_walls[None]), parameters=self.p.describe())
        out.update(self.balance())
        return out

    def particle_values(self, sim) -> dict:
        T = self.temperatures()
        return {"T_K": T, "T_C": T - ZERO_C_K}

    def nbytes(self) -> int:
        if self.T is None:
            return 0
        return 8 * 4 * max(self.n, 1) + self.cs.nbytes()

    def plots(self, writer) -> None:
        from ..io import plots
        t = writer.column("time_s")
        cols = [c for c in (writer.columns or []) if c.startswith("heat_T_") and c not in
                ("heat_T_min_C", "heat_T_max_C")]
        ys = {c[len("heat_T_"):-2]: writer.column(c) for c in cols if np.isfinite(writer.column(c)).any()}
        if not len(t) or not ys:
            return
        minutes = t[-1] > 600
        plots.plot_series(writer.dir / "plots" / "temperature.png", t / 60 if minutes else t, ys,
                          "time (min)" if minutes else "time (s)", "temperature (degC)",
                          "bed temperatures (probes, mean, wall)")
