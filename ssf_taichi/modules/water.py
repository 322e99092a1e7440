"""Sprayed water: absorption and transfer of free surface water (docs/model.md section 6, thesis ch. 5).

Contract: `WaterModule(params)` is a PhysicsModule named 'water'; its fields exist only once a
scene has added it, all float64 (m^3) whatever the DEM precision:
  v_abs, v_free (N,)   absorbed and free sprayed water per grain (initial grain water not counted),
plus work buffers (N,) for the double-buffered transfer. Every dt_w = `interval_s` of simulated
time `update` performs, on the contact set of the current state (ContactSet):
  1. spray: the volume sprayed during the step lands on exposed surface grains of the upper half
     of the bed and on wall-contact grains (`spray.deposit`), added to v_free;
  2. absorption (Eq. 5.5): if v_abs + v_free <= V_abs0 all of it is absorbed at once; otherwise
     the pores fill up to V_abs0 at once and free water is absorbed at k_abs (m^3/s);
  3. transfer (Eq. 5.6, Schemes 1-2), from the values after step 2 only (double buffering: the
     result does not depend on particle order): a grain's free water first FILLs the absorption
     volume of its neighbours (capacity V_abs0 - v_abs; a donor offers each neighbour its capacity,
     scaled down if the donor has less water; a receiver offered more than its capacity by several
     donors takes each offer in proportion), then, only if every neighbour is now full, a fraction
     f = u dt_w (<= 1; 1 = the thesis' full equal sharing every 1/u s) of the rest is shared
     equally among the grain and its nb neighbours (rest * f / (nb + 1) each). Grains touching a
     wall absorb and receive but pass no water on.
Water is conserved exactly up to round-off: `summary` reports sprayed, deposited, absorbed and
free volumes and `balance_rel_error`. Moisture profiles (four or five depths perpendicular to the
bed surface, Fig. 5.2) are metrics columns and are snapshotted at `profile_times_s`.
"""
import math
from dataclasses import asdict, dataclass

import numpy as np
import taichi as ti

from ..errors import SSFInputError
from .base import SteppedModule
from .sampling import depth_profile
from .spray import SprayParams, deposit

UL = 1e-9   # m^3 per microlitre
ML = 1e-6   # m^3 per millilitre


@dataclass(frozen=True)
class ProfileParams:
    """Moisture profile sampling: n_depths equal slices from the free surface to the wall along
    the bed axis, grains within half_width_m (m) of it; drum radius_m (m) and center (m)."""
    radius_m: float
    n_depths: int = 4
    half_width_m: float = 0.02
    center: tuple = (0.0, 0.0)


@dataclass(frozen=True)
class WaterParams:
    """V_abs0_m3: absorption volume filled at once, m^3 per grain (1.0e-9, **calibrated**,
    docs/model.md sections 6.1 and 6.6; feasible 0.5e-9 to 1.0e-9).
    k_abs_m3_s: absorption rate beyond it, m^3/s (1.0e-12, calibrated; feasible 0.25e-12 to 1e-12). u_per_s: transfer rate,
    1/s (thesis 1). dt_w_s: water step, s (None: 1/u, the thesis). contact_gap_m: surface gap
    below which grains are neighbours, m. nopass_walls: names of walls whose contact grains pass
    no water on (None: all); nopass_geometry: also grains touching geometry particles.
    spray: SprayParams or None. profile: ProfileParams or None. profile_times_s: snapshots, s."""
    V_abs0_m3: float = 1.0e-9
    k_abs_m3_s: float = 1.0e-12
    u_per_s: float = 1.0
    dt_w_s: float | None = None
    contact_gap_m: float = 0.0
    nopass_walls: tuple | None = None
    nopass_geometry: bool = False
    spray: SprayParams | None = None
    profile: ProfileParams | None = None
    profile_times_s: tuple = ()

    def __post_init__(self):
        for name in ("V_abs0_m3", "k_abs_m3_s", "u_per_s"):
            if getattr(self, name) < 0:
                raise SSFInputError(f"water parameter {name} = {getattr(self, name)} must be >= 0")
        if not self.u_per_s > 0:
            raise SSFInputError(f"water transfer rate u = {self.u_per_s} 1/s must be > 0")
        if not self.step_s > 0 or self.u_per_s * self.step_s > 1 + 1e-12:
            raise SSFInputError(f"water step dt_w = {self.step_s:g} s shares a fraction u*dt_w = "
                                f"{self.u_per_s * self.step_s:.3g} of the free water per step; allowed: "
                                f"0 < dt_w <= 1/u = {1 / self.u_per_s:g} s")

    @property
    def step_s(self) -> float:
        return 1.0 / self.u_per_s if self.dt_w_s is None else float(self.dt_w_s)

    def describe(self) -> dict:
        d = asdict(self)
        d["dt_w_s"] = self.step_s
        d["share_fraction"] = self.u_per_s * self.step_s
        if self.spray is not None and not math.isfinite(self.spray.t_off_s):
            d["spray"]["t_off_s"] = None
        return d


@ti.data_oriented
class WaterModule(SteppedModule):
    name = "water"

    def __init__(self, params: WaterParams | None = None):
        self.p = params or WaterParams()
        self.v_abs = None  # nothing is allocated before build()

    @property
    def step_s(self) -> float:
        return self.p.step_s

    def build(self, sim) -> None:
        p, n = self.p, sim.n
        self.n = n
        names = [w.name for w in sim.model.walls]
        lists = [("nopass_walls", p.nopass_walls)] + ([("spray.walls", p.spray.walls)] if p.spray else [])
        for what, sel in lists:
            bad = [w for w in (sel or ()) if w not in names]
            if bad:
                raise SSFInputError(f"water {what} {bad} are not walls of this model; allowed: {names}")
        if p.spray is not None and sim.dim != 2:
            raise SSFInputError("water spray is 2D only (ray casting in the x-z plane); use spray=None in 3D")
        nopass = [1 if (p.nopass_walls is None or w in p.nopass_walls) else 0 for w in names]
        nopass.append(1 if p.nopass_geometry else 0)
        sw = p.spray.walls if p.spray else None
        self._spray_kinds = [k for k, w in enumerate(names) if sw is None or w in sw]
        add = lambda name, dt=ti.f64: sim.s.add("water", name, dt)  # noqa: E731 - per-grain fields
        self.v_abs, self.v_free, self.dep = add("v_abs"), add("v_free"), add("dep")
        self.cap, self.F, self.D, self.R = add("cap"), add("F"), add("D"), add("R")
        self.given, self.recv, self.dfree, self.share = add("given"), add("recv"), add("dfree"), add("share")
        self.nb = add("nb", ti.i32)
        self.blocked = add("blocked", ti.i32)
        self.is_wall = add("is_wall", ti.i32)
        self.nopass = ti.field(ti.i32, len(nopass))
        self.nopass.from_numpy(np.asarray(nopass, np.int32))
        self.cs = sim.contact_set(p.contact_gap_m)
        self._V0, self._kabs = float(p.V_abs0_m3), float(p.k_abs_m3_s)
        self._f = float(p.u_per_s * p.step_s)

    def initialize(self, sim) -> None:
        self.set_state(np.zeros(self.n), np.zeros(self.n))
        self.t_int = sim.t
        self.sprayed = 0.0     # m^3 scheduled by the spray during the integrated time
        self.deposited = 0.0   # m^3 that landed on grains
        self.steps = 0
        self.snapshots = {}
        self._dep_zero = True

    def set_state(self, v_abs, v_free):
        for fld, v in ((self.v_abs, v_abs), (self.v_free, v_free)):
            a = np.zeros(max(self.n, 1))
            a[:self.n] = np.asarray(v, float)
            fld.from_numpy(a)

    def volumes(self) -> tuple:
        return self.v_abs.to_numpy()[:self.n], self.v_free.to_numpy()[:self.n]

    # -- kernel -------------------------------------------------------------------------
    @ti.func
    def _offer(self, i, j):
        o = ti.f64(0.0)  # typed: a bare 0.0 is float32 under --precision f32
        if self.D[i] > 0 and self.F[i] > 0:
            o = self.cap[j] * ti.min(1.0, self.F[i] / self.D[i])
        return o

    @ti.func
    def _accept(self, i, j):
        a = ti.f64(0.0)
        o = self._offer(i, j)
        if o > 0:
            a = o * ti.min(1.0, self.cap[j] / self.R[j])
        return a

    @ti.kernel
    def _step(self, dt: ti.f64, n_pairs: ti.i32, n_walls: ti.i32):
        V0, kabs = ti.f64(self._V0), ti.f64(self._kabs)   # float64 even under --precision f32
        for i in range(self.n):
            self.is_wall[i] = 0
        for q in range(n_walls):
            if self.nopass[self.cs.wall_k[q]]:
                self.is_wall[self.cs.wall_i[q]] = 1
        for i in range(self.n):  # deposit + absorption (Eq. 5.5)
            va = self.v_abs[i]
            vf = self.v_free[i] + self.dep[i]
            if va + vf <= V0:
                va, vf = va + vf, 0.0
            else:
                if va < V0:
                    vf -= V0 - va
                    va = V0
                a = ti.min(vf, kabs * dt)
                va += a
                vf -= a
            self.v_abs[i] = va
            self.v_free[i] = vf
            self.cap[i] = ti.max(V0 - va, 0.0)
            self.F[i] = vf if self.is_wall[i] == 0 else 0.0
            self.D[i] = 0.0
            self.R[i] = 0.0
            self.given[i] = 0.0
            self.recv[i] = 0.0
            self.dfree[i] = 0.0
            self.share[i] = 0.0
            self.nb[i] = 0
            self.blocked[i] = 0
        for q in range(n_pairs):  # demand of each donor, neighbour counts
            i, j = self.cs.pair_i[q], self.cs.pair_j[q]
            self.D[i] += self.cap[j]
            self.D[j] += self.cap[i]
            self.nb[i] += 1
            self.nb[j] += 1
        for q in range(n_pairs):  # FILL offers
            i, j = self.cs.pair_i[q], self.cs.pair_j[q]
            self.R[j] += self._offer(i, j)
            self.R[i] += self._offer(j, i)
        for q in range(n_pairs):  # accepted FILL, proportional when over-offered
            i, j = self.cs.pair_i[q], self.cs.pair_j[q]
            a = self._accept(i, j)
            b = self._accept(j, i)
            self.recv[j] += a
            self.given[i] += a
            self.recv[i] += b
            self.given[j] += b
        for q in range(n_pairs):  # a donor shares only when every neighbour is full
            i, j = self.cs.pair_i[q], self.cs.pair_j[q]
            if self.R[j] < self.cap[j]:
                self.blocked[i] = 1
            if self.R[i] < self.cap[i]:
                self.blocked[j] = 1
        for i in range(self.n):
            rest = self.F[i] - self.given[i]
            s = ti.f64(0.0)
            if self.blocked[i] == 0 and self.nb[i] > 0 and rest > 0:
                s = ti.f64(self._f) * rest / (self.nb[i] + 1)
            self.share[i] = s
            self.dfree[i] -= self.given[i] + s * self.nb[i]
        for q in range(n_pairs):
            i, j = self.cs.pair_i[q], self.cs.pair_j[q]
            self.dfree[j] += self.share[i]
            self.dfree[i] += self.share[j]
        for i in range(self.n):
            self.v_abs[i] += self.recv[i]
            self.v_free[i] += self.dfree[i]

    # -- host ---------------------------------------------------------------------------
    def wall_grains(self) -> np.ndarray:
        wi, wk = self.cs.wall_contacts()
        return np.unique(wi[np.isin(wk, self._spray_kinds)])

    def _spray(self, sim, t0, t1):
        sp = self.p.spray
        vol = sp.volume(t0, t1) if sp is not None else 0.0
        if vol > 0:
            x = sim.x.to_numpy()[:self.n]
            r = sim.radius.to_numpy()[:self.n]
            dep = deposit(sp, x, r, self.wall_grains(), t0, t1)
            a = np.zeros(max(self.n, 1))
            a[:self.n] = dep
            self.dep.from_numpy(a)
            self._dep_zero = False
            self.deposited += float(dep.sum())
        elif not self._dep_zero:
            self.dep.fill(0.0)
            self._dep_zero = True
        self.sprayed += vol

    def own_step(self, sim, t0: float, dt: float) -> None:
        self._spray(sim, t0, t0 + dt)
        self._step(dt, self.cs.n_pairs[None], self.cs.n_walls[None])
        for tp in self.p.profile_times_s:
            if tp not in self.snapshots and t0 + dt >= tp - 1e-9:
                self.t_int = t0 + dt  # the profile is taken at the end of this step
                self.snapshots[tp] = self.profile(sim)

    # -- outputs ------------------------------------------------------------------------
    def profile(self, sim) -> dict | None:
        pp = self.p.profile
        if pp is None or self.n == 0:
            return None
        va, vf = self.volumes()
        x = sim.x.to_numpy()[:self.n]
        r = float(sim.radius.to_numpy()[:self.n].mean())
        prof = depth_profile(x, (va + vf) / UL, pp.radius_m, pp.n_depths, pp.half_width_m, pp.center, r)
        return dict(depth_m=prof["depth_m"].tolist(), total_uL=prof["mean"].tolist(),
                    sd_uL=prof["sd"].tolist(), count=prof["count"].tolist(), time_s=self.t_int,
                    bed_mean_uL=float((va + vf).mean() / UL))

    def totals(self) -> dict:
        va, vf = self.volumes()
        a, f = float(va.sum()), float(vf.sum())
        err = abs(a + f - self.deposited) / self.deposited if self.deposited > 0 else abs(a + f)
        return dict(sprayed_m3=self.sprayed, deposited_m3=self.deposited, absorbed_m3=a, free_m3=f,
                    undeposited_m3=self.sprayed - self.deposited, balance_rel_error=err)

    def metrics(self, sim) -> dict:
        tot = self.totals()
        row = {"water_sprayed_mL": tot["sprayed_m3"] / ML, "water_absorbed_mL": tot["absorbed_m3"] / ML,
               "water_free_mL": tot["free_m3"] / ML}
        prof = self.profile(sim)
        if prof is not None:
            for k, v in enumerate(prof["total_uL"]):
                row[f"water_depth{k + 1}_uL"] = v
        return row

    def summary(self, sim) -> dict:
        out = self.totals()
        va, vf = self.volumes()
        out.update(steps=self.steps, integrated_to_s=self.t_int,
                   mean_per_grain_uL=float((va + vf).mean() / UL) if self.n else None,
                   grains_above_V_abs0=int(((va + vf) > self.p.V_abs0_m3).sum()),
                   parameters=self.p.describe(),
                   parameter_note="V_abs0 and k_abs default to values calibrated to the thesis' statements on the "
                                  "spray runs (docs/model.md section 6.6; the thesis shows them only as a plot, "
                                  "Fig. 5.7); override them in the scene",
                   profiles={f"{t:g}": s for t, s in sorted(self.snapshots.items())})
        return out

    def particle_values(self, sim) -> dict:
        va, vf = self.volumes()
        return {"abs_uL": va / UL, "free_uL": vf / UL, "total_uL": (va + vf) / UL}

    def nbytes(self) -> int:
        if self.v_abs is None:
            return 0
        return (11 * 8 + 3 * 4) * max(self.n, 1) + self.cs.nbytes()

    def plots(self, writer) -> None:
        from ..io import plots
        t = writer.column("time_s")
        if not len(t):
            return
        ys = {k: writer.column(f"water_{k}_mL") for k in ("sprayed", "absorbed", "free")}
        ys["absorbed + free"] = ys["absorbed"] + ys["free"]
        plots.plot_series(writer.dir / "plots" / "water_totals.png", t, ys, "time (s)",
                          "water in the bed (mL)", "sprayed, absorbed and free water (Fig. 5.10)")
        if self.snapshots:
            snaps = sorted(self.snapshots.items())
            depth = np.asarray(snaps[0][1]["depth_m"]) * 100
            plots.plot_profiles(writer.dir / "plots" / "moisture_profiles.png", depth,
                                {f"{tp:g} s": s["total_uL"] for tp, s in snaps},
                                "depth below the bed surface (cm)", "added water (uL per grain)",
                                "moisture profiles perpendicular to the bed surface")
