"""Sprayed-water module (docs/model.md section 6, thesis ch. 5) on tiny frozen beds.

Grains in a row touching their neighbours (A - B - C ...) with hand-set absorbed and free
volumes, k_abs = 0 where the arithmetic should stay exact, one water step (u = 1/s, dt_w = 1 s:
full sharing), compared with the FILL-then-share rule worked out by hand. Volumes in units of
1e-9 m^3 (1 uL); V_abs0 = 2 uL.
"""
import math

import numpy as np
import pytest

from ssf_taichi.errors import SSFInputError
from ssf_taichi.material import WHEAT
from ssf_taichi.modules.spray import SprayParams, deposit, surface_weights
from ssf_taichi.modules.water import UL, WaterModule, WaterParams
from ssf_taichi.walls import Plane

pytestmark = pytest.mark.usefixtures("ti_cpu")

D = WHEAT.d_p
V0 = 2.0 * UL


def frozen(x, modules, walls=(), pad=0.02):
    from ssf_taichi.trajectory import frozen_bed
    return frozen_bed(x, modules, walls, pad=pad)


def row(n, z=0.0):
    return np.array([[i * 0.999 * D, z] for i in range(n)])


def hex_patch(nx, ny, s=0.999 * D):
    return np.array([[i * s + (j % 2) * s / 2, D / 2 * 0.999 + j * s * math.sqrt(3) / 2]
                     for j in range(ny) for i in range(nx)])


def one_step(x, v_abs_uL, v_free_uL, walls=(), **kw):
    w = WaterModule(WaterParams(V_abs0_m3=V0, k_abs_m3_s=kw.pop("k_abs", 0.0), **kw))
    sim = frozen(x, [w], walls)
    w.set_state(np.asarray(v_abs_uL) * UL, np.asarray(v_free_uL) * UL)
    sim.run(w.interval_s)
    assert w.steps == 1
    va, vf = w.volumes()
    return va / UL, vf / UL, w


# ------------------------------------------------------------------ absorption (Eq. 5.5)

def test_absorption_below_threshold_is_immediate():
    va, vf, _ = one_step(row(1), [0.5], [1.2], k_abs=2e-12)
    assert va[0] == pytest.approx(1.7) and vf[0] == 0.0


def test_absorption_above_threshold_fills_pores_then_runs_at_k_abs():
    k = 2e-12                                   # m^3/s = 0.002 uL/s
    va, vf, _ = one_step(row(1), [0.5], [3.0], k_abs=k)
    assert va[0] == pytest.approx(2.0 + 0.002, rel=1e-12)       # V_abs0 at once, then k_abs dt
    assert vf[0] == pytest.approx(3.5 - 2.002, rel=1e-12)
    va, vf, _ = one_step(row(1), [2.0], [0.001], k_abs=k)          # less free water than k_abs dt
    assert va[0] == pytest.approx(2.001) and vf[0] == 0.0


def test_absorption_rate_is_per_second_not_per_step():
    """Above V_abs0 a grain absorbs at k_abs (m^3/s): one step of dt_w = 0.25 s absorbs
    k_abs x 0.25 s, a quarter of what a 1 s step does (Eq. 5.5b is a rate)."""
    k = 2e-12                                   # m^3/s = 0.002 uL/s
    va, vf, w = one_step(row(1), [2.0], [3.0], k_abs=k, dt_w_s=0.25)
    assert w.interval_s == 0.25
    assert va[0] == pytest.approx(2.0 + 0.002 * 0.25, rel=1e-12)
    assert vf[0] == pytest.approx(3.0 - 0.002 * 0.25, rel=1e-12)


# ------------------------------------------------------------------ FILL and sharing

def test_fill_then_equal_share():
    # B (middle) holds 3 uL free; A lacks 1 uL, C 0.5 uL: FILL both, share the 1.5 uL left in thirds
    va, vf, _ = one_step(row(3), [1.0, 2.0, 1.5], [0.0, 3.0, 0.0])
    np.testing.assert_allclose(va, [2.0, 2.0, 2.0], rtol=1e-12)
    np.testing.assert_allclose(vf, [0.5, 0.5, 0.5], rtol=1e-12)


def test_fill_short_of_water_is_proportional_and_not_shared():
    va, vf, _ = one_step(row(3), [1.0, 2.0, 1.5], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(va, [1.0 + 2 / 3, 2.0, 1.5 + 1 / 3], rtol=1e-12)
    np.testing.assert_allclose(vf, [0.0, 0.0, 0.0], atol=1e-24)


def test_two_donors_split_a_receivers_capacity():
    # A and C offer B its whole 0.5 uL: each fills half, then each shares its rest with B
    va, vf, _ = one_step(row(3), [2.0, 1.5, 2.0], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(va, [2.0, 2.0, 2.0], rtol=1e-12)
    np.testing.assert_allclose(vf, [0.375, 0.75, 0.375], rtol=1e-12)


def test_no_sharing_while_a_neighbour_still_has_capacity():
    # B fills A and C by halves; D fills C too, so C is full but A is not: B keeps its rest,
    # D (whose only neighbour C is full) shares its rest with C
    va, vf, _ = one_step(row(4), [1.0, 2.0, 1.0, 2.0], [0.0, 1.0, 0.0, 1.0])
    np.testing.assert_allclose(va, [1.5, 2.0, 2.0, 2.0], rtol=1e-12)
    np.testing.assert_allclose(vf, [0.0, 1 / 6, 1 / 6, 1 / 6], rtol=1e-12, atol=1e-24)


def test_a_step_shorter_than_one_over_u_shares_the_fraction_u_dt():
    """Both grains full (nothing to FILL): the donor shares u dt_w of its free water, split
    equally among itself and its one neighbour: 0.25 x 3 uL / 2 = 0.375 uL moves over."""
    va, vf, w = one_step(row(2), [2.0, 2.0], [3.0, 0.0], u_per_s=1.0, dt_w_s=0.25)
    assert w.interval_s == 0.25
    np.testing.assert_allclose(va, [2.0, 2.0], rtol=1e-12)
    np.testing.assert_allclose(vf, [3.0 - 0.375, 0.375], rtol=1e-12)


def test_wall_contact_grains_absorb_but_pass_nothing_on():
    floor = Plane((0.0, -0.999 * D / 2), (0.0, 1.0), name="floor")
    x = np.array([[0.0, 0.0], [0.0, 0.999 * D]])            # grain 0 on the floor, grain 1 above
    va, vf, _ = one_step(x, [2.0, 1.0], [2.0, 0.0], walls=[floor])
    np.testing.assert_allclose(va, [2.0, 1.0])
    np.testing.assert_allclose(vf, [2.0, 0.0])
    va, vf, _ = one_step(x, [1.0, 2.0], [0.0, 2.0], walls=[floor])   # but it receives
    np.testing.assert_allclose(va, [2.0, 2.0])
    np.testing.assert_allclose(vf, [0.5, 0.5])


def test_water_step_longer_than_one_over_u_refused():
    with pytest.raises(SSFInputError, match=r"dt_w = 2 s.*allowed: 0 < dt_w <= 1/u = 1 s"):
        WaterParams(u_per_s=1.0, dt_w_s=2.0)


# ------------------------------------------------------------------ order, conservation, spray

def _random_state(n, seed):
    rng = np.random.default_rng(seed)
    return 2.5 * rng.random(n) * UL, np.where(rng.random(n) < 0.4, 3.0 * rng.random(n), 0.0) * UL


def test_transfer_independent_of_particle_order():
    x = hex_patch(6, 5)
    va0, vf0 = _random_state(len(x), 3)
    out = []
    for perm in (np.arange(len(x)), np.random.default_rng(7).permutation(len(x))):
        w = WaterModule(WaterParams(V_abs0_m3=V0, k_abs_m3_s=2e-12))
        sim = frozen(x[perm], [w])
        w.set_state(va0[perm], vf0[perm])
        sim.run(4.0)
        va, vf = w.volumes()
        a, f = np.empty(len(x)), np.empty(len(x))
        a[perm], f[perm] = va, vf
        out.append((a, f))
    assert np.abs(out[0][1] - vf0).max() > 0.1 * UL                 # water did move
    np.testing.assert_allclose(out[1][0], out[0][0], rtol=1e-12, atol=1e-24)
    np.testing.assert_allclose(out[1][1], out[0][1], rtol=1e-12, atol=1e-24)


def test_spray_deposits_the_sprayed_volume_and_water_is_conserved():
    x = hex_patch(8, 5)
    floor = Plane((0.0, 0.0), (0.0, 1.0), name="floor")
    rate = 2e-8                                                       # m^3/s
    sp = SprayParams(rate_m3_s=rate, t_on_s=0.3, t_off_s=6.7, nozzle=(0.017, 0.08), upper_half=False,
                     wall_fraction=0.25)
    w = WaterModule(WaterParams(V_abs0_m3=V0, k_abs_m3_s=2e-12, spray=sp))
    sim = frozen(x, [w], walls=[floor], pad=0.1)
    sim.run(10.0)
    tot = w.totals()
    assert tot["sprayed_m3"] == pytest.approx(6.4 * rate, rel=1e-13)
    assert tot["deposited_m3"] == pytest.approx(6.4 * rate, rel=1e-13)
    assert tot["absorbed_m3"] + tot["free_m3"] == pytest.approx(6.4 * rate, rel=1e-13)
    assert tot["balance_rel_error"] < 1e-13 and tot["free_m3"] > 0   # transfer did run
    va, vf = w.volumes()
    assert (va + vf)[w.wall_grains()].sum() > 0                       # the wall share landed


def test_spray_weights_exposure_and_upper_half():
    x = hex_patch(8, 4)
    r = np.full(len(x), D / 2)
    top = np.arange(24, 32)
    w = surface_weights(x, r, (0.017, 0.1), 2880, upper_half=False)
    assert w.sum() == pytest.approx(1.0) and w[:8].sum() == 0.0       # the bottom row is shielded
    assert w[top].sum() > 0.8                                         # mostly the exposed top row
    tilt = x @ np.array([[math.cos(0.5), math.sin(0.5)], [-math.sin(0.5), math.cos(0.5)]]).T
    wu = surface_weights(tilt, r, (0.0, 0.1), 2880, upper_half=True)
    z_hit = tilt[wu > 0, 1]
    assert wu.sum() == pytest.approx(1.0) and z_hit.min() > np.median(tilt[top, 1]) - D
    sp = SprayParams(rate_m3_s=2e-9, t_on_s=1.0, t_off_s=2.0, wall_fraction=0.5, nozzle=(0.017, 0.1))
    dep = deposit(sp, x, r, [0, 1], 0.5, 1.5)
    assert dep.sum() == pytest.approx(1e-9, rel=1e-14) and dep[[0, 1]].sum() == pytest.approx(0.5e-9)
    assert deposit(sp, x, r, [], 0.5, 1.5).sum() == pytest.approx(1e-9, rel=1e-14)  # no wall: all on top
    with pytest.raises(SSFInputError, match="wall_fraction"):
        SprayParams(rate_m3_s=1.0, wall_fraction=1.5)


def test_replay_of_stored_positions_matches_the_coupled_run():
    from ssf_taichi.trajectory import TrajectoryRecorder, replay
    x = hex_patch(6, 4)
    floor = Plane((0.0, 0.0), (0.0, 1.0), name="floor")
    sp = SprayParams(rate_m3_s=1e-9, nozzle=(0.014, 0.08), upper_half=False)
    params = WaterParams(V_abs0_m3=V0, k_abs_m3_s=2e-12, spray=sp)
    w, rec = WaterModule(params), TrajectoryRecorder(1.0)
    sim = frozen(x, [w, rec], walls=[floor], pad=0.1)
    sim.run(5.0)
    traj = rec.trajectory()
    assert len(traj.times_s) == 6 and traj.times_s[-1] == pytest.approx(5.0)
    w2 = WaterModule(params)
    replay(sim.model, traj, [w2], duration_s=5.0)
    np.testing.assert_allclose(w2.volumes()[0], w.volumes()[0], rtol=1e-12, atol=1e-24)
    np.testing.assert_allclose(w2.volumes()[1], w.volumes()[1], rtol=1e-12, atol=1e-24)
    with pytest.raises(SSFInputError, match="loop=True"):
        replay(sim.model, traj, [WaterModule(params)], duration_s=9.0)


def test_water_stays_float64_under_float32_dem():
    from ssf_taichi import runtime
    runtime.init("cpu", "f32")
    try:
        x = hex_patch(6, 4)
        va0, vf0 = _random_state(len(x), 5)
        w = WaterModule(WaterParams(V_abs0_m3=V0, k_abs_m3_s=2e-12))
        sim = frozen(x, [w])
        w.set_state(va0, vf0)
        sim.run(3.0)
        va, vf = w.volumes()
        assert va.dtype == np.float64 and np.abs(vf - vf0).max() > 0.1 * UL
        # float32 arithmetic anywhere in the transfer would leave ~1e-7 relative errors
        assert abs((va + vf).sum() / (va0 + vf0).sum() - 1) < 1e-13
    finally:
        runtime.init("cpu", "f64")


def test_ray_casting_agrees_with_brute_force():
    from ssf_taichi.modules.spray import first_hits
    rng = np.random.default_rng(2)
    x = rng.uniform(-0.1, 0.1, (300, 2))
    x = x[np.hypot(x[:, 0], x[:, 1]) > 0.01]
    r = rng.uniform(0.5, 1.5, len(x)) * D / 2
    n = 720
    hit, pts = first_hits(x, r, (0.0, 0.0), n)
    ang = 2 * np.pi * np.arange(n) / n
    d = np.stack([np.cos(ang), np.sin(ang)], 1)
    b = d @ x.T
    h2 = (x ** 2).sum(1)[None, :] - b ** 2
    t = np.where((h2 < r ** 2) & (b > 0), b - np.sqrt(np.maximum(r ** 2 - h2, 0)), np.inf)
    ref = np.where(np.isfinite(t.min(1)), t.argmin(1), -1)
    np.testing.assert_array_equal(hit, ref)
    assert (hit >= 0).sum() > 300
    np.testing.assert_allclose(pts[hit >= 0], (d * t.min(1)[:, None])[hit >= 0], atol=1e-12)


def test_trajectory_frame_lookup_and_loop():
    from ssf_taichi.trajectory import Trajectory
    tr = Trajectory(np.arange(11) * 1.0 - 1e-6, np.zeros((11, 2, 2)), np.ones(2))   # 0..10 s
    assert [tr.frame_index(t) for t in (0.0, 0.4, 0.6, 10.0, 12.0)] == [0, 0, 1, 10, 10]
    assert tr.frame_index(10.0, loop=True) == 10                  # the end is not wrapped early
    assert tr.frame_index(10.7, loop=True, loop_start_s=4.0) == 5  # 4 + (10.7 - 4) % 6 = 4.7
    assert tr.frame_index(23.0, loop=True) == 3                    # period 10 s from the start
