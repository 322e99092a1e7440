"""Taichi kernels of the two-phase model: grain and gas balances, growth, and the adaptive
midpoint RK2 (thesis ch. 7, Eqs. 4-16 and 24; docs/model.md section 8).

Contract: `TwoPhaseSolver(p, n, pairs, wall_i, grid=None, flows=None)` for n grains with the
frozen conduction contacts `pairs` (P, 2) and wall contacts `wall_i` (grains touching the drum
wall), and, when p.gas is set, a GasGrid and the unit-aeration Flows of darcy.py (compacted
here). State, float64 whatever the DEM precision: per grain T (K), X_w, C_s, X (kg); per gas
cell T_gas (K), C_vap (kg/m^3). `advance_to(t_end, Q_slab, T_wall)` integrates from the
current time to t_end with the slab aeration Q_slab (m^3/s) and wall temperature (K) held; it
raises SimulationError naming the grain or cell when a temperature leaves the Antoine range
273-333 K (or a value turns NaN). Rates per grain i in gas cell c (SI):
  C_p dT/dt = Q_cond + r_q + h a_p (T_gas - T) - dH_v E          (Eq. 7; evaporation cools)
  Q_cond = (sum_j alpha(T_i, T_j) (T_j - T_i) + alpha_wall (T_wall - T_i)) (C_s0 cp_s + X_w0 cp_w)   (Eq. 8)
  E = k_c a_p MW_w/R (a_w P_sat(T)/T - mf P_t / T_gas),  a_w = 1 - exp(-7.96 X_w/C_s)   (Eqs. 5-5d)
  dX_w/dt = -E + r_w,  dC_s/dt = r_s,  dX/dt = r_x                (Eqs. 9-16)
and per gas cell, with upwind face flows q (a -> b) and the pipe inflow at (T_in, C_in):
  eps V rho cp dT_gas/dt = sum_in q rho cp T_up - sum_out q rho cp T_gas - sum_grains h a_p (T_gas - T)
  eps V dC/dt           = sum_in q C_up - sum_out q C + sum_grains E                (Eqs. 4, 5)
Methods (p.method): 'explicit' integrates all of it with the midpoint RK2 (the thesis); 'qss'
treats the gas as quasi-steady (its time constants, ~0.02 s for heat and ~0.5 s for vapour,
are 3-5 orders of magnitude below the grains'): at every stage the two equations above with
zero left-hand side are solved exactly in one upwind sweep over the cells in decreasing
pressure (a topological order of the flow), the vapour with a monotone Newton iteration.
Step control (the thesis cites its Eq. 24 without giving it; Decision): the embedded
Euler/midpoint pair, error = dt |k2 - k1| per variable over its scale (1 K; X_w0; C_s0; max(X, X0)
(relative for the biomass); 1 K; C_in), accepted when max error <= tol, next dt = dt min(5, max(0.2, 0.9 / sqrt(err))),
capped by dt_max_s. Balances: tallies of every source term are integrated with the step's own
weights, so energy, water and oxygen balances close to round-off (`balances()`).
"""
import math

import numpy as np
import taichi as ti

from ..errors import SimulationError
from .params import ANTOINE_RANGE_K, MW_AIR, MW_WATER, P_ATM, R_GAS

# tallies (W or kg/s), integrated over accepted steps
T_METAB, T_WALL, T_INLET_H, T_OUTLET_H, T_LATENT, T_O2, T_WPROD, T_VAP_IN, T_VAP_OUT, T_EVAP, T_BIOMASS, \
    T_STORE_P = range(12)
N_TALLY = 12
TALLY_NAMES = ("metabolic_J", "wall_J", "inlet_enthalpy_J", "outlet_enthalpy_J", "latent_J", "o2_kg",
               "water_produced_kg", "vapour_in_kg", "vapour_out_kg", "evaporated_kg", "biomass_grown_kg",
               "stored_particle_J")


@ti.data_oriented
class TwoPhaseSolver:
    def __init__(self, p, n: int, pairs, wall_i, grid=None, flows=None):
        self.p = p
        self.n = n
        self.has_gas = p.gas is not None
        self.has_growth = p.growth is not None
        self.qss = p.method == "qss"
        pairs = np.asarray(pairs, np.int32).reshape(-1, 2)
        wall_i = np.asarray(wall_i, np.int32).reshape(-1)
        self.n_pairs, self.n_walls = len(pairs), len(wall_i)
        i32, f64 = ti.i32, ti.f64
        nn = max(n, 1)
        self.y = ti.Vector.field(4, f64, nn)        # T, X_w, C_s, X at the step start
        self.ys = ti.Vector.field(4, f64, nn)       # evaluation point of the stage
        self.kk = ti.Vector.field(4, f64, (2, nn))  # stage slopes
        self.pw = ti.field(f64, nn)                 # conduction power of the stage (W)
        self.pi = ti.field(i32, max(self.n_pairs, 1))
        self.pj = ti.field(i32, max(self.n_pairs, 1))
        self.wi = ti.field(i32, max(self.n_walls, 1))
        if self.n_pairs:
            self.pi.from_numpy(pairs[:, 0].copy())
            self.pj.from_numpy(pairs[:, 1].copy())
        if self.n_walls:
            self.wi.from_numpy(wall_i)
        self.tal = ti.field(f64, (2, N_TALLY))
        self.acc = ti.field(f64, N_TALLY)
        self.ctl = ti.field(f64, 8)    # t, dt, steps, rejects, dt_min, dt_max, err_kind, err_index
        self.scale = ti.field(f64, 6)
        self._consts()
        if self.has_gas:
            self._gas_fields(grid, flows)
        self.Q = 0.0
        self.ctl[1] = p.dt_init_s
        self.ctl[4] = math.inf

    def _consts(self):
        p = self.p
        g, gr = p.gas, p.growth
        self.c_cond = p.conduction_capacity
        self.a0, self.slope = p.conduction.alpha0_per_s, p.conduction.alpha_slope_per_s_K
        self.aref, self.awall = p.conduction.alpha_ref_K, (p.conduction.alpha_wall_per_s if p.wall_exchange else 0.0)
        self.X_wx = gr.X_wx if gr else 0.0
        sc = [1.0, max(p.X_w0_kg, 1e-12), p.C_s0_kg, max(gr.X0_kg, 1e-12) if gr else 1.0, 1.0,
              max(g.C_in, 0.01) if g else 1.0]
        self.scale.from_numpy(np.asarray(sc))

    def _gas_fields(self, grid, flows):
        p, g = self.p, self.p.gas
        self.grid = grid
        nc = grid.n_cells
        self.nc = nc
        idx = grid.index.ravel()
        a, b, q = idx[flows.a], idx[flows.b], np.asarray(flows.q, float)
        keep = a >= 0          # faces leaving a gas cell (into a gas cell, or out to the headspace)
        a, b, q = a[keep], b[keep], q[keep]
        self.n_faces = len(a)
        order = np.argsort(b, kind="stable")
        inner = order[b[order] >= 0]
        in_start = np.searchsorted(b[inner], np.arange(nc + 1))
        outq = np.bincount(a, weights=q, minlength=nc)
        qin = np.asarray(flows.inflow, float)[grid.cells]
        from .darcy import order_downhill
        P = flows.P if hasattr(flows, "P") else None
        topo = idx[order_downhill(P, grid.kind)] if P is not None else np.arange(nc)
        i32, f64 = ti.i32, ti.f64
        self.g = ti.Vector.field(2, f64, nc)       # T_gas, C_vap (state of the explicit method)
        self.gs = ti.Vector.field(2, f64, nc)      # stage values (qss: the quasi-steady solution)
        self.gk = ti.Vector.field(2, f64, (2, nc))
        self.dEg = ti.field(f64, nc)
        self.dCg = ti.field(f64, nc)
        self.sumhT = ti.field(f64, nc)
        self.S1 = ti.field(f64, nc)
        self.kc = ti.field(f64, nc)
        self.cnt = ti.field(f64, nc)
        self.outq = ti.field(f64, nc)
        self.qin = ti.field(f64, nc)
        self.topo = ti.field(i32, nc)
        nf = max(self.n_faces, 1)
        self.fa, self.fb, self.fq = ti.field(i32, nf), ti.field(i32, nf), ti.field(f64, nf)
        self.in_start = ti.field(i32, nc + 1)
        self.in_face = ti.field(i32, max(len(inner), 1))
        self.pc = ti.field(i32, max(self.n, 1))
        if self.n_faces:
            self.fa.from_numpy(a.astype(np.int32))
            self.fb.from_numpy(b.astype(np.int32))
            self.fq.from_numpy(q)
        if len(inner):
            self.in_face.from_numpy(inner.astype(np.int32))
        self.in_start.from_numpy(in_start.astype(np.int32))
        self.cnt.from_numpy(grid.counts.astype(float))
        self.outq.from_numpy(outq)
        self.qin.from_numpy(qin)
        self.topo.from_numpy(topo.astype(np.int32))
        self.pc.from_numpy(idx[grid.cell_of].astype(np.int32))
        # superficial velocity per cell at unit aeration: (through-flow) / face area
        through = np.bincount(a, weights=q, minlength=nc) + np.bincount(b[b >= 0], weights=q[b >= 0], minlength=nc) + qin
        self.v_unit = through / (2 * grid.face_m2)
        self._outq_host, self._qin_host, self.counts = outq, qin, grid.counts.astype(float)
        out = b < 0    # faces into the headspace: the outlet (host copies, for the read-out)
        self.outlet_cell, self.outlet_q_unit = a[out], q[out]
        self.eV = g.porosity * grid.volume_m3
        self.rcp = g.rho_air * g.cp_gas
        self.mf_a, self.mf_b = MW_AIR, MW_WATER * g.rho_air
        self.set_aeration(0.0)

    # -- host helpers -------------------------------------------------------------------
    def set_aeration(self, Q_slab: float) -> None:
        """Mass transfer coefficient per cell (Eq. 6) at slab aeration Q_slab (m^3/s)."""
        g = self.p.gas
        v = Q_slab * self.v_unit
        if g.k_scaling == "mean":
            v = np.full_like(v, v[self.counts > 0].mean() if (self.counts > 0).any() else 0.0)
        k = g.k_ref_m_s * np.sqrt(v / g.v_ref_m_s) if g.k_scaling != "none" else np.full_like(v, g.k_ref_m_s)
        self.kc.from_numpy(k)
        self.Q = Q_slab
        self.k_cell = k

    def stiffness_dt(self, Q_slab: float, T_K: float = 310.0) -> float:
        """Explicit RK2 stability bound 2 / lambda_max (s) of the gas equations (Gershgorin)."""
        if not self.has_gas:
            return math.inf
        g, p = self.p.gas, self.p
        lam_T = (Q_slab * self._outq_host * self.rcp + self.counts * g.h_W_m2K * p.a_p_m2) / (self.eV * self.rcp)
        lam_C = (Q_slab * self._outq_host + self.counts * self.k_cell * p.a_p_m2 *
                 P_ATM * MW_AIR / (R_GAS * T_K * g.rho_air)) / self.eV
        return 2.0 / max(float(lam_T.max()), float(lam_C.max()), 1e-300)

    def set_state(self, T, X_w, C_s, X) -> None:
        y = np.zeros((max(self.n, 1), 4))
        y[:self.n] = np.stack([np.broadcast_to(np.asarray(v, float), (self.n,)) for v in (T, X_w, C_s, X)], 1)
        self.y.from_numpy(y)

    def set_gas(self, T_gas=None, C_vap=None) -> None:
        """Gas state per cell (K, kg/m^3); without arguments the quasi-steady solution at the
        current grain state and aeration (a consistent start for the explicit method)."""
        if T_gas is None:
            self._qss_now(self.Q)
            gg = self.gs.to_numpy()
        else:
            gg = np.stack([np.broadcast_to(np.asarray(v, float), (self.nc,)) for v in (T_gas, C_vap)], 1)
        self.g.from_numpy(gg.copy())
        self.gs.from_numpy(gg.copy())

    def state(self) -> dict:
        y = self.y.to_numpy()[:self.n]
        return dict(T=y[:, 0], X_w=y[:, 1], C_s=y[:, 2], X=y[:, 3])

    def gas(self) -> dict:
        """Gas per cell: the state (explicit) or the quasi-steady solution at the current state."""
        if self.qss:
            self._qss_now(self.Q)
            gg = self.gs.to_numpy()
        else:
            gg = self.g.to_numpy()
        return dict(T=gg[:, 0], C=gg[:, 1])

    @property
    def t(self) -> float:
        return float(self.ctl[0])

    def tallies(self) -> dict:
        a = self.acc.to_numpy()
        return {name: float(a[k]) for k, name in enumerate(TALLY_NAMES)}

    def rates(self) -> dict:
        """Tallied rates at the current state (W, kg/s): a stage-0 evaluation."""
        self._eval_now(self.Q, self._Tw if hasattr(self, "_Tw") else self.p.T_wall_K)
        a = self.tal.to_numpy()[0]
        return {name[:-2] if name.endswith("_J") else name: float(a[k]) for k, name in enumerate(TALLY_NAMES)}

    def counters(self) -> dict:
        c = self.ctl.to_numpy()
        return dict(t_s=float(c[0]), dt_s=float(c[1]), steps=int(c[2]), rejected=int(c[3]),
                    dt_min_s=float(c[4]) if math.isfinite(c[4]) else None, dt_max_s=float(c[5]))

    def advance_to(self, t_end: float, Q_slab: float, T_wall_K: float, max_steps: int = 200000) -> None:
        if self.has_gas and Q_slab != self.Q:
            self.set_aeration(Q_slab)
        self._Tw = T_wall_K
        while self.t < t_end * (1 - 1e-15) - 1e-12:
            status = self._advance(t_end, max_steps, Q_slab, T_wall_K)
            if status >= 2:
                self._raise(status)

    def _raise(self, status):
        c = self.ctl.to_numpy()
        kind, idx = int(c[6]), int(c[7])
        if status == 3:
            raise SimulationError(f"two-phase step size fell below 1e-9 s (tol = {self.p.tol:g}); the "
                                  "problem is too stiff for the explicit method: use method qss", time_s=c[0])
        lo, hi = ANTOINE_RANGE_K
        if kind in (1, 3):
            y = self.y.to_numpy()[idx]
            what = "temperature" if kind == 1 else "state"
            raise SimulationError(f"grain {idx} {what} {y[0]:.6g} K ({y[0] - 273.15:.4g} degC) left the "
                                  f"Antoine range {lo:g}-{hi:g} K of P_sat (Eq. 5b) or became NaN "
                                  f"(X_w {y[1]:.4g} kg, X {y[3]:.4g} kg)", time_s=c[0], particle=idx)
        T = self.gs.to_numpy()[idx] if self.qss else self.g.to_numpy()[idx]
        cell = int(self.grid.cells[idx])
        raise SimulationError(f"gas cell ({cell // self.grid.M}, {cell % self.grid.M}) temperature {T[0]:.6g} K "
                              f"(vapour {T[1]:.4g} kg/m^3) left the Antoine range {lo:g}-{hi:g} K or became NaN",
                              time_s=c[0])

    # -- kernels ------------------------------------------------------------------------
    @ti.func
    def _psat(self, T):
        return ti.exp(23.59 - 4045.0 / (T - 37.70))

    @ti.func
    def _mf(self, C):
        return C * self.mf_a / (C * self.mf_a + self.mf_b)

    @ti.func
    def _ratkowsky(self, T, b, c, Tmin, Tmax):
        v = 0.0
        if T > Tmin and T < Tmax:
            s = b * (T - Tmin) * (1.0 - ti.exp(c * (T - Tmax)))
            v = s * s / 86400.0
        return v

    @ti.func
    def _qss_gas(self, Q):
        """Quasi-steady gas at the grain state ys (one upwind sweep in decreasing pressure)."""
        hap = self.p.gas.h_W_m2K * self.p.a_p_m2
        kfac = self.p.a_p_m2 * MW_WATER / R_GAS
        for c in range(self.nc):
            self.sumhT[c] = 0.0
            self.S1[c] = 0.0
        for i in range(self.n):
            c = self.pc[i]
            T, Xw, Cs = self.ys[i][0], self.ys[i][1], self.ys[i][2]
            aw = 1.0 - ti.exp(-7.96 * Xw / Cs)
            self.sumhT[c] += hap * T
            self.S1[c] += self.kc[c] * kfac * aw * self._psat(T) / T
        for s in range(self.nc):
            c = self.topo[s]
            AT = Q * self.qin[c] * self.rcp * self.p.gas.T_in_K
            AC = Q * self.qin[c] * self.p.gas.C_in
            for f in range(self.in_start[c], self.in_start[c + 1]):
                k = self.in_face[f]
                up = self.fa[k]
                qq = Q * self.fq[k]
                AT += qq * self.rcp * self.gs[up][0]
                AC += qq * self.gs[up][1]
            BT = Q * self.outq[c] * self.rcp + self.cnt[c] * hap
            Tg = self.p.gas.T_in_K
            if BT > 0:
                Tg = (AT + self.sumhT[c]) / BT
            BC = Q * self.outq[c]
            K = self.cnt[c] * self.kc[c] * kfac * P_ATM / Tg
            C = self.p.gas.C_in
            if BC + K > 0:
                C = 0.0
                for _ in range(60):    # f(C) = AC + S1 - BC C - K mf(C): decreasing, convex
                    mf = self._mf(C)
                    d = self.mf_a * self.mf_b / (C * self.mf_a + self.mf_b) ** 2
                    f = AC + self.S1[c] - BC * C - K * mf
                    step = f / (BC + K * d)
                    C += step
                    if ti.abs(step) <= 1e-15 * ti.abs(C):
                        break
            self.gs[c] = ti.Vector([Tg, C])

    @ti.func
    def _rates(self, stage, Q, Tw):
        """Slopes kk[stage] (and gk[stage]) at ys/gs, and the stage's tallies."""
        for q in range(N_TALLY):
            self.tal[stage, q] = 0.0
        for i in range(self.n):
            self.pw[i] = 0.0
        for q in range(self.n_pairs):
            i, j = self.pi[q], self.pj[q]
            Ti, Tj = self.ys[i][0], self.ys[j][0]
            a = ti.max(self.a0 + self.slope * (0.5 * (Ti + Tj) - self.aref), 0.0)
            fl = a * (Tj - Ti) * self.c_cond
            self.pw[i] += fl
            self.pw[j] -= fl
        for q in range(self.n_walls):
            i = self.wi[q]
            fl = self.awall * (Tw - self.ys[i][0]) * self.c_cond
            self.pw[i] += fl
            self.tal[stage, T_WALL] += fl
        if ti.static(self.has_gas):
            if ti.static(self.qss):
                self._qss_gas(Q)
            else:
                for c in range(self.nc):
                    self.dEg[c] = Q * self.qin[c] * self.rcp * self.p.gas.T_in_K
                    self.dCg[c] = Q * self.qin[c] * self.p.gas.C_in
                for k in range(self.n_faces):
                    a, b = self.fa[k], self.fb[k]
                    qq = Q * self.fq[k]
                    H = qq * self.rcp * self.gs[a][0]
                    V = qq * self.gs[a][1]
                    self.dEg[a] -= H
                    self.dCg[a] -= V
                    if b >= 0:
                        self.dEg[b] += H
                        self.dCg[b] += V
            for c in range(self.nc):
                self.tal[stage, T_INLET_H] += Q * self.qin[c] * self.rcp * self.p.gas.T_in_K
                self.tal[stage, T_VAP_IN] += Q * self.qin[c] * self.p.gas.C_in
            for k in range(self.n_faces):
                if self.fb[k] < 0:
                    a = self.fa[k]
                    qq = Q * self.fq[k]
                    self.tal[stage, T_OUTLET_H] += qq * self.rcp * self.gs[a][0]
                    self.tal[stage, T_VAP_OUT] += qq * self.gs[a][1]
        for i in range(self.n):
            T, Xw, Cs, X = self.ys[i][0], self.ys[i][1], self.ys[i][2], self.ys[i][3]
            Cp = (Cs + X) * self.p.cp_s + Xw * self.p.cp_w + self.X_wx * X * self.p.cp_w
            power = self.pw[i]
            dXw, dCs, dX = 0.0, 0.0, 0.0
            if ti.static(self.has_growth):
                mu = self._ratkowsky(T, self.p.growth.b1, self.p.growth.b2, self.p.growth.T_min_K, self.p.growth.T_max_K)
                mo = self._ratkowsky(T, self.p.growth.a1, self.p.growth.a2, self.p.growth.T_min_K, self.p.growth.T_max_K)
                rx = mu * X * (1.0 - X / self.p.growth.X_max_kg)
                ro2 = self.p.growth.o2_per_biomass * rx + mo * X
                rq = ro2 * self.p.growth.dH_o_J_kg
                rw = ro2 * self.p.growth.water_per_o2
                power += rq
                dXw += rw
                dCs -= self.p.growth.substrate_per_o2 * ro2
                dX += rx
                self.tal[stage, T_METAB] += rq
                self.tal[stage, T_O2] += ro2
                self.tal[stage, T_WPROD] += rw
                self.tal[stage, T_BIOMASS] += rx
            if ti.static(self.has_gas):
                c = self.pc[i]
                Tg, C = self.gs[c][0], self.gs[c][1]
                aw = 1.0 - ti.exp(-7.96 * Xw / Cs)
                E = self.kc[c] * self.p.a_p_m2 * MW_WATER / R_GAS * (aw * self._psat(T) / T - self._mf(C) * P_ATM / Tg)
                Qc = self.p.gas.h_W_m2K * self.p.a_p_m2 * (Tg - T)
                power += Qc - self.p.dH_v_J_kg * E
                dXw -= E
                self.tal[stage, T_LATENT] += self.p.dH_v_J_kg * E
                self.tal[stage, T_EVAP] += E
                if ti.static(not self.qss):
                    self.dEg[c] -= Qc
                    self.dCg[c] += E
            dT = power / Cp
            if ti.static(self.p.isothermal):
                dT = 0.0
            self.kk[stage, i] = ti.Vector([dT, dXw, dCs, dX])
        if ti.static(self.has_gas and not self.qss):
            for c in range(self.nc):
                self.gk[stage, c] = ti.Vector([self.dEg[c] / (self.eV * self.rcp), self.dCg[c] / self.eV])

    @ti.func
    def _out_of_range(self, T):
        return not (T >= ANTOINE_RANGE_K[0] and T <= ANTOINE_RANGE_K[1])

    @ti.kernel
    def _eval_now(self, Q: ti.f64, Tw: ti.f64):
        for _ in range(1):
            for i in range(self.n):
                self.ys[i] = self.y[i]
            if ti.static(self.has_gas and not self.qss):
                for c in range(self.nc):
                    self.gs[c] = self.g[c]
            self._rates(0, Q, Tw)

    @ti.kernel
    def _qss_now(self, Q: ti.f64):
        for _ in range(1):
            for i in range(self.n):
                self.ys[i] = self.y[i]
            self._qss_gas(Q)

    @ti.kernel
    def _advance(self, t_end: ti.f64, max_steps: ti.i32, Q: ti.f64, Tw: ti.f64) -> ti.i32:
        status = 1
        for _ in range(1):   # serial: one loop over steps, everything inside runs in order
            t = self.ctl[0]
            dt = self.ctl[1]
            n_done = 0
            while n_done < max_steps:
                if t >= t_end - 1e-12 * ti.abs(t_end):
                    status = 0
                    break
                h = ti.min(dt, self.p.dt_max_s, t_end - t)
                for i in range(self.n):
                    self.ys[i] = self.y[i]
                if ti.static(self.has_gas and not self.qss):
                    for c in range(self.nc):
                        self.gs[c] = self.g[c]
                for stage in range(2):
                    self._rates(stage, Q, Tw)
                    if stage == 0:
                        for i in range(self.n):
                            self.ys[i] = self.y[i] + 0.5 * h * self.kk[0, i]
                        if ti.static(self.has_gas and not self.qss):
                            for c in range(self.nc):
                                self.gs[c] = self.g[c] + 0.5 * h * self.gk[0, c]
                err = 0.0
                for i in range(self.n):
                    for m in ti.static(range(3)):
                        err = ti.max(err, ti.abs(h * (self.kk[1, i][m] - self.kk[0, i][m])) / self.scale[m])
                    sX = ti.max(ti.abs(self.y[i][3]), self.scale[3])   # biomass: relative error
                    err = ti.max(err, ti.abs(h * (self.kk[1, i][3] - self.kk[0, i][3])) / sX)
                if ti.static(self.has_gas and not self.qss):
                    for c in range(self.nc):
                        for m in ti.static(range(2)):
                            err = ti.max(err, ti.abs(h * (self.gk[1, c][m] - self.gk[0, c][m])) / self.scale[4 + m])
                err = err / self.p.tol
                if not (err == err):
                    err = 1e30
                if err <= 1.0:
                    store = 0.0
                    bad = -1
                    for i in range(self.n):
                        Cp = ((self.ys[i][2] + self.ys[i][3]) * self.p.cp_s + self.ys[i][1] * self.p.cp_w
                              + self.X_wx * self.ys[i][3] * self.p.cp_w)
                        dy = h * self.kk[1, i]
                        store += Cp * dy[0]
                        self.y[i] += dy
                        if self._out_of_range(self.y[i][0]) and bad < 0:
                            bad = i
                    if ti.static(self.has_gas and not self.qss):
                        for c in range(self.nc):
                            self.g[c] += h * self.gk[1, c]
                    for q in range(N_TALLY):
                        self.acc[q] += h * self.tal[1, q]
                    self.acc[T_STORE_P] += store
                    t += h
                    n_done += 1
                    self.ctl[2] += 1
                    self.ctl[4] = ti.min(self.ctl[4], h)
                    self.ctl[5] = ti.max(self.ctl[5], h)
                    if bad >= 0:
                        self.ctl[6] = 1
                        self.ctl[7] = bad
                        status = 2
                        break
                    gbad = -1
                    if ti.static(self.has_gas):
                        for c in range(self.nc):
                            if self._out_of_range(self.gs[c][0]) and gbad < 0:
                                gbad = c
                    if gbad >= 0:
                        self.ctl[6] = 2
                        self.ctl[7] = gbad
                        status = 2
                        break
                else:
                    self.ctl[3] += 1
                dt = h * ti.min(5.0, ti.max(0.2, 0.9 / ti.sqrt(ti.max(err, 1e-10))))
                if dt < 1e-9:
                    status = 3
                    break
            self.ctl[0] = t
            self.ctl[1] = dt
        return status
