"""Extreme cases and run-time guards (docs/model.md sections 1.6 and 1.8): each either runs stably
or is refused cleanly.

Behaviour documented here:
- Froude >= 1 (drum2d D 0.15 m at 120 rpm, Fr = 1.2): the grains centrifuge onto the mantle and
  turn with it; no guard trips. Without spins a grain's centre moves at the wall's surface speed,
  so its angular rate about the axis is omega R / r_centre (a few % above omega), not omega.
- k_n x 1000 (stiffness_scale): the automatic dt follows t_n (x 1/sqrt(1000)) and the run is stable
  with overlaps ~1e-6 d.
- A 10 m/s impact on a wall: the linear law lets the overlap reach 0.92 d. The overlap guard trips
  cleanly (SimulationError naming step, time and particle) when a check falls inside the 2.6 ms
  contact; the guard is sampled every `check_every` steps (200 = 4.2 ms > t_n), so an impact
  between two checks goes unnoticed, and then the grain simply rebounds (e ~ 0.24), no blow-up.
- Fill level 0.9 runs (D 0.1 m: 307 grains); a fill level the lattice cannot hold is refused with
  SSFInputError naming n_particles; fill > 1 is refused naming fill and its range [0.01, 1].
- An empty drum (0 grains) runs and writes summary.json and metrics.csv when its scene allows it
  (ALLOW_EMPTY = True; otherwise a run without grains is refused); a single grain runs.
- Overlapping initial grains: refused by ModelBuilder.finalize beyond 10 % of the contact
  distance (naming the particles); a smaller overlap is resolved (the pair springs apart).
- Guards: NaN/inf, overlap, kinetic-energy runaway, grid overflow and leaving the domain each
  raise SimulationError with step, time and particle; in a run, summary.json then says 'failed'
  with the error and metrics.csv keeps its rows. A dt above the limit is refused before anything
  is written; --unsafe runs it and records unsafe: true, dt_source 'user'.
Scenes start unsettled (settle_time 0) to keep each test to one JIT compile.
"""
import json
import math
import textwrap

import numpy as np
import pytest

from ssf_taichi.errors import SSFInputError, SimulationError
from ssf_taichi.material import WHEAT, time_step_limits
from ssf_taichi.model import ModelBuilder
from ssf_taichi.walls import Plane

pytestmark = pytest.mark.usefixtures("ti_cpu")

D_P = WHEAT.d_p


@pytest.fixture(autouse=True)
def _private_bed_cache(ssf_cache, monkeypatch):
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))


def drum(overrides, duration_s):
    """Build drum2d with `overrides` and run it `duration_s` with all guards on."""
    from ssf_taichi.engine import Simulation
    from ssf_taichi.scene import Context, load_scene, resolve_params
    scene = load_scene("drum2d")
    setup = scene.build(resolve_params(scene, {"settle_time": 0.0, **overrides}), Context(log=lambda s: None))
    sim = Simulation(setup.model)
    sim.advance(int(round(duration_s / sim.dt)))
    return setup, sim


PROBE_SCENE = textwrap.dedent('''
    """Test scene: an empty turning drum, or one grain flying out of an open box."""
    from ssf_taichi.io.render import View
    from ssf_taichi.material import WHEAT
    from ssf_taichi.model import ModelBuilder
    from ssf_taichi.scene import Param, Setup
    from ssf_taichi.walls import DrumMantle, Rotation

    NAME = "probe"
    ALLOW_EMPTY = True   # the empty drum is a case of its own
    PARAMS = [Param("case", "empty", "-", "empty drum or a grain leaving the box",
                    choices=("empty", "flyaway"))]
    DEFAULT_RUN = {"duration_s": 0.02}

    def build(p, ctx):
        R = 0.05
        b = ModelBuilder(2, WHEAT)
        if p["case"] == "empty":
            b.add_wall(DrumMantle(R, Rotation((0.0, 0.0), omega=0.5)))
        else:
            b.gravity = (0.0, 0.0)
            b.add_grains([[0.0, 0.0]], v=[[1.0, 0.0]])
        model = b.finalize((-R, -R), (R, R))
        return Setup(model=model, view=View(2, model.lo, model.hi, width_px=64),
                     omega=0.5 if p["case"] == "empty" else None)
''')


@pytest.fixture
def probe_scene(tmp_path):
    path = tmp_path / "probe_scene.py"
    path.write_text(PROBE_SCENE)
    return str(path)


def run(scene, overrides, out, **kw):
    from ssf_taichi.run import run_scene
    return run_scene(scene, overrides, frames=0, movie="none", progress=False, out_dir=out,
                     log=lambda s: None, **kw)


# ------------------------------------------------------------------ extreme operating points

def test_froude_above_one_centrifuges_without_guard():
    setup, sim = drum({"diameter": 0.15, "n_particles": 30, "rpm": 120.0}, 1.0)
    assert setup.results["froude"] >= 1.0
    st = sim.state()
    x, v = st["x"], st["v"]
    R = 0.075
    rc = np.linalg.norm(x, axis=1)
    assert rc.min() > R - 2.5 * D_P                      # pinned to the mantle (one or two layers)
    omega = setup.omega
    w = (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0]) / rc ** 2
    assert np.all(w > 0.98 * omega) and np.all(w < 1.02 * omega * R / rc)  # turning with the drum


def test_stiffness_x1000_uses_automatic_dt_and_stays_stable():
    setup, sim = drum({"diameter": 0.15, "n_particles": 12, "rpm": 5.0, "stiffness_scale": 1000.0}, 0.01)
    mat = setup.model.material
    assert mat.k_n == pytest.approx(125.0e3) and mat.eta_n == pytest.approx(0.079 * math.sqrt(1000))
    assert sim.dt == pytest.approx(time_step_limits(WHEAT)["dt_default"] / math.sqrt(1000), rel=1e-9)
    assert time_step_limits(mat)["e_pair"] == pytest.approx(time_step_limits(WHEAT)["e_pair"], rel=1e-12)
    d = sim.diagnostics()
    assert d["max_overlap_rel"] < 1e-3 and math.isfinite(d["kinetic_energy_J"])


def _impact_sim(check_every, overlap_limit=0.25):
    from ssf_taichi.engine import Simulation
    dt = time_step_limits(WHEAT)["dt_default"]
    z0 = WHEAT.radius + 10.0 * 150 * dt              # first touch after ~150 steps; contact ~126 steps
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains([[0.0, z0]], v=[[0.0, -10.0]])
    b.add_wall(Plane((0.0, 0.0), (0.0, 1.0), name="floor"))
    return Simulation(b.finalize((-3 * D_P, -3 * D_P), (3 * D_P, z0 + 3 * D_P)), check_every=check_every,
                      overlap_limit=overlap_limit)


def test_10_m_s_impact_trips_the_overlap_guard_cleanly():
    sim = _impact_sim(200)
    with pytest.raises(SimulationError, match=r"overlap 0\.9\d+ .* exceeds overlap_limit") as ei:
        sim.advance(400)
    e = ei.value
    assert e.step == 200 and e.particle == 0 and e.time_s == pytest.approx(200 * sim.dt)


def test_10_m_s_impact_between_checks_is_caught_at_the_next_check():
    """The overlap is tracked every step, so a contact that ends between two checks still trips
    the guard at the next one (here the end of advance)."""
    sim = _impact_sim(100000)                         # no check during the contact
    with pytest.raises(SimulationError, match=r"overlap 0\.9\d+ .* exceeds overlap_limit") as ei:
        sim.advance(400)
    assert ei.value.step == 400 and ei.value.particle == 0


def test_10_m_s_impact_rebounds_without_blow_up_when_tolerated():
    sim = _impact_sim(100000, overlap_limit=1.5)      # the user accepts deep overlaps
    sim.advance(400)
    v = sim.state()["v"][0]
    assert v[1] > 0 and v[1] / 10.0 == pytest.approx(time_step_limits(WHEAT)["e_wall"], rel=0.05)


def test_fill_0_9_runs_and_impossible_fills_are_refused():
    setup, sim = drum({"diameter": 0.1, "fill": 0.9, "rpm": 5.0}, 0.02)
    assert sim.n == 307 and sim.diagnostics()["max_overlap_rel"] < 0.25
    from ssf_taichi.scene import Context, load_scene, resolve_params
    scene = load_scene("drum2d")
    with pytest.raises(SSFInputError, match=r"fill = 1\.2 .* allowed: a number in \[0\.01, 1\]"):
        resolve_params(scene, {"fill": "1.2"})
    with pytest.raises(SSFInputError, match=r"n_particles = \d+ does not fit"):
        scene.build(resolve_params(scene, {"diameter": 0.08, "fill": 0.9, "settle_time": 0.0}),
                    Context(log=lambda s: None))


def test_single_particle_runs():
    setup, sim = drum({"diameter": 0.15, "n_particles": 1, "rpm": 5.0}, 0.3)
    x = sim.state()["x"][0]
    assert np.linalg.norm(x) < 0.075 and x[1] < -0.06       # resting near the bottom of the mantle


def test_empty_drum_runs_and_writes_outputs(probe_scene, tmp_path):
    out = tmp_path / "empty"
    s = run(probe_scene, {"case": "empty"}, out, duration_s=0.02)
    assert s["status"] == "completed" and s["particles"] == 0 and s["steps"] > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["dt_source"] == "default" and summary["unsafe"] is False
    assert summary["dt_s"] == pytest.approx(time_step_limits(WHEAT)["dt_default"])
    assert {"dt_limit", "dt_default", "t_n_pair"} <= set(summary["dt_limits_s"])
    assert (out / "metrics.csv").read_text().count("\n") >= 2


def test_overlapping_grains_refused_or_resolved():
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains([[0.0, 0.0], [0.8 * D_P, 0.0]])     # 20 % of the contact distance
    with pytest.raises(SSFInputError, match=r"particles 0 and 1.*allowed: overlap <= 10%"):
        b.finalize((-3 * D_P, -3 * D_P), (3 * D_P, 3 * D_P))
    b = ModelBuilder(2, WHEAT)
    b.add_grains([[0.0, 0.0], [0.95 * D_P, 0.0]])    # 5 %: accepted, and the spring resolves it
    sim = Simulation(b.finalize((-6 * D_P, -3 * D_P), (6 * D_P, 3 * D_P)))
    sim.advance(400)                                  # 8 ms: ~4 contact times, 0.3 mm of free fall
    x = sim.state()["x"]
    assert x[1, 0] - x[0, 0] > D_P                    # apart
    assert sim.diagnostics()["max_overlap_rel"] == 0.0


def test_zero_gravity_overlap_resolution_is_not_a_runaway():
    """Without gravity or motion, releasing an accepted 5% initial overlap is no blow-up (the
    runaway limit has a floor of 1 m/s per grain)."""
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains([[0.0, 0.0], [0.95 * D_P, 0.0]])
    sim = Simulation(b.finalize((-6 * D_P, -3 * D_P), (6 * D_P, 3 * D_P)))
    sim.advance(400)
    v = sim.state()["v"]
    assert v[0, 0] < 0 < v[1, 0]  # pushed apart


# ------------------------------------------------------------------ guards

def test_each_runtime_guard_names_step_time_and_particle():
    """One small simulation, its state corrupted one way at a time; `check()` is what `advance`
    runs every check_every steps and at the end of each call."""
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(2, WHEAT)
    b.add_grains([[-4 * D_P, 0.0], [0.0, 0.0], [4 * D_P, 0.0]])
    model = b.finalize((-6 * D_P, -6 * D_P), (6 * D_P, 6 * D_P), cell_size=3 * D_P, cell_capacity=2)
    sim = Simulation(model)
    sim.advance(10)
    x0 = sim.x.to_numpy()

    def expect(pattern, particle=True):
        with pytest.raises(SimulationError, match=pattern) as ei:
            sim.check()
        assert ei.value.step == 10 and ei.value.time_s == pytest.approx(10 * sim.dt)
        assert "step 10" in str(ei.value)
        if particle:
            assert ei.value.particle is not None and f"particle {ei.value.particle}" in str(ei.value)
        return ei.value

    zero = np.zeros((3, 2))
    v = zero.copy()
    v[1, 0] = np.nan
    sim.set_velocities(v)
    assert expect("NaN/inf").particle == 1
    sim.set_velocities(zero)
    x = x0.copy()
    x[2] = x[1] + [0.4 * D_P, 0.0]                   # 60 % overlap (limit 0.5)
    sim.set_positions(x)
    assert expect("overlap 0.6").particle in (1, 2)
    sim.set_positions(x0)
    sim.set_velocities(np.full((3, 2), 50.0))
    expect("kinetic energy .* runaway limit", particle=False)
    sim.set_velocities(zero)
    h, lo = model.cell_size, np.asarray(model.lo)
    cell = lo + h * np.floor((x0[1] - lo) / h)        # three grains in one cell, none touching
    x = x0.copy()
    x[:, 0] = cell[0] + h * np.array([0.1, 0.5, 0.9])
    x[:, 1] = cell[1] + 0.5 * h
    sim.set_positions(x)
    expect("grid cell .* above its capacity 2", particle=False)
    # (the grid flags stay set once raised: a fresh simulation for the last guard)
    sim = Simulation(model)
    sim.advance(10)
    x = x0.copy()
    x[0] = [1.0, 0.0]
    sim.set_positions(x)
    assert expect("left the domain").particle == 0


def test_failed_run_flushes_outputs_and_records_unsafe(probe_scene, tmp_path):
    limit = time_step_limits(WHEAT)["dt_limit"]
    out = tmp_path / "refused"
    with pytest.raises(SSFInputError, match=r"above the stability limit .* --unsafe"):
        run(probe_scene, {"case": "flyaway"}, out, duration_s=0.2, dt=1.5 * limit)
    assert not out.exists()                           # refused before anything was written
    out = tmp_path / "fly"
    with pytest.raises(SimulationError, match=r"left the domain .* \(at step \d+, t = .* s, particle 0\)"):
        run(probe_scene, {"case": "flyaway"}, out, duration_s=0.2, dt=1.5 * limit, unsafe=True,
            metrics_every_s=0.005)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "left the domain" in s["error"] and "step" in s["error"]
    assert s["unsafe"] is True and s["dt_source"] == "user" and s["dt_s"] == pytest.approx(1.5 * limit)
    rows = (out / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) >= 5                             # header + the samples before the failure


def test_drum_scene_accepts_unsafe_dt(tmp_path):
    """--unsafe reaches the fill-and-settle step too."""
    limit = time_step_limits(WHEAT)["dt_limit"]
    s = run("drum2d", {"diameter": 0.15, "n_particles": 10, "settle_time": 0.01}, tmp_path / "u",
            duration_s=0.005, dt=1.2 * limit, unsafe=True)
    assert s["unsafe"] is True
