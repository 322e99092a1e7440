"""Heat conduction module (docs/model.md section 5, thesis ch. 5) on tiny frozen beds.

Frozen beds (trajectory.FrozenSimulation) keep the contact set fixed and run no DEM kernel, so
the explicit heat update can be compared with closed forms:
  two grains:  dT(t) = dT0 (1 - 2 alpha dt_h)^n exactly, = dT0 exp(-2 alpha t) up to the explicit
               scheme's error n (2 alpha dt_h)^2 / 2 (first order in dt_h),
  one grain on a wall at T_w: T_w - T = (T_w - T0) (1 - alpha_wall dt_h)^n.
"""
import math

import numpy as np
import pytest

from ssf_taichi.errors import SSFInputError, SimulationError
from ssf_taichi.material import WHEAT
from ssf_taichi.modules.heat import HeatModule, HeatParams, HeatSource
from ssf_taichi.modules.history import ConstantT, StepT, TableT, ZERO_C_K, from_scene, table_from_csv
from ssf_taichi.walls import DrumMantle, Plane, Rotation

pytestmark = pytest.mark.usefixtures("ti_cpu")

D = WHEAT.d_p
A = 0.0146  # 1/s, Table 5.I at 34.7 degC


def frozen(x, modules, walls=(), radius=None, pad=0.02):
    from ssf_taichi.trajectory import frozen_bed
    return frozen_bed(x, modules, walls, radius=radius, pad=pad)


def hex_patch(nx, ny, s=0.999 * D):
    return np.array([[i * s + (j % 2) * s / 2, D / 2 * 0.999 + j * s * math.sqrt(3) / 2]
                     for j in range(ny) for i in range(nx)])


# ------------------------------------------------------------------ laws and histories

def test_alpha_law_matches_table_5_1():
    table = {22.0: 0.0130, 25.5: 0.0140, 34.7: 0.0146, 42.3: 0.0150}   # degC -> 1/s
    p = HeatParams()
    for T_C, a in table.items():
        assert abs(p.alpha(T_C + ZERO_C_K) / a - 1) < 0.03        # the linear fit is within 3 %
    assert p.alpha(ZERO_C_K + 34.7) == pytest.approx(0.0113 + 9e-5 * 34.7, rel=1e-12)
    assert HeatParams.constant_alpha(A).alpha(400.0) == A
    assert p.alpha(ZERO_C_K - 200.0) == 0.0                          # clipped, never negative


def test_wall_histories(tmp_path):
    assert ConstantT(300.0)(5.0) == 300.0
    s = StepT(293.15, 313.15, 60.0)
    assert s(59.999) == 293.15 and s(60.0) == 313.15 and s.bounds_K() == (293.15, 313.15)
    t = TableT((0.0, 100.0, 200.0), (290.0, 310.0, 300.0))
    assert t(50.0) == pytest.approx(300.0) and t(-5) == 290.0 and t(1e4) == 300.0
    f = tmp_path / "wall.csv"
    f.write_text("time_s,T_C\n0,20\n600,40\n")
    tab = table_from_csv(f)
    assert tab(300.0) == pytest.approx(30.0 + ZERO_C_K)
    assert isinstance(from_scene(20.0, 20.0, 0.0), ConstantT)
    with pytest.raises(SSFInputError, match="increase"):
        TableT((0.0, 0.0), (300.0, 300.0))
    bad = tmp_path / "bad.csv"
    bad.write_text("t,T\n0,1\n")
    with pytest.raises(SSFInputError, match="time_s"):
        table_from_csv(bad)


# ------------------------------------------------------------------ closed forms

def test_two_particles_against_explicit_and_exponential():
    heat = HeatModule(HeatParams.constant_alpha(A), T0_K=[300.0, 310.0])
    sim = frozen([[0.0, 0.0], [0.999 * D, 0.0]], [heat])
    sim.run(200.0)
    T = heat.temperatures()
    n, x = heat.steps, 2 * A * 0.1
    assert n == 2000
    ratio = (T[1] - T[0]) / 10.0
    assert ratio == pytest.approx((1 - x) ** n, rel=1e-9)              # the scheme, exactly
    err = ratio / math.exp(-2 * A * 200.0) - 1
    predicted = math.log1p(-x) * n + x * n                                # = -n x^2/2 - ...
    assert err == pytest.approx(math.expm1(predicted), rel=0.01)          # explicit error, -0.85 %
    assert -0.01 < err < 0
    assert T.sum() == pytest.approx(610.0, rel=1e-15)


def test_one_particle_against_the_wall():
    p = HeatParams(wall=ConstantT(310.0), T_init_K=300.0, alpha_wall_per_s=0.003)
    heat = HeatModule(p)
    sim = frozen([[0.0, 0.999 * D / 2]], [heat], walls=[Plane((0.0, 0.0), (0.0, 1.0), name="floor")])
    sim.run(100.0)
    T = heat.temperatures()[0]
    assert heat.steps == 1000
    assert 310.0 - T == pytest.approx(10.0 * (1 - 0.003 * 0.1) ** 1000, rel=1e-10)
    bal = heat.balance()
    assert bal["wall_input_K"] == pytest.approx(T - 300.0, rel=1e-10)
    assert bal["balance_rel_error"] < 1e-14


def test_heat_conserved_without_wall_and_order_independent():
    x = hex_patch(6, 5)
    rng = np.random.default_rng(1)
    T0 = 290.0 + 20.0 * rng.random(len(x))
    drum = DrumMantle(0.05, Rotation((0.01, 0.01), 0.0))   # a wall without exchange (wall=None)
    runs = []
    for perm in (np.arange(len(x)), rng.permutation(len(x))):
        heat = HeatModule(HeatParams(), T0_K=T0[perm])
        sim = frozen(x[perm], [heat], walls=[drum])
        sim.run(50.0)
        T = np.empty(len(x))
        T[perm] = heat.temperatures()
        runs.append(T)
        s = heat.summary(sim)
        assert s["adiabatic"] and s["contacts"] > 60
        assert s["balance_rel_error"] < 1e-14
        assert abs(T.sum() - T0.sum()) < 1e-9
    assert np.abs(runs[0] - T0).max() > 1.0                     # heat did flow
    np.testing.assert_allclose(runs[1], runs[0], rtol=1e-13)


def test_module_update_uses_alpha_of_the_pair_mean():
    T0 = [290.0, 330.0]
    heat = HeatModule(HeatParams(), T0_K=T0)
    sim = frozen([[0.0, 0.0], [0.999 * D, 0.0]], [heat])
    sim.run(0.1)
    a = HeatParams().alpha(310.0)
    assert heat.temperatures()[0] == pytest.approx(290.0 + a * 40.0 * 0.1, rel=1e-12)


def test_heat_source_matches_frozen_response():
    from ssf_taichi.modules.probe_fit import fit_alpha, frozen_response
    x = hex_patch(5, 4)
    n = len(x)
    rate = 0.03
    heat = HeatModule(HeatParams.constant_alpha(A, sources=(HeatSource((7,), rate),), T_init_K=300.0))
    sim = frozen(x, [heat])
    sim.run(20.0)
    pi, pj = heat.cs.pairs()
    pairs = np.stack([pi, pj], 1)
    ref = frozen_response(n, pairs, [], 7, A, 0.0, rate, 0.1, 200)
    assert heat.temperatures()[7] - 300.0 == pytest.approx(ref[-1], rel=1e-10)
    assert heat.balance()["source_input_K"] == pytest.approx(rate * 20.0, rel=1e-12)
    # alpha fit: exact round trip, and within 2 % with 5 mK noise on the curve
    t = 0.1 * np.arange(201)
    assert fit_alpha(t, ref, n, pairs, [], 7, 0.0, rate, 0.1)["alpha_per_s"] == pytest.approx(A, rel=1e-5)
    noisy = ref + np.random.default_rng(0).normal(0, 0.005, len(ref))
    assert fit_alpha(t, noisy, n, pairs, [], 7, 0.0, rate, 0.1)["alpha_per_s"] == pytest.approx(A, rel=0.02)


def test_heat_source_is_on_only_within_its_window():
    """dT/dt = rate for t in [t_on, t_off): the share of a step that the window covers, and a lone
    grain (no contacts, no wall) heated over 0.7 s of a 2 s run rises by rate x 0.7 s."""
    src = HeatSource((0,), 1.0, t_on_s=1.0, t_off_s=3.0)
    for (t0, t1), f in {(0.0, 2.0): 0.5, (2.0, 4.0): 0.5, (1.5, 2.5): 1.0, (3.0, 4.0): 0.0,
                        (0.0, 1.0): 0.0}.items():
        assert src.fraction(t0, t1) == pytest.approx(f, abs=1e-15)
    rate = 0.02
    heat = HeatModule(HeatParams.constant_alpha(A, sources=(HeatSource((0,), rate, t_on_s=0.55, t_off_s=1.25),),
                                                T_init_K=300.0))
    sim = frozen([[0.0, 0.0]], [heat])
    sim.run(2.0)
    assert heat.temperatures()[0] - 300.0 == pytest.approx(rate * 0.7, rel=1e-9)


def test_probe_response_with_wall_exchange_relaxes_to_rate_over_alpha_wall():
    """One pen grain touching the wall only: theta_k = (rate / alpha_w) (1 - (1 - dt alpha_w)^k),
    the explicit scheme's exact solution, levelling off at rate / alpha_w."""
    from ssf_taichi.modules.probe_fit import frozen_response
    rate, a_w, dt = 0.03, 0.2, 0.1
    out = frozen_response(1, np.zeros((0, 2), int), [0], 0, A, a_w, rate, dt, 400)
    k = np.arange(401)
    assert out == pytest.approx(rate / a_w * (1 - (1 - dt * a_w) ** k), rel=1e-12, abs=1e-15)
    assert out[-1] == pytest.approx(rate / a_w, rel=1e-3)


# ------------------------------------------------------------------ stability guard

def test_unstable_heat_step_refused_a_priori():
    heat = HeatModule(HeatParams.constant_alpha(0.5, dt_h_s=1.0))
    with pytest.raises(SSFInputError, match=r"dt_h = 1 s is unstable.*allowed: 0 < dt_h < 0\.333"):
        frozen([[0.0, 0.0], [0.999 * D, 0.0]], [heat])


def test_unstable_heat_step_refused_at_run_time():
    # a big grain touched by 12 small ones has twice the contacts the a-priori bound assumes
    Rb, rs = 3 * D / 2, D / 4
    ang = 2 * np.pi * np.arange(12) / 12
    ring = (Rb + rs) * 0.999 * np.stack([np.cos(ang), np.sin(ang)], 1)
    x = np.vstack([[0.0, 0.0], ring])
    radius = np.r_[Rb, np.full(12, rs)]
    T0 = np.r_[320.0, np.full(12, 300.0)]
    heat = HeatModule(HeatParams.constant_alpha(0.5, dt_h_s=0.3), T0_K=T0)
    sim = frozen(x, [heat], radius=radius)
    with pytest.raises(SimulationError, match=r"dt_h = 0.3 s is unstable here.*particle 0.*dt_h < 0\.16"):
        sim.run(0.3)
    np.testing.assert_array_equal(heat.temperatures(), T0)        # the refused step changed nothing


# ------------------------------------------------------------------ allocation

def test_mixing_only_scene_allocates_no_scalar_field(ssf_cache, monkeypatch):
    from ssf_taichi.engine import Simulation
    from ssf_taichi.scene import Context, load_scene, resolve_params
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    ctx = Context(log=lambda s: None)
    small = dict(diameter=0.06, fill=0.3, n_particles=25, settle_time=0.05)
    drum = load_scene("drum2d")
    setup = drum.build(resolve_params(drum, small), ctx)
    assert setup.model.modules == []
    sim = Simulation(setup.model)
    assert not any(hasattr(sim, a) for a in ("heat", "water", "T", "v_abs", "v_free"))
    assert not any(type(v).__name__ in ("ContactSet", "HeatModule", "WaterModule") for v in vars(sim).values())
    heated = load_scene("heat_drum2d")
    hs = heated.build(resolve_params(heated, dict(small, probe_depths="0.005")), ctx)
    assert [m.name for m in hs.model.modules] == ["heat"]
    heat = hs.model.modules[0]
    assert heat.T is None and heat.nbytes() == 0                  # nothing before the Simulation
    sim2 = Simulation(hs.model)
    assert heat.T is not None and heat.T.dtype == ti_f64()
    assert sim2.nbytes() - sim.nbytes() == heat.nbytes() > 0


def ti_f64():
    import taichi as ti
    return ti.f64


def test_heat_field_stays_float64_under_float32_dem():
    from ssf_taichi import runtime
    runtime.init("cpu", "f32")
    try:
        heat = HeatModule(HeatParams.constant_alpha(1e-6, dt_h_s=0.1), T0_K=[300.0, 300.001])
        sim = frozen([[0.0, 0.0], [0.999 * D, 0.0]], [heat])
        sim.run(10.0)
        T = heat.temperatures()
        # increments of 1e-10 K per step on 300 K: lost in float32 (ulp 3e-5 K), kept in float64
        # (ulp 6e-14 K: 100 roundings of up to 3e-14 K on a 1e-8 K rise)
        assert np.float32(300.0) + np.float32(1e-10) == np.float32(300.0)
        assert T[0] - 300.0 == pytest.approx(1e-3 * (1 - (1 - 2e-7) ** 100) / 2, rel=1e-3)
        assert heat.T.dtype == ti_f64() and sim.x.dtype != ti_f64()
    finally:
        runtime.init("cpu", "f64")
