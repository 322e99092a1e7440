"""Two-phase growth model (ssf_taichi/twophase, docs/model.md section 8): growth against the
closed-form logistic, stoichiometry, conduction and wall laws, gas-grain relaxation, balance
closures, quasi-steady gas against the explicit method, the scene, and bad input."""
import math
import subprocess
import sys

import numpy as np
import pytest

from ssf_taichi.errors import SimulationError, SSFInputError
from ssf_taichi.modules.history import ZERO_C_K
from ssf_taichi.twophase.params import (MW_AIR, MW_WATER, P_ATM, Aeration, GasParams, GrowthParams,
                                        TwoPhaseParams, psat_Pa)

GR = GrowthParams()
NOGAS = dict(gas=None, wall_exchange=False)


def _solver(p, n, pairs=(), walls=(), grid=None, flows=None):
    from ssf_taichi.twophase.solver import TwoPhaseSolver
    return TwoPhaseSolver(p, n, np.asarray(pairs, np.int64).reshape(-1, 2), np.asarray(walls, np.int64), grid, flows)


def _one_cell(n_grains, eV_volume=4.3e-7, M=3):
    """A 3 x 3 grid whose centre is the only gas cell (an INLET cell of zero flow), all grains in it."""
    from ssf_taichi.twophase.darcy import HEADSPACE, INLET, face_flows
    from ssf_taichi.twophase.grid import GasGrid
    kind = np.full((M, M), HEADSPACE, np.int8)
    kind[1, 1] = INLET
    P = np.where(kind == INLET, 1.0, 0.0)
    index = np.full((M, M), -1)
    index[1, 1] = 0
    grid = GasGrid(M=M, R=0.01, width_m=0.01, volume_m3=eV_volume, face_m2=4.9e-5, kind=kind,
                   cell_of=np.full(n_grains, 4), index=index, cells=np.array([4]),
                   counts=np.array([n_grains]), inlet_xz_m=(0.0, 0.0))
    flows = face_flows(kind, P, 0.0)
    flows.P = P
    return grid, flows


# -- growth and stoichiometry ---------------------------------------------------------------

def test_ratkowsky_values_and_clipping():
    T = 34.0 + ZERO_C_K
    s = 0.1355 * (T - 286.02) * (1 - math.exp(0.0386 * (T - 321.94)))
    assert GR.mu_max(T) == pytest.approx(s * s / 86400, rel=1e-12, abs=0)
    assert GR.mu_max(286.0) == 0.0 and GR.mu_max(322.5) == 0.0   # no regrowth of the square past T_max
    assert GR.maintenance(T) == pytest.approx((0.0889 * (T - 286.02) * (1 - math.exp(0.0188 * (T - 321.94)))) ** 2
                                              / 86400, rel=1e-12, abs=0)


def test_isothermal_growth_matches_closed_form_logistic_and_yields(ti_cpu):
    """Each grain at its own constant T for 45 h: biomass against the closed-form logistic, and
    substrate and water against the yields of Eqs. 13, 15, 16 with the closed-form O2 integral."""
    p = TwoPhaseParams(tol=1e-6, dt_max_s=3600.0, isothermal=True, **NOGAS)
    T = np.array([300.0, 307.15, 312.0, 318.0])
    s = _solver(p, len(T))
    s.set_state(T, p.X_w0_kg, p.C_s0_kg, GR.X0_kg)
    t = 45 * 3600.0
    s.advance_to(t, 0.0, p.T_wall_K)
    st = s.state()
    mu, mo = GR.mu_max(T), GR.maintenance(T)
    X = GR.logistic(t, mu)
    assert np.abs(st["X"] / X - 1).max() < 1e-5
    A = GR.X_max_kg / GR.X0_kg - 1
    intX = GR.X_max_kg / mu * np.log((np.exp(mu * t) + A) / (1 + A))
    o2 = GR.o2_per_biomass * (X - GR.X0_kg) + mo * intX
    assert st["C_s"] - p.C_s0_kg == pytest.approx(-GR.substrate_per_o2 * o2, rel=1e-5, abs=0)
    assert st["X_w"] - p.X_w0_kg == pytest.approx(GR.water_per_o2 * o2, rel=1e-5, abs=0)
    assert s.tallies()["o2_kg"] == pytest.approx(o2.sum(), rel=1e-5, abs=0)
    # Eq. 15 by hand, in grams: (1.22 * 18 - 2 * 1.16 * 24.42 - 3 * 1.46) / 32 g water per g O2
    assert GR.water_per_o2 == pytest.approx((1.22 * 18 - 2 * 1.16 * 24.42 - 3 * 1.46) / 32, rel=1e-12)
    assert GR.substrate_per_o2 == pytest.approx(1.46 * 30 / 32, rel=1e-12)
    # Eq. 13 by hand: 32 g O2 per 1.16 Cmol of biomass (24.42 g/Cmol)
    assert GR.o2_per_biomass == pytest.approx(32 / (1.16 * 24.42), rel=1e-12)


def test_growth_error_falls_with_tol(ti_cpu):
    errs = []
    for tol in (1e-3, 1e-5):
        p = TwoPhaseParams(tol=tol, dt_max_s=3600.0, isothermal=True, **NOGAS)
        s = _solver(p, 1)
        s.set_state(307.15, p.X_w0_kg, p.C_s0_kg, GR.X0_kg)
        s.advance_to(45 * 3600.0, 0.0, p.T_wall_K)
        errs.append(abs(s.state()["X"][0] / GR.logistic(45 * 3600.0, GR.mu_max(307.15)) - 1))
    assert errs[1] < errs[0] / 30 and errs[0] < 5e-3


def test_metabolic_heat_warms_an_adiabatic_grain(ti_cpu):
    """No gas, no wall: dT/dt = r_q / C_p with r_q = r_O2 dH_o (Eq. 14) and the heat capacity of
    Eq. 7."""
    p = TwoPhaseParams(tol=1e-8, **NOGAS)
    s = _solver(p, 1)
    T0 = 307.15
    s.set_state(T0, p.X_w0_kg, p.C_s0_kg, GR.X0_kg)
    dt = 60.0
    s.advance_to(dt, 0.0, p.T_wall_K)
    X = GR.X0_kg
    ro2 = GR.o2_per_biomass * GR.mu_max(T0) * X * (1 - X / GR.X_max_kg) + GR.maintenance(T0) * X
    Cp = (p.C_s0_kg + X) * p.cp_s + p.X_w0_kg * p.cp_w + GR.X_wx * X * p.cp_w
    assert s.state()["T"][0] - T0 == pytest.approx(ro2 * GR.dH_o_J_kg / Cp * dt, rel=2e-3, abs=0)


def test_midpoint_rk2_is_second_order_at_fixed_steps(ti_cpu):
    """Steps held at dt_max (tol so loose that every step is accepted): halving the step divides
    the biomass error by ~4 (midpoint RK2; Euler would give 2)."""
    errs = []
    for dt in (3600.0, 1800.0):
        p = TwoPhaseParams(tol=0.5, dt_max_s=dt, dt_init_s=dt, isothermal=True, **NOGAS)
        s = _solver(p, 1)
        s.set_state(307.15, p.X_w0_kg, p.C_s0_kg, GR.X0_kg)
        s.advance_to(36 * 3600.0, 0.0, p.T_wall_K)
        assert s.counters()["rejected"] == 0
        errs.append(abs(s.state()["X"][0] / GR.logistic(36 * 3600.0, GR.mu_max(307.15)) - 1))
    assert 3.5 < errs[0] / errs[1] < 4.5


def test_physical_constants():
    assert psat_Pa(298.15) == pytest.approx(3169.0, rel=3e-3)      # steam tables: 3.169 kPa at 25 degC
    assert psat_Pa(313.15) == pytest.approx(7384.0, rel=3e-3)      # 7.384 kPa at 40 degC
    g = GasParams()
    C_in = 3169.0 * 0.018 / (8.314 * 298.15)                       # saturated at 25 degC, kg/m^3
    assert g.C_in == pytest.approx(C_in, rel=3e-3)
    assert g.cp_gas == pytest.approx(1005.0 + C_in / 1.14 * 1857.0, rel=1e-4)   # Eq. 4b


def test_slab_stands_for_L_over_dp_slabs(ti_cpu):
    """Eq. 4c: a gas cell is one grain thick; drum aeration enters the slab times d_p / L, and
    the drum's O2 uptake is the slab's times L / d_p."""
    sim, m = _small_bed_module(aeration="0:6")
    g = m.grid
    assert g.volume_m3 == pytest.approx(m.d_p * (2 * m.p.drum_radius_m / 16) ** 2, rel=1e-12)
    assert m.aeration_slab(0.0) == pytest.approx(6 / 60e3 * m.d_p / 0.4, rel=1e-12)
    assert m.solver.Q == pytest.approx(m.aeration_slab(0.0), rel=1e-12)
    o2 = m.solver.rates()["o2_kg"]
    assert m.series[-1]["o2_mol_h"] == pytest.approx(o2 * 0.4 / m.d_p / 0.032 * 3600, rel=1e-12)
    inflow = m.solver.Q * m.solver.qin.to_numpy().sum()
    assert inflow == pytest.approx(m.solver.Q, rel=1e-12)



def test_mass_transfer_scales_with_the_root_of_the_velocity(ti_cpu):
    """Eq. 6: k = k(v1) sqrt(v2 / v1): four times the aeration doubles k in every cell; 'none'
    keeps k_ref; the bed-mean velocity of 'mean' is the mean of the local ones."""
    sim, m = _small_bed_module(aeration="0:1")
    k1 = m.solver.k_cell.copy()
    m.solver.set_aeration(4 * m.solver.Q)
    assert m.solver.k_cell == pytest.approx(2 * k1, rel=1e-12, abs=0)
    sim, m = _small_bed_module(aeration="0:1", k_scaling="none")
    assert np.all(m.solver.k_cell == m.p.gas.k_ref_m_s)
    v = m.solver.Q * m.solver.v_unit[m.solver.counts > 0]
    sim, mm = _small_bed_module(aeration="0:1", k_scaling="mean")
    assert mm.solver.k_cell[0] == pytest.approx(0.00492 * math.sqrt(v.mean() / 0.04), rel=1e-12)



def test_superficial_velocity_at_the_inlet_is_the_flow_over_a_face(ti_cpu):
    """Eq. 6's velocity: all air entering the inlet cell leaves it through its faces, so its
    superficial velocity at unit aeration is 1 / (face area), the face being one grain deep
    (d_p) and one cell wide."""
    sim, m = _small_bed_module(aeration="0:1")
    g, s = m.grid, m.solver
    assert g.face_m2 == pytest.approx(m.d_p * g.width_m, rel=1e-12)
    inlet = np.flatnonzero(s._qin_host > 0)
    assert len(inlet) == 1 and s._qin_host[inlet[0]] == pytest.approx(1.0, rel=1e-12)
    assert s.v_unit[inlet[0]] == pytest.approx(1.0 / g.face_m2, rel=1e-9)


def test_rim_grains_exchange_heat_with_the_wall(ti_cpu):
    """The grains within the contact gap of the mantle (the small bed puts its outermost grains
    0.2 mm from it) are the wall contacts of Eq. 8; none of the inner grains is."""
    sim, m = _small_bed_module(aeration="0:0")
    gap = m.p.conduction.contact_gap_m
    clearance = m.p.drum_radius_m - (np.hypot(m.x[:, 0], m.x[:, 1]) + m.r)     # grain surface to wall
    assert clearance.min() == pytest.approx(0.2e-3, rel=1e-6)
    assert m.n_wall == int((clearance <= gap).sum()) and 0 < m.n_wall < m.n // 4


# -- conduction and wall (the heat module's law, Eq. 8) ---------------------------------------

def test_contact_conduction_uses_alpha_of_T_and_conserves_heat(ti_cpu):
    p = TwoPhaseParams(tol=1e-9, growth=None, **NOGAS)
    s = _solver(p, 2, pairs=[(0, 1)])
    s.set_state(np.array([300.0, 310.0]), p.X_w0_kg, p.C_s0_kg, 0.0)
    dt = 5.0
    s.advance_to(dt, 0.0, p.T_wall_K)
    T = s.state()["T"]
    a = p.conduction.alpha(305.0)
    Cp = p.C_s0_kg * p.cp_s + p.X_w0_kg * p.cp_w
    # equal capacities: the difference decays as exp(-2 a t) (alpha(T) is symmetric about the mean)
    assert T[1] - T[0] == pytest.approx(10.0 * math.exp(-2 * a * p.conduction_capacity / Cp * dt), rel=1e-6, abs=0)
    assert T.sum() == pytest.approx(610.0, rel=1e-13, abs=0)
    # Eq. 8's capacity by hand: 40 mg dry wheat at 2300 J/(kg K) and 32 mg water at 4184
    assert p.conduction_capacity == pytest.approx(4e-5 * 2300 + 3.2e-5 * 4184, rel=1e-12)


def test_wall_contact_relaxes_to_the_wall(ti_cpu):
    p = TwoPhaseParams(tol=1e-9, growth=None, gas=None, T_wall_K=310.0)
    s = _solver(p, 1, walls=[0])
    s.set_state(300.0, p.X_w0_kg, p.C_s0_kg, 0.0)
    s.advance_to(100.0, 0.0, 310.0)
    Cp = p.C_s0_kg * p.cp_s + p.X_w0_kg * p.cp_w
    k = p.conduction.alpha_wall_per_s * p.conduction_capacity / Cp
    assert 310.0 - s.state()["T"][0] == pytest.approx(10.0 * math.exp(-k * 100.0), rel=1e-6, abs=0)


# -- gas exchange ------------------------------------------------------------------------------

def test_grain_and_gas_cell_relax_to_equilibrium_with_the_expected_time_constant(ti_cpu):
    """One grain in a sealed gas cell, no growth, no evaporation (k = 0): T_p - T_gas decays as
    exp(-t / tau), tau = 1 / (h a_p (1/C_p + 1/C_gas)), towards the capacity-weighted mean."""
    gas = GasParams(k_ref_m_s=0.0, k_scaling="none", aeration=Aeration((0.0,), (0.0,)))
    p = TwoPhaseParams(tol=1e-9, growth=None, gas=gas, wall_exchange=False, method="explicit")
    grid, flows = _one_cell(1)
    s = _solver(p, 1, grid=grid, flows=flows)
    s.set_state(310.0, p.X_w0_kg, p.C_s0_kg, 0.0)
    s.set_gas(300.0, gas.C_in)
    Cp = p.C_s0_kg * p.cp_s + p.X_w0_kg * p.cp_w
    Cg = gas.porosity * grid.volume_m3 * gas.rho_air * gas.cp_gas
    tau = 1.0 / (gas.h_W_m2K * p.a_p_m2 * (1 / Cp + 1 / Cg))
    s.advance_to(2 * tau, 0.0, p.T_wall_K)
    Tp, Tg = s.state()["T"][0], s.gas()["T"][0]
    assert Tp - Tg == pytest.approx(10.0 * math.exp(-2.0), rel=1e-6, abs=0)
    assert (Cp * Tp + Cg * Tg) == pytest.approx(Cp * 310.0 + Cg * 300.0, rel=1e-13, abs=0)
    assert tau < 0.1    # the stiffness that the quasi-steady method removes


def test_evaporation_cools_the_grain_and_humidifies_the_gas(ti_cpu):
    """A wet grain in a sealed cell of dry air at the same temperature: water leaves the grain,
    the vapour arrives in the gas, and the grain cools (the sign Eq. 7 needs)."""
    gas = GasParams(k_scaling="none", aeration=Aeration((0.0,), (0.0,)), rh_in=0.0)
    p = TwoPhaseParams(tol=1e-8, growth=None, gas=gas, wall_exchange=False, method="explicit")
    grid, flows = _one_cell(1, eV_volume=4.3e-6)
    s = _solver(p, 1, grid=grid, flows=flows)
    s.set_state(307.0, p.X_w0_kg, p.C_s0_kg, 0.0)
    s.set_gas(307.0, 0.0)
    s.advance_to(0.05, 0.0, p.T_wall_K)
    st, g = s.state(), s.gas()
    assert st["X_w"][0] < p.X_w0_kg
    assert g["C"][0] * gas.porosity * grid.volume_m3 == pytest.approx(p.X_w0_kg - st["X_w"][0], rel=1e-9, abs=0)
    assert st["T"][0] < 307.0
    # the vapour tends to the grain's equilibrium, never above it
    s.advance_to(200.0, 0.0, p.T_wall_K)
    g, st = s.gas(), s.state()
    aw = 1 - math.exp(-7.96 * st["X_w"][0] / st["C_s"][0])
    mf = aw * psat_Pa(st["T"][0]) * g["T"][0] / (st["T"][0] * P_ATM)     # E = 0 (Eq. 5)
    assert g["C"][0] == pytest.approx(MW_WATER * gas.rho_air * mf / (MW_AIR * (1 - mf)), rel=1e-6, abs=0)


def _small_bed_module(method="qss", aeration="0:0.5", hours=(), tol=1e-4, growth=True, p_kw=None, **gas_kw):
    from ssf_taichi.twophase.reference import small_bed
    return small_bed(method, tol, aeration, hours, growth, p_kw=p_kw, gas_kw=gas_kw)


def test_sealed_bed_balances_close_to_round_off(ti_cpu):
    """No aeration, explicit method, growth, evaporation, conduction and wall: the energy and
    water balances (stored = sources) close to round-off; the substrate matches the O2 used."""
    sim, m = _small_bed_module(method="explicit", aeration="0:0", tol=1e-3, k_scaling="none")
    m.advance(600.0)
    b = m.balances()
    # the stored changes are differences of large sums (water: 1e-4 of the grains' water), so
    # round-off of the difference is ~1e-12 / 1e-4
    assert b["energy_rel_error"] < 1e-10
    assert b["water_rel_error"] < 1e-9
    assert b["oxygen_rel_error"] < 1e-9
    tl = b["tallies"]
    assert tl["metabolic_J"] > 0 and tl["evaporated_kg"] != 0 and tl["inlet_enthalpy_J"] == 0


def test_aerated_bed_flow_carries_heat_and_vapour_out(ti_cpu):
    sim, m = _small_bed_module(method="explicit", aeration="0:2", tol=1e-3)
    m.advance(300.0)
    b = m.balances()
    assert b["energy_rel_error"] < 1e-9 and b["water_rel_error"] < 1e-9
    tl = b["tallies"]
    assert tl["outlet_enthalpy_J"] > 0 and tl["vapour_out_kg"] > tl["vapour_in_kg"]   # the bed dries


def test_quasi_steady_gas_agrees_with_the_explicit_method(ti_cpu):
    out = {}
    for method in ("explicit", "qss"):
        sim, m = _small_bed_module(method=method, aeration="0:2", tol=1e-5)
        m.advance(1800.0)
        out[method] = (m.solver.state(), m.solver.gas(), m.solver.counters())
    (se, ge, ce), (sq, gq, cq) = out["explicit"], out["qss"]
    # the quasi-steady error is the gas' own storage: its heat lags by tau_gas ~ 0.02 s (~1e-3 K
    # in the inlet's start-up), and the change of its vapour content, at most all of it, is
    # evaporated instead of stored: bounded by the latent heat of the gas' vapour over the grains
    # (~0.02 K here)
    Cp = (TwoPhaseParams().C_s0_kg * 2300 + TwoPhaseParams().X_w0_kg * 4184)
    g = m.p.gas
    bound = g.porosity * m.grid.volume_m3 * ge["C"].sum() * 2.5e6 / (m.n * Cp)
    assert 0.5 < np.ptp(se["T"]) and np.abs(se["T"] - sq["T"]).max() < max(bound, 2e-3)
    assert np.abs(se["X_w"] / sq["X_w"] - 1).max() < 1e-4
    assert np.abs(ge["T"] - gq["T"]).max() < max(bound, 2e-3)
    assert cq["steps"] * 20 < ce["steps"]      # the point of the quasi-steady gas


def test_module_outputs_and_snapshots(ti_cpu, tmp_path):
    sim, m = _small_bed_module(hours=(0.5,), tol=1e-3, p_kw=dict(maps_every_h=0.5))
    m.advance(3600.0)
    row = m.metrics(sim)
    assert row["ssf_time_h"] == pytest.approx(1.0)
    assert 0 < row["ssf_o2_mol_h"] and row["ssf_aeration_L_min"] == pytest.approx(0.5)
    assert row["ssf_o2_mol_h"] == pytest.approx(row["ssf_o2_optimum_mol_h"], rel=0.05)
    assert len(m.snapshots) == 1 and m.snapshots[0]["hour"] == pytest.approx(0.5)
    assert m.snapshots[0]["gas_T_C"].shape == (16, 16)
    from ssf_taichi.twophase.plots import write_plots
    paths = write_plots(m, tmp_path)
    assert (tmp_path / "plots" / "maps.png").stat().st_size > 1000 and len(paths) == 6
    assert [f["hour"] for f in m.map_frames] == pytest.approx([0.0, 0.5, 1.0])
    assert len(list((tmp_path / "maps" / "frames").glob("*.png"))) == 3
    assert (tmp_path / "maps" / "movie.mp4").stat().st_size > 1000
    summ = m.summary(sim)
    assert summ["grid"]["M"] == 16 and summ["pressure"]["residual"] < 1e-9
    # the read-outs of the last record: outlet air flow-weighted over the outlet faces, near
    # saturation (in equilibrium with grains of a_w 0.998); biomass per kg initial dry matter
    rec, st, g, s = m.series[-1], m.solver.state(), m.solver.gas(), m.solver
    q, a = s.outlet_q_unit, s.outlet_cell
    T_out = (q * g["T"][a]).sum() / q.sum()
    assert np.ptp(g["T"][a]) > 0.01                                 # the weighting matters here
    assert rec["T_outlet_C"] == pytest.approx(T_out - ZERO_C_K, rel=1e-12)
    C_out = (q * g["C"][a]).sum() / q.sum()
    assert rec["rh_outlet"] == pytest.approx(C_out * 8.314462618 * T_out / (0.018015 * psat_Pa(T_out)), rel=2e-3)
    assert 0.95 < rec["rh_outlet"] < 1.1
    assert rec["biomass"] == pytest.approx(st["X"].sum() / (m.n * m.p.C_s0_kg), rel=1e-12)
    assert abs(st["C_s"].sum() / (m.n * m.p.C_s0_kg) - 1) > 1e-5    # substrate used: C_s differs
    assert rec["moisture"] == pytest.approx(st["X_w"].sum() / st["C_s"].sum(), rel=1e-12)


def test_aeration_schedule_changes_the_flow_at_its_time(ti_cpu):
    sim, m = _small_bed_module(aeration="0:3,0.5:15", tol=1e-3)
    m.advance(1800.0)
    q_before = m.solver.Q
    m.advance(3600.0)
    assert m.solver.Q == pytest.approx(5 * q_before, rel=1e-12)
    assert m.series[-1]["aeration_L_min"] == pytest.approx(15.0)


def test_no_module_no_fields(ti_cpu, monkeypatch):
    """A scene that does not opt in allocates no gas grid and no growth field; gas=None solves no
    pressure and allocates no gas field."""
    from ssf_taichi.twophase import solver as solver_mod
    made = []
    orig = solver_mod.TwoPhaseSolver.__init__
    monkeypatch.setattr(solver_mod.TwoPhaseSolver, "__init__", lambda self, *a, **k: (made.append(1), orig(self, *a, **k))[1])
    from ssf_taichi.trajectory import frozen_bed
    from ssf_taichi.fill import hex_in_circle
    sim = frozen_bed(hex_in_circle(0.05, 50, 4.9e-3, rng=np.random.default_rng(1)), [])
    sim.advance(3)
    assert made == [] and not any(m.name == "ssf" for m in sim.model.modules)
    from ssf_taichi.twophase import darcy
    monkeypatch.setattr(darcy, "solve_pressure", lambda *a, **k: pytest.fail("pressure solved without gas"))
    from ssf_taichi.twophase.module import TwoPhaseModule
    m = TwoPhaseModule(TwoPhaseParams(drum_radius_m=0.05, gas=None, growth=None))
    frozen_bed(hex_in_circle(0.05, 50, 4.9e-3, rng=np.random.default_rng(1)), [m])
    assert made == [1] and m.grid is None and not hasattr(m.solver, "g")


# -- the closed-form check of the ch. 6 appendix ------------------------------------------------

def test_appendix_water_balance():
    from ssf_taichi.twophase.appendix import evaporative_water, water_activity_a5
    r = evaporative_water(1.2)
    assert r["dW_ev"] == pytest.approx(-1.2 * 4.5e5 / 2.5e6, rel=1e-12)
    assert r["x_ws"] == pytest.approx(0.578, rel=0.01)      # thesis 0.578; its constants give 0.581
    assert r["a_w"] == pytest.approx(0.982, abs=5e-4)
    assert water_activity_a5(0.578) == pytest.approx(0.982, abs=5e-4)
    # Eqs. A2-A4 term by term at 1.2 mol O2 per kg IDM, the thesis' constants
    o = 1.2
    dW = -o * 4.5e5 / 2.5e6 - o * 1.16 * 0.025 * 2 + o * 1.22 * 0.018 - o * 1.46 * 0.003
    dSDM = -o * 1.46 * 0.030 - o * 0.76 * 0.02763
    assert r["dW"] == pytest.approx(dW, rel=1e-12) and r["dSDM"] == pytest.approx(dSDM, rel=1e-12)
    assert r["x_ws"] == pytest.approx((0.8 + dW) / (1 + dSDM), rel=1e-12)
    assert r["x_ws"] == pytest.approx(0.5807, abs=1e-4)


# -- bad input -----------------------------------------------------------------------------------

def test_bad_parameters_are_refused():
    with pytest.raises(SSFInputError, match="aeration rate"):
        Aeration((0.0,), (-1e-4,))
    with pytest.raises(SSFInputError, match="aeration rate"):
        Aeration((0.0,), (float("nan"),))
    with pytest.raises(SSFInputError, match="aeration times"):
        Aeration((0.0, 0.0), (1e-4, 2e-4))
    with pytest.raises(SSFInputError, match="cannot be read"):
        Aeration.parse("six")
    with pytest.raises(SSFInputError, match="T_in_K"):
        GasParams(T_in_K=350.0)
    with pytest.raises(SSFInputError, match="h_W_m2K"):
        GasParams(h_W_m2K=float("nan"))
    with pytest.raises(SSFInputError, match="T_wall_K"):
        TwoPhaseParams(T_wall_K=263.0)
    with pytest.raises(SSFInputError, match="M"):
        GasParams(M=2)
    with pytest.raises(SSFInputError, match="X_max_kg"):
        GrowthParams(X_max_kg=1e-9)


def test_grid_too_coarse_and_inlet_outside_bed_are_refused():
    from ssf_taichi.fill import hex_in_circle
    from ssf_taichi.twophase.grid import GasGrid
    x = hex_in_circle(0.15, 1137, 4.9e-3, rng=np.random.default_rng(0))
    with pytest.raises(SSFInputError, match=r"gas grid M = 5 is too coarse.*allowed: M >= "):
        GasGrid.build(x, 4.9e-3, 0.15, GasParams(M=5))
    with pytest.raises(SSFInputError, match=r"inlet position \(0, 0.1\) m .* not a bed cell"):
        GasGrid.build(x, 4.9e-3, 0.15, GasParams(M=32, inlet_xz_m=(0.0, 0.1)))
    g = GasGrid.build(x, 4.9e-3, 0.15, GasParams(M=32))
    assert 3 <= g.counts.mean() <= 5          # the Decision M = 32: 3-5 grains per cell (thesis)


def test_temperature_leaving_the_antoine_range_stops_the_run(ti_cpu):
    """Dry air at 274 K cools wet grains by evaporation below 273 K, the end of the P_sat fit."""
    sim, m = _small_bed_module(aeration="0:5", growth=False, T_in_K=274.0, rh_in=0.0,
                               p_kw=dict(T_init_K=274.0, T_wall_K=274.0))
    with pytest.raises(SimulationError, match=r"(grain \d+|gas cell \(\d+, \d+\)) temperature .* left the "
                                              r"Antoine range 273-333 K"):
        m.advance(3600.0)


def test_cli_refuses_a_coarse_grid_with_status_2(ssf_cache, tmp_path):
    import os
    env = dict(os.environ, SSF_CACHE=str(ssf_cache), TI_SKIP_VERSION_CHECK="ON")
    r = subprocess.run([sys.executable, "-m", "ssf_taichi", "scene", "ssf_drum", "--set", "M=4", "--set",
                        "n_particles=120", "--set", "diameter=0.1", "--set", "premix_rotations=0",
                        "--set", "settle_time=0.1", "--out", str(tmp_path / "o"), "--no-progress"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "gas grid M = 4 is too coarse" in r.stderr + r.stdout
    assert "Traceback" not in r.stderr


def test_fine_grid_bed_has_no_headspace_inside():
    """Cells smaller than a grain: the voids between grains are bed, not outlet (the bed's cells
    form one region with no headspace cell enclosed by it), and the grid still finds the inlet."""
    from scipy.ndimage import label
    from ssf_taichi.fill import hex_in_circle
    from ssf_taichi.twophase.darcy import BED, HEADSPACE, INLET
    from ssf_taichi.twophase.grid import GasGrid
    x = hex_in_circle(0.15, 1137, 4.9e-3, rng=np.random.default_rng(0))
    for M in (32, 128):
        g = GasGrid.build(x, 4.9e-3, 0.15, GasParams(M=M))
        bed = (g.kind == BED) | (g.kind == INLET)
        assert label(bed)[1] == 1
        head = g.kind == HEADSPACE
        lab, n = label(head)
        assert n == 1          # one headspace region above the bed: none trapped in it
        area = bed.sum() * g.width_m ** 2
        assert area == pytest.approx(1137 * 4.9e-3 ** 2 * 1.04 ** 2 * math.sqrt(3) / 2, rel=0.25)
