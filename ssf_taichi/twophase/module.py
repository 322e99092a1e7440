"""`TwoPhaseModule`: the two-phase growth model as a PhysicsModule on a frozen 2D bed (thesis
ch. 7; docs/model.md section 8).

Contract: a scene adds `TwoPhaseModule(TwoPhaseParams(...))` to a 2D model run by a
FrozenSimulation (the bed does not move during growth, as in the thesis). `build(sim)` reads
the grain positions, classifies the gas grid (grid.py), solves the pressure once (darcy.py;
the flows then scale with the aeration), finds the conduction contacts with the heat module's
criterion (surface gap <= conduction.contact_gap_m) and the grains touching the mantle, and
allocates the solver (solver.py). Nothing is allocated before `build`, and a model without
this module has no gas grid and no growth field. Every `sample_s` the module integrates up to
the simulation time (splitting at aeration changes and at `snapshot_hours`, where it stores
maps). Drum-level quantities are the slab's times L / d_p (Decision, Eq. 4c): aeration in
L/min of the drum, O2 uptake in mol/h of the drum. Outputs:
  metrics   ssf_time_h, ssf_o2_mol_h, ssf_o2_optimum_mol_h, ssf_T_mean_C, ssf_T_max_C, ssf_T_<sensor>_C,
            ssf_T_outlet_C, ssf_rh_outlet, ssf_moisture_kg_kg (X_w / C_s), ssf_aw_mean,
            ssf_biomass_kg_kg (sum X / sum C_s0), ssf_aeration_L_min, ssf_dt_s (mean step);
  summary   O2 uptake at 40 and 48 h and its ratio to the optimum-temperature run (closed form,
            every grain at T_opt), biomass yield at 45 h, balance closures, solver counters,
            step size against the explicit stability bound, pressure solve, timing;
  plots     o2_uptake.png, temperatures.png, outlet.png, maps.png (Fig. 7.6 style, one row per
            snapshot hour), snapshots.npz (the maps' data), and with maps_every_h > 0 the same
            maps every so many hours as maps/frames/*.png and maps/movie.mp4.
"""
import math
import time

import numpy as np

from ..errors import SSFInputError
from ..modules.base import PhysicsModule
from ..modules.history import ZERO_C_K
from .params import MW_O2, MW_WATER, R_GAS, TwoPhaseParams, psat_Pa


class TwoPhaseModule(PhysicsModule):
    name = "ssf"

    def __init__(self, params: TwoPhaseParams | None = None, T_opt_K: float = 34.0 + ZERO_C_K):
        self.p = params or TwoPhaseParams()
        self.T_opt_K = T_opt_K
        self.solver = None     # nothing is allocated before build()
        self.grid = None

    # -- build --------------------------------------------------------------------------
    def build(self, sim) -> None:
        from ..modules.bonds import find_pairs
        from .solver import TwoPhaseSolver
        p = self.p
        if sim.dim != 2:
            raise SSFInputError(f"the two-phase model runs on a 2D slab (thesis ch. 7); this model is {sim.dim}D")
        t0 = time.perf_counter()
        self.n = n = sim.n
        x = sim.x.to_numpy()[:n].astype(float)
        r = sim.s.radius.to_numpy()[:n].astype(float)
        if n == 0:
            raise SSFInputError("the two-phase model needs grains; the bed is empty")
        self.x, self.r = x, r
        self.d_p = float(2 * r.mean())
        R = p.drum_radius_m
        i, j = find_pairs(x, r, p.conduction.contact_gap_m)
        rim = R - np.hypot(x[:, 0], x[:, 1]) - r
        wall_i = np.flatnonzero(rim <= p.conduction.contact_gap_m) if p.wall_exchange else np.zeros(0, int)
        self.n_pairs, self.n_wall = len(i), len(wall_i)
        self.pressure = None
        flows = None
        if p.gas is not None:
            from .darcy import face_flows, solve_pressure
            from .grid import GasGrid
            self.grid = GasGrid.build(x, self.d_p, R, p.gas)
            self.pressure = solve_pressure(self.grid.kind, method=p.gas.solver, tol=p.gas.solver_tol)
            flows = face_flows(self.grid.kind, self.pressure.P, 1.0)
            flows.P = self.pressure.P
            self.slabs = p.gas.drum_length_m / self.d_p
        else:
            self.slabs = 1.0
        self.solver = TwoPhaseSolver(p, n, np.stack([i, j], 1), wall_i, self.grid, flows)
        self.build_s = time.perf_counter() - t0

    def initialize(self, sim) -> None:
        p, s = self.p, self.solver
        X0 = p.growth.X0_kg if p.growth else 0.0
        s.set_state(p.T_init_K, p.X_w0_kg, p.C_s0_kg, X0)
        if p.gas is not None:   # the gas starts in quasi-steady state with the grains
            s.set_aeration(self.aeration_slab(sim.t))
            s.set_gas()
        s.ctl[0] = sim.t
        self.t_start = sim.t
        self.series = []
        self.snapshots = []
        self.map_frames = [self._snapshot(sim.t)] if p.maps_every_h > 0 else []
        self.wall_s = 0.0
        self.E0 = self._stored()
        self._record(sim.t)

    # -- time ----------------------------------------------------------------------------
    @property
    def interval_s(self) -> float:
        return self.p.sample_s

    def aeration_slab(self, t: float) -> float:
        """Slab aeration (m^3/s) at time t: the drum's rate times d_p / L."""
        return self.p.gas.aeration.rate(t) / self.slabs if self.p.gas is not None else 0.0

    def update(self, sim, t: float, dt_module: float) -> None:
        self.advance(t)

    def advance(self, t_end: float) -> None:
        s, p = self.solver, self.p
        t0 = time.perf_counter()
        stops = set()
        if p.gas is not None:
            stops.update(p.gas.aeration.breakpoints(s.t, t_end))
        snaps = [h * 3600.0 for h in p.snapshot_hours if s.t < h * 3600.0 <= t_end + 1e-9]
        frames = []
        if p.maps_every_h > 0:
            step = p.maps_every_h * 3600.0
            k = math.floor(s.t / step + 1e-9) + 1
            while k * step <= t_end + 1e-9:
                frames.append(k * step)
                k += 1
        stops.update(snaps + frames)
        for ts in sorted(stops) + [t_end]:
            if ts <= s.t:
                continue
            s.advance_to(ts, self.aeration_slab(s.t), p.T_wall_K)
            if any(abs(ts - h) < 1e-6 for h in snaps):
                self.snapshots.append(self._snapshot(ts))
            if any(abs(ts - h) < 1e-6 for h in frames):
                self.map_frames.append(self._snapshot(ts))
        self.wall_s += time.perf_counter() - t0
        self._record(s.t)

    # -- read-out ------------------------------------------------------------------------
    def _stored(self) -> dict:
        st = self.solver.state()
        out = dict(water_kg=float(st["X_w"].sum()), Cs_kg=float(st["C_s"].sum()), X_kg=float(st["X"].sum()),
                   gas_H_J=0.0, gas_vap_kg=0.0)
        if self.p.gas is not None:
            g = self.solver.gas()
            out["gas_H_J"] = float(self.solver.eV * self.solver.rcp * g["T"].sum())
            out["gas_vap_kg"] = float(self.solver.eV * g["C"].sum())
        return out

    def optimum_o2_mol_h(self, t_s) -> np.ndarray:
        """Drum O2 uptake (mol/h) if every grain stayed at T_opt (closed-form logistic growth)."""
        gr = self.p.growth
        if gr is None:
            return np.zeros_like(np.asarray(t_s, float))
        mu, mo = float(gr.mu_max(self.T_opt_K)), float(gr.maintenance(self.T_opt_K))
        X = gr.logistic(np.asarray(t_s, float) - self.t_start, mu)
        r = gr.o2_per_biomass * mu * X * (1 - X / gr.X_max_kg) + mo * X
        return r * self.n * self.slabs / MW_O2 * 3600.0

    def _record(self, t: float) -> None:
        s, p = self.solver, self.p
        st = s.state()
        rates = s.rates()
        row = dict(t_s=t, o2_mol_h=rates["o2_kg"] * self.slabs / MW_O2 * 3600.0,
                   T_mean_C=float(st["T"].mean()) - ZERO_C_K, T_max_C=float(st["T"].max()) - ZERO_C_K,
                   T_min_C=float(st["T"].min()) - ZERO_C_K,
                   moisture=float(st["X_w"].sum() / st["C_s"].sum()),
                   aw_mean=float(np.mean(1 - np.exp(-7.96 * st["X_w"] / st["C_s"]))),
                   biomass=float(st["X"].sum() / (self.n * p.C_s0_kg)))
        for name, pt in p.sensors:
            near = np.hypot(*(self.x - np.asarray(pt)).T) <= self.d_p
            row[f"T_{name}_C"] = float(st["T"][near].mean()) - ZERO_C_K if near.any() else float("nan")
        if p.gas is not None:
            Q = self.aeration_slab(t)
            row["aeration_L_min"] = p.gas.aeration.rate(t) * 60e3
            g = s.gas()
            a, q = s.outlet_cell, Q * s.outlet_q_unit
            if q.sum() > 0:
                T_out = float((q * g["T"][a]).sum() / q.sum())
                C_out = float((q * g["C"][a]).sum() / q.sum())
                row["T_outlet_C"] = T_out - ZERO_C_K
                row["rh_outlet"] = float(C_out * R_GAS * T_out / (MW_WATER * psat_Pa(T_out)))
            else:
                row["T_outlet_C"] = row["rh_outlet"] = float("nan")
            row["T_gas_mean_C"] = float(g["T"].mean()) - ZERO_C_K
        c = s.counters()
        prev = self.series[-1] if self.series else None
        if prev is not None and c["steps"] > prev["steps"]:
            row["dt_mean_s"] = (t - prev["t_s"]) / (c["steps"] - prev["steps"])
        else:
            row["dt_mean_s"] = float("nan")
        row["steps"] = c["steps"]
        self.series.append(row)

    def metrics(self, sim) -> dict:
        r = self.series[-1]
        out = {"ssf_time_h": r["t_s"] / 3600.0, "ssf_o2_mol_h": r["o2_mol_h"],
               "ssf_o2_optimum_mol_h": float(self.optimum_o2_mol_h(r["t_s"])),
               "ssf_T_mean_C": r["T_mean_C"], "ssf_T_max_C": r["T_max_C"],
               "ssf_moisture_kg_kg": r["moisture"], "ssf_aw_mean": r["aw_mean"],
               "ssf_biomass_kg_kg": r["biomass"], "ssf_dt_s": r["dt_mean_s"]}
        for name, _pt in self.p.sensors:
            out[f"ssf_T_{name}_C"] = r[f"T_{name}_C"]
        if self.p.gas is not None:
            out.update(ssf_T_outlet_C=r["T_outlet_C"], ssf_rh_outlet=r["rh_outlet"],
                       ssf_aeration_L_min=r["aeration_L_min"])
        return out

    def _snapshot(self, t: float) -> dict:
        st = self.solver.state()
        snap = dict(hour=t / 3600.0, T_C=st["T"] - ZERO_C_K, moisture=st["X_w"] / st["C_s"], X_mg=st["X"] * 1e6)
        if self.p.gas is not None:
            g = self.solver.gas()
            snap["gas_T_C"] = self.grid.to_map(g["T"] - ZERO_C_K)
            snap["gas_C"] = self.grid.to_map(g["C"])
        return snap

    def at_hours(self, key: str, hours) -> list:
        """Linear interpolation of a series column at the given hours (NaN outside the run)."""
        t = np.array([r["t_s"] for r in self.series]) / 3600.0
        v = np.array([r[key] for r in self.series])
        return [float(np.interp(h, t, v)) if t[0] <= h <= t[-1] else None for h in hours]

    def balances(self) -> dict:
        """Relative closure of the energy, water and oxygen (substrate) balances since the start."""
        s, gr = self.solver, self.p.growth
        tl = s.tallies()
        now = self._stored()
        dE = tl["stored_particle_J"] + now["gas_H_J"] - self.E0["gas_H_J"]
        src = tl["metabolic_J"] + tl["wall_J"] + tl["inlet_enthalpy_J"] - tl["outlet_enthalpy_J"] - tl["latent_J"]
        scale_E = sum(abs(tl[k]) for k in ("metabolic_J", "wall_J", "latent_J")) + abs(tl["stored_particle_J"]) \
            + abs(tl["inlet_enthalpy_J"] - tl["outlet_enthalpy_J"])
        dW = (now["water_kg"] - self.E0["water_kg"]) + (now["gas_vap_kg"] - self.E0["gas_vap_kg"])
        srcW = tl["water_produced_kg"] + tl["vapour_in_kg"] - tl["vapour_out_kg"]
        scale_W = abs(tl["evaporated_kg"]) + abs(tl["water_produced_kg"]) + abs(tl["vapour_in_kg"]) \
            + abs(tl["vapour_out_kg"])
        out = dict(energy_residual_J=dE - src, energy_rel_error=abs(dE - src) / scale_E if scale_E else 0.0,
                   water_residual_kg=dW - srcW, water_rel_error=abs(dW - srcW) / scale_W if scale_W else 0.0,
                   tallies=tl)
        if gr is not None:
            used = -(now["Cs_kg"] - self.E0["Cs_kg"])
            expect = gr.substrate_per_o2 * tl["o2_kg"]
            out["oxygen_rel_error"] = abs(used - expect) / expect if expect else 0.0
            grown = now["X_kg"] - self.E0["X_kg"]
            out["biomass_rel_error"] = abs(grown - tl["biomass_grown_kg"]) / grown if grown else 0.0
        if self.p.method == "qss":
            out["note"] = ("qss: the gas holds no heat or vapour of its own; the closures count the change "
                           "of its quasi-steady content, so they measure the quasi-steady approximation too")
        return out

    def summary(self, sim) -> dict:
        s, p = self.solver, self.p
        c = s.counters()
        out = dict(method=p.method, tol=p.tol, integrated_to_h=s.t / 3600.0, grains=self.n,
                   contacts=self.n_pairs, wall_contacts=self.n_wall, slab_to_drum=self.slabs,
                   steps=c["steps"], rejected_steps=c["rejected"], dt_min_s=c["dt_min_s"], dt_max_s=c["dt_max_s"],
                   integrate_wall_s=self.wall_s, build_s=self.build_s, parameters=p.describe())
        hours = [40.0, 48.0]
        o2 = self.at_hours("o2_mol_h", hours)
        out["o2_mol_h_at"] = dict(zip(("40h", "48h"), o2))
        opt = [float(self.optimum_o2_mol_h(h * 3600.0)) for h in hours]
        out["o2_optimum_mol_h_at"] = dict(zip(("40h", "48h"), opt))
        out["o2_ratio_to_optimum_at"] = {k: (v / o if v is not None and o > 0 else None)
                                         for k, v, o in zip(("40h", "48h"), o2, opt)}
        out["biomass_yield_kg_per_kg_idm_at_45h"] = self.at_hours("biomass", [45.0])[0]
        out["T_mean_C_final"] = self.series[-1]["T_mean_C"]
        out["T_max_C_final"] = self.series[-1]["T_max_C"]
        out["balances"] = self.balances()
        if p.gas is not None:
            Q = self.aeration_slab(s.t)
            out["grid"] = self.grid.describe()
            out["pressure"] = self.pressure.as_dict() if hasattr(self.pressure, "as_dict") else {}
            out["superficial_velocity_mean_m_s"] = float((Q * s.v_unit)[s.counts > 0].mean())
            out["explicit_stability_dt_s"] = s.stiffness_dt(Q)
        return out

    def particle_values(self, sim) -> dict:
        st = self.solver.state()
        return {"T_C": st["T"] - ZERO_C_K, "moisture": st["X_w"] / st["C_s"], "biomass_mg": st["X"] * 1e6,
                "aw": 1 - np.exp(-7.96 * st["X_w"] / st["C_s"])}

    def nbytes(self) -> int:
        if self.solver is None:
            return 0
        nc = self.grid.n_cells if self.grid is not None else 0
        return 8 * (4 * 4 * self.n + 2 * self.n) + 8 * 14 * nc + 8 * self.n_pairs

    def plots(self, writer) -> None:
        from .plots import write_plots
        write_plots(self, writer.dir)
