"""Conical helical-blade mixer (ssf_taichi/mixer.py, scenes/helix_mixer.py, docs/model.md section
9): the blade on the Eq. 4.3-4.5 curve and its prescribed rotation, the cone wall's Eq. 4.6
overlap force, normal-only blade contacts, the PEPT analysis on synthetic trajectories, the
scene and its refusals."""
import math

import numpy as np
import pytest

from ssf_taichi import mixer
from ssf_taichi.analysis import pept
from ssf_taichi.errors import SSFInputError
from ssf_taichi.material import PEA, WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.motions import Rotation

D = WHEAT.d_p


def _beta_of_z(z):
    b = np.linspace(0.0, mixer.BETA_MAX, 200001)
    return np.interp(z, mixer.blade_height(b), b)


@pytest.mark.parametrize("width", [0.010, 0.020])
def test_blade_points_lie_on_the_eq_4_3_to_4_5_curve(width):
    p = mixer.blade_points(width, D)
    z = p[:, 2]
    beta = _beta_of_z(z)
    # Eq. 4.3 at the ends: z(0) = -100.35 mm, z(3.5 pi) = 43.5 mm
    assert z.min() == pytest.approx(-0.10035, abs=1e-9)
    assert z.max() == pytest.approx(1e-3 * (-100.35 + 9.098 * 3.5 * math.pi - 0.605 * (3.5 * math.pi) ** 2
                                            + 0.088 * (3.5 * math.pi) ** 3), abs=1e-9)
    # Eq. 4.4: the angle of every point is beta, its radius within the width below r(beta)
    ang = np.arctan2(p[:, 1], p[:, 0])
    dang = np.angle(np.exp(1j * (ang - beta)))
    assert np.abs(dang).max() < 1e-6
    rho = np.hypot(p[:, 0], p[:, 1])
    r = (mixer.R_MAX - mixer.R_MIN) / mixer.HEIGHT * (z + mixer.HEIGHT / 2) + mixer.R_MIN
    assert np.all(rho <= r - 0.5 * D + 1e-9) and np.all(rho >= r - width + 0.5 * D - 1e-9)
    # overlapping: neighbours along the outer edge at most `spacing` apart
    outer = p[np.abs(rho - (r - 0.5 * D)) < 1e-9]
    gaps = np.linalg.norm(np.diff(outer, axis=0), axis=1)
    assert gaps.max() <= mixer.SPACING * (1 + 1e-6)


def test_blade_moves_as_the_prescribed_rotation(ti_cpu):
    """Eq. 4.5: x = rho cos(omega t - beta), y = -rho sin(omega t - beta), z fixed."""
    from ssf_taichi.engine import Simulation
    omega = 5 * 2 * math.pi / 60
    geom = mixer.blade_points(0.01, D)[::40]
    b = mixer._builder(WHEAT, omega, geom, mixer.SPACING, D)
    lo, hi = mixer.box()
    sim = Simulation(b.finalize(lo, hi, cell_capacity=mixer.cell_capacity(mixer.SPACING, D)))
    sim.advance(3000)
    t = sim.t
    g = sim.state()["geom_x"]
    rho = np.hypot(geom[:, 0], geom[:, 1])
    beta = np.arctan2(geom[:, 1], geom[:, 0])
    np.testing.assert_allclose(g[:, 0], rho * np.cos(omega * t - beta), atol=1e-14)
    np.testing.assert_allclose(g[:, 1], -rho * np.sin(omega * t - beta), atol=1e-14)
    np.testing.assert_array_equal(g[:, 2], geom[:, 2])
    # the blade's velocity is the prescribed displacement over the step (clockwise about +z)
    v = sim.s.v.to_numpy()[sim.n:]
    assert np.all(v[:, 0] * g[:, 1] - v[:, 1] * g[:, 0] > 0)   # -omega about z


def test_grain_on_the_cone_wall_feels_the_eq_4_6_overlap(ti_cpu):
    from ssf_taichi.engine import Simulation
    cone = mixer.walls()[0]
    a = mixer.WALL_ANGLE
    z, delta = -0.02, 3e-4
    R = float(cone.radius_at(z))
    rho = R - (0.5 * D - delta) / math.cos(a)          # Eq. 4.6: delta = sigma/2 - (R - rho) cos(a)
    b = ModelBuilder(3, WHEAT, gravity=0.0)
    b.add_wall(cone)
    phi = 0.7
    b.add_grains([[rho * math.cos(phi), rho * math.sin(phi), z]])
    lo, hi = mixer.box()
    sim = Simulation(b.finalize(lo, hi))
    f = sim.compute_forces()["f"][0]
    n = np.array([-math.cos(a) * math.cos(phi), -math.cos(a) * math.sin(phi), math.sin(a)])
    np.testing.assert_allclose(f, WHEAT.k_n * delta * n, rtol=1e-10, atol=1e-15)
    assert cone.gap_np(np.array([[rho * math.cos(phi), rho * math.sin(phi), z]]))[0] == pytest.approx(0.5 * D - delta)
    assert math.degrees(a) == pytest.approx(21.8, abs=0.01)


def test_grain_on_the_blade_gets_no_tangential_force(ti_cpu):
    """A grain sliding over a blade particle: the force is along the line of centres only (no
    friction), and it is the normal spring-dashpot."""
    from ssf_taichi.engine import Simulation
    geom = np.array([[0.05, 0.0, 0.0]])
    b = mixer._builder(WHEAT, 0.0, geom, mixer.SPACING, D)
    b.gravity = (0.0, 0.0, 0.0)
    delta = 2e-4
    b.add_grains([[0.05, 0.0, D - delta]], v=[[0.03, -0.02, 0.0]])
    lo, hi = mixer.box()
    sim = Simulation(b.finalize(lo, hi, cell_capacity=64), geometry_capacity=8)
    f = sim.compute_forces()["f"][0]
    np.testing.assert_allclose(f[:2], 0.0, atol=1e-15)
    assert f[2] == pytest.approx(WHEAT.k_n * delta, rel=1e-9)
    # the same grain against a grain-like body with friction would feel a tangential force
    b2 = ModelBuilder(3, WHEAT, gravity=0.0)
    b2.add_geometry(geom, motion=b2.add_motion(Rotation((0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 1.0))))
    b2.add_grains([[0.05, 0.0, D - delta]], v=[[0.03, -0.02, 0.0]])
    f2 = Simulation(b2.finalize(lo, hi)).compute_forces()["f"][0]
    assert np.abs(f2[:2]).max() > 1e-4


# ------------------------------------------------------------------ PEPT analysis

def test_pept_analysis_returns_known_speeds_frequencies_and_maps():
    rng = np.random.default_rng(0)
    F, N = 400, 50
    t = np.arange(F) * 0.1
    f0 = 1 / 12.0                                   # the blade period at 5 rpm
    phase = rng.uniform(0, 2 * np.pi, N)
    rho0 = rng.uniform(0.02, 0.08, N)
    th = rng.uniform(0, 2 * np.pi, N)
    z = 0.01 * np.sin(2 * np.pi * f0 * t[:, None] + phase) - 0.03
    x = np.stack([np.broadcast_to(rho0 * np.cos(th), (F, N)), np.broadcast_to(rho0 * np.sin(th), (F, N)), z], -1)
    # velocities: radial 3 mm/s outward, vertical 4 mm/s up: speed 5 mm/s
    er = np.stack([np.cos(th), np.sin(th)], -1)
    v = np.zeros((F, N, 3))
    v[..., 0], v[..., 1], v[..., 2] = 3e-3 * er[:, 0], 3e-3 * er[:, 1], 4e-3
    edges, pct = pept.speed_histogram(v)
    assert pct.sum() == pytest.approx(100.0)
    assert pct[5] == pytest.approx(100.0)          # every sample in the 5-6 mm/s bin
    for k in range(5):
        assert pept.dominant_frequency(t, x[:, k, 2]) == pytest.approx(f0, rel=0.01)
    m = pept.radial_velocity_map(x, v)
    ok = m["count"] > 0
    np.testing.assert_allclose(m["v_rho"][ok], 3e-3)
    np.testing.assert_allclose(m["v_z"][ok], 4e-3)
    assert m["count"].sum() == F * N
    occ = pept.occupancy(x, 7e-3, (-0.09, -0.09, -0.05), (0.09, 0.09, 0.0))
    assert occ["fraction"].sum() == pytest.approx(1.0)
    res = pept.summary(t, x, v, 5 * 2 * np.pi / 60, [0, 1, 2], 0.005)
    assert res["mean_speed_mm_s"] == pytest.approx(5.0)
    assert res["tracer_z_period_s"] == pytest.approx(12.0, rel=0.01)
    assert res["blade_period_s"] == pytest.approx(12.0)
    assert res["tracer_z_fast_period_s"] == pytest.approx(12.0, rel=0.01)


def test_tracer_oscillation_at_the_blade_period_under_a_slow_circulation():
    """Over a long run a tracer's z follows a slow circulation (here 150 s, 4x the amplitude)
    with the blade-period oscillation (12 s) on top: the whole spectrum's peak is the
    circulation, the peak among periods under FAST_PERIODS blade periods is the blade's."""
    t = np.arange(0.0, 300.0, 0.25)
    z = 0.04 * np.sin(2 * np.pi * t / 150.0) + 0.01 * np.sin(2 * np.pi * t / 12.0 + 0.3)
    x = np.zeros((len(t), 2, 3))
    x[:, 0, 2] = z
    x[:, 1, 2] = z[::-1]
    v = np.full((len(t), 2, 3), 1e-3)
    res = pept.summary(t, x, v, 5 * 2 * np.pi / 60, [0, 1], 0.005)
    assert res["tracer_z_period_s"] == pytest.approx(150.0, rel=0.05)
    assert res["tracer_z_fast_period_s"] == pytest.approx(12.0, rel=0.01)
    assert np.isnan(pept.dominant_frequency(t, z, f_min=10.0))      # nothing above the Nyquist-side cut


def test_pept_window_of_rotations_reads_only_its_frames(tmp_path):
    """`pept --rotations FROM TO`: the report of a window of blade rotations uses only the
    frames inside it (grains at 2 mm/s during the first rotation, 6 mm/s after it; stored as
    HDF5, read block by block), and a window without frames is refused naming --rotations."""
    import json
    from ssf_taichi.cli import main
    from ssf_taichi.io.pept_plots import pept_report
    from ssf_taichi.trajectory import Trajectory
    omega = 5 * 2 * np.pi / 60                       # blade period 12 s
    t = np.arange(0.0, 36.0, 0.25)
    F, N = len(t), 20
    rng = np.random.default_rng(1)
    x = np.broadcast_to(rng.uniform(-0.03, 0.03, (1, N, 3)), (F, N, 3)).copy()
    v = np.zeros((F, N, 3))
    v[..., 2] = np.where(t < 12.0 - 1e-9, 2e-3, 6e-3)[:, None]
    tr = Trajectory(times_s=t, x=x, radius=np.full(N, 2e-3), v=v,
                    meta=dict(omega_rad_s=omega, tracers=[0], top_thickness_m=0.005))
    tr.save(tmp_path / "trajectory.h5")
    h5 = Trajectory.load(tmp_path / "trajectory.h5")
    assert h5.frame_range((12.0, 24.0)) == (48, 97)  # both ends count
    whole = pept_report(h5, tmp_path / "whole")
    first = pept_report(h5, tmp_path / "first", rotations=(0.0, 0.99))
    later = pept_report(h5, tmp_path / "later", rotations=(1.0, 3.0))
    assert first["mean_speed_mm_s"] == pytest.approx(2.0) and later["mean_speed_mm_s"] == pytest.approx(6.0)
    assert whole["mean_speed_mm_s"] == pytest.approx((48 * 2.0 + 96 * 6.0) / 144)
    assert later["frames"] == 96 and later["rotations_window"] == [1.0, 3.0]
    assert main(["pept", str(tmp_path), "--rotations", "1", "3"]) == 0
    saved = json.loads((tmp_path / "pept_rotations_1-3" / "pept.json").read_text())
    assert saved["mean_speed_mm_s"] == pytest.approx(6.0)
    # displacement speeds: x does not move, so 0 however fast the stored velocities
    assert later["mean_displacement_speed_mm_s"] == 0.0 and first["mean_displacement_speed_mm_s"] == 0.0
    with pytest.raises(SSFInputError, match=r"--rotations 5 6 holds 0 stored frames.*0-2.98 rotations"):
        pept_report(h5, tmp_path / "none", rotations=(5.0, 6.0))
    assert main(["pept", str(tmp_path), "--rotations", "2", "1"]) == 2


def test_displacement_speed_ignores_rattle_and_spans_blocks(tmp_path):
    """PEPT's speed read-out: grains drifting at 3 mm/s on average (2.5-3.5 mm/s) whose stored
    velocities also rattle (+-40 mm/s, alternating): the mean displacement speed over every pair
    of consecutive frames is the drift (distance / time, with the pairs across the boundaries of
    a file read in blocks of 7 frames), the instantaneous mean speed is not."""
    from ssf_taichi.trajectory import Trajectory
    t = np.arange(0.0, 20.0, 0.25)
    F, N = len(t), 30
    x0 = np.random.default_rng(3).uniform(-0.03, 0.03, (N, 3))
    path = 3e-3 * t + 0.5e-3 * np.sin(t)                         # monotonic
    x = x0[None] + path[:, None, None] * np.array([0.0, 0.6, 0.8])
    v = np.zeros((F, N, 3))
    v[..., 0] = np.where(np.arange(F) % 2, 40e-3, -40e-3)[:, None]
    v[..., 1], v[..., 2] = 1.8e-3, 2.4e-3
    Trajectory(times_s=t, x=x, radius=np.full(N, 2e-3), v=v,
               meta=dict(omega_rad_s=0.5, tracers=[0], top_thickness_m=0.005)).save(tmp_path / "t.h5")
    tr = Trajectory.load(tmp_path / "t.h5")
    an = pept.analyse_blocks(tr, 0.5, [0], 0.005, max_bytes=8 * N * 3 * 2 * 7)   # blocks of 7 frames
    summ = an["summary"]
    assert summ["mean_displacement_speed_mm_s"] == pytest.approx(1e3 * (path[-1] - path[0]) / (t[-1] - t[0]), rel=1e-9)
    assert summ["mean_speed_mm_s"] > 40.0
    w = pept.analyse_blocks(tr, 0.5, [0], 0.005, t_range=(5.0, 10.0))["summary"]
    k0, k1 = tr.frame_range((5.0, 10.0))
    assert w["mean_displacement_speed_mm_s"] == pytest.approx(1e3 * (path[k1 - 1] - path[k0]) / (t[k1 - 1] - t[k0]), rel=1e-9)
    tr.close()


def test_top_region_selects_grains_below_the_local_surface():
    x = np.array([[[0.001, 0.0, 0.10], [0.002, 0.0, 0.085], [0.003, 0.0, 0.05],
                   [0.030, 0.0, 0.02], [0.031, 0.0, -0.001]]])
    top = pept.top_region(x, 0.02)
    assert top[0].tolist() == [True, True, False, True, False]


# ------------------------------------------------------------------ scene and bad input

def test_helix_mixer_scene_runs_and_reports_pept(tmp_path, monkeypatch):
    import json
    from ssf_taichi.run import run_scene
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    summ = run_scene("helix_mixer", {"n_particles": 200, "settle_time": 0.2, "store_every": 0.02, "tracers": 2},
                     duration_s=0.1, out_dir=tmp_path / "run", frames=2, movie="none", progress=False,
                     log=lambda s: None)
    r = summ["results"]["pept"]
    assert r["blade_period_s"] == pytest.approx(12.0)
    assert r["frames"] == 6 and r["samples"] == 6 * 200
    assert r["mean_speed_mm_s"] > 0
    ps = summ["parameters_si"]
    assert ps["substrate"] == "wheat" and ps["omega_rad_s"] == pytest.approx(5 * 2 * math.pi / 60)
    assert ps["blade_width_m"] == 0.010 and summ["geometry_particles"] == ps["blade_particles"] + ps["axis_particles"] + ps["arm_particles"]
    for f in ("pept_speed_histogram.png", "pept_radial_velocity.png", "pept_tracer_traces.png", "entropy.png"):
        assert (tmp_path / "run" / "plots" / f).is_file(), f
    data = json.loads((tmp_path / "run" / "pept.json").read_text())
    assert len(data["speed_histogram_pct"]) == 50
    from ssf_taichi.io.pept_plots import pept_report
    from ssf_taichi.trajectory import Trajectory
    again = pept_report(Trajectory.load(tmp_path / "run" / "trajectory.h5"), tmp_path / "again")
    assert again["mean_speed_mm_s"] == pytest.approx(r["mean_speed_mm_s"], rel=1e-6)
    from ssf_taichi.cli import main
    assert main(["pept", str(tmp_path / "run"), "--out", str(tmp_path / "cli"), "--tracers", "0"]) == 0
    assert json.loads((tmp_path / "cli" / "pept.json").read_text())["mean_speed_mm_s"] == pytest.approx(r["mean_speed_mm_s"], rel=1e-6)
    assert main(["pept", str(tmp_path / "nothing")]) == 2


def test_blade_particles_have_their_own_diameter_not_the_grains(tmp_path, monkeypatch):
    """Blade, axis and arm particles are blade_particle_d across whatever the substrate
    (regression: they took the grain radius, so peas met a blade 9.4 mm thick that their fill,
    which keeps clear of 4.9 mm particles, overlapped, and case 5 could not start)."""
    from ssf_taichi.run import run_scene
    d_b = 3.0e-3
    geom = mixer.blade_points(0.01, d_b)[::40]
    for mat in (WHEAT, PEA):
        model = mixer._builder(mat, 0.0, geom, mixer.SPACING, d_b).finalize(*mixer.box(d_b))
        np.testing.assert_array_equal(model.geom_radius, 0.5 * d_b)
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    summ = run_scene("helix_mixer", {"case": 5, "n_particles": 300, "settle_time": 0.2, "store_every": 0.0},
                     duration_s=0.02, out_dir=tmp_path / "pea", frames=0, movie="none", progress=False,
                     log=lambda s: None)
    assert summ["status"] == "completed" and summ["parameters_si"]["substrate"] == "pea"


def test_thesis_pea_fill_fits_beside_the_large_blade(tmp_path, monkeypatch):
    """Case 6 (1864 peas, 20 mm blade): the loosest fill lattice holds only 1858 sites clear of
    the blade, so the fill takes the next one (mixer.FILL_SPACINGS) instead of refusing the
    thesis' own fill; a fill that fits no lattice is still refused naming n_particles."""
    from ssf_taichi import fill
    from ssf_taichi.material import PEA
    geo = mixer.geometry(0.020, D, mixer.SPACING)
    ex = (geo["all"], np.full(len(geo["all"]), 0.5 * D))
    with pytest.raises(SSFInputError, match="room for 1858"):
        fill.cubic_in_cone(mixer.R_MIN, mixer.R_MAX, mixer.HEIGHT, 1864, PEA.d_p, spacing=mixer.FILL_SPACINGS[0], exclude=ex)
    from ssf_taichi.run import run_scene
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    summ = run_scene("helix_mixer", {"case": 6, "settle_time": 0.02, "store_every": 0.0},
                     duration_s=0.002, out_dir=tmp_path / "pea6", frames=0, movie="none", progress=False,
                     log=lambda s: None)
    assert summ["status"] == "completed" and summ["particles"] == 1864
    with pytest.raises(SSFInputError, match="n_particles"):
        mixer.mixer_model(PEA, 3000, 0.0, 0.020, settle_time_s=0.0)


def test_cases_select_table_4_ii():
    from ssf_taichi.scene import load_scene
    sc = load_scene("helix_mixer")
    assert sc.CASES[5] == ("pea", 5.0, 0.010) and sc.CASES[4] == ("wheat", 1.0, 0.020)
    assert mixer.check_sheet(D, mixer.SPACING, PEA.d_p) is None


@pytest.mark.parametrize("over, match", [
    ({"n_particles": 60000}, "n_particles"),
    ({"blade_width": 3.0}, "blade_width"),
    ({"case": 5, "blade_particle_d": 1.0, "blade_spacing": 8.0}, "blade_spacing")])
def test_bad_mixer_input_is_refused(tmp_path, monkeypatch, over, match):
    from ssf_taichi.run import run_scene
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    with pytest.raises(SSFInputError, match=match):
        run_scene("helix_mixer", over, duration_s=0.01, out_dir=tmp_path / "run", frames=0, movie="none",
                  progress=False, log=lambda s: None)
    assert not (tmp_path / "run").exists()
