"""Every scene runs a few frames headless, writes every file of the output contract and gives
physically sound output.

Each scene file carries a SMOKE_TEST dict (small overrides and a duration); a scene without
one fails here, so new scenes cannot skip the smoke test. Physical checks on the state at the
start and at the end of each run (captured from the run's own analysis object):
  - (bonds: the energy stored in stretched live bonds counts as contact energy; a breaking bond
    only loses energy)
  - the grain count of summary.json equals the model's and the state's at start and end; the
    total mass on the device equals the model's; colour tags are unchanged;
  - every grain ends inside its container: centre at least half a radius inside every wall;
  - energy: the scenes start from a settled bed, so the kinetic energy can come only from the
    contact energy stored in the start state, E_el = sum k delta^2 / 2, from the potential energy
    the bed releases, and from the turning drum. Bounds (Delta PE counted exactly from the
    states): KE_end + PE_end + E_el,end <= KE_0 + PE_0 + E_el,0 + M (omega R)^2 (the contact
    laws dissipate; the drive term is twice the solid-body kinetic energy at the speed of the
    mantle or of the outermost geometry particle (baffle tip, blade edge), the most a short
    start-up can give the bed), and the kinetic energy in every metrics row
    is below KE_0 + E_el,0 + M (omega R)^2 (a settled bed does not fall).
"""
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ssf_taichi.scene import available_scenes, load_scene

SCENES = sorted(available_scenes())
REQUIRED_SUMMARY = ["scene", "parameters", "arch", "precision", "particles", "steps", "dt_s",
                    "wall_time_s", "particle_steps_per_s", "seed", "versions", "results"]
REQUIRED_METRICS = ["time_s", "rotations", "entropy", "kinetic_energy_J", "max_overlap_rel"]


@pytest.fixture
def captured(monkeypatch):
    """Grain state at the start and at the end of the next run_scene, from its RunAnalysis."""
    from ssf_taichi import analysis_run
    cap = {}
    init, finish = analysis_run.RunAnalysis.__init__, analysis_run.RunAnalysis.finish

    def grab_start(self, setup, sim, writer):
        init(self, setup, sim, writer)
        cap.update(setup=setup, model=setup.model, start=sim.state(), t0=sim.t)
        cap["bonds0"] = {m.name: m.bonds() for m in setup.model.modules if m.name == "bonds"}

    def grab_end(self):
        sim = self.sim
        cap.update(end=sim.state(), t=sim.t, mass=1.0 / sim.inv_mass.to_numpy()[:sim.n])
        return finish(self)

    monkeypatch.setattr(analysis_run.RunAnalysis, "__init__", grab_start)
    monkeypatch.setattr(analysis_run.RunAnalysis, "finish", grab_end)
    return cap


def _contact_energy(st, model, t):
    """Elastic energy (J) stored in the overlaps of state `st`: grain pairs, grain-geometry
    pairs and walls, sum k_n delta^2 / 2."""
    x, r = st["x"], st["radius"]
    n = len(x)
    allx, allr = x, r
    if "geom_x" in st:
        allx, allr = np.concatenate([x, st["geom_x"]]), np.concatenate([r, st["geom_radius"]])
    pairs = cKDTree(allx).query_pairs(2 * allr.max(), output_type="ndarray")
    pairs = pairs[pairs[:, 0] < n]       # geometry-geometry overlaps are not contacts
    delta = allr[pairs[:, 0]] + allr[pairs[:, 1]] - np.linalg.norm(allx[pairs[:, 0]] - allx[pairs[:, 1]], axis=1)
    e = np.sum(np.maximum(delta, 0.0) ** 2)
    for wall in model.walls:
        e += np.sum(np.maximum(r - wall.gap_np(x, t), 0.0) ** 2)
    return 0.5 * model.material.k_n * e


def _bond_energy(st, bonds, model):
    """Energy (J) stored in the stretched live bonds (docs/model.md section 7.1): F_t gap^2 / (2
    gap_m) per bond at 0 < gap <= gap_m. A breaking bond loses its energy (the force drops to
    zero), so the budget stays an upper bound."""
    mod = [m for m in model.modules if m.name == "bonds"]
    if not mod or not len(bonds["i"]):
        return 0.0
    gm = mod[0].p.gap_m
    i, j, live = bonds["i"], bonds["j"], bonds["alive"]
    gap = np.linalg.norm(st["x"][i] - st["x"][j], axis=1) - st["radius"][i] - st["radius"][j]
    use = live & (gap > 0) & (gap <= gm)
    return float(np.sum(bonds["strength"][use] * gap[use] ** 2) / (2 * gm))


def _check_physics(summary, cap, rows, settled=True):
    model, st0, st1 = cap["model"], cap["start"], cap["end"]
    n = model.n_grains
    assert summary["particles"] == n == len(st0["x"]) == len(st1["x"])
    np.testing.assert_allclose(cap["mass"].sum(), model.mass.sum(), rtol=1e-12)
    np.testing.assert_array_equal(st1["tag"], st0["tag"])
    x, r = st1["x"], st1["radius"]
    assert np.all(np.isfinite(x))
    assert np.all((x > np.asarray(model.lo)) & (x < np.asarray(model.hi)))
    for wall in model.walls:
        gap = wall.gap_np(x, cap["t"])
        assert np.all(gap > 0.5 * r), (wall.name, int(np.argmin(gap / r)), float((gap / r).min()))
    g = np.asarray(model.gravity)
    pe = lambda st: -np.sum(model.mass * (st["x"] @ g))   # noqa: E731
    radius = max([getattr(w, "radius", 0.0) for w in model.walls] + [0.0]
                 + ([float(np.linalg.norm(model.geom_ref, axis=1).max())] if len(model.geom_ref) else []))
    drive = model.mass.sum() * ((cap["setup"].omega or 0.0) * radius) ** 2
    ke = rows["kinetic_energy_J"]
    e_el0 = _contact_energy(st0, model, cap["t0"])
    for b0 in cap.get("bonds0", {}).values():
        e_el0 += _bond_energy(st0, b0, model)
    e0 = ke[0] + pe(st0) + e_el0
    e1 = ke[-1] + pe(st1) + _contact_energy(st1, model, cap["t"])
    for m in model.modules:
        if m.name == "bonds":
            e1 += _bond_energy(st1, m.bonds(), model)
    slack = 1e-9 * model.mass.sum() * np.abs(g).max() * model.material.d_p
    assert e1 <= e0 + drive + slack, (e0, e1, drive)
    if settled:
        assert ke.max() <= ke[0] + e_el0 + drive + slack, (ke.max(), e_el0, drive)


@pytest.mark.parametrize("name", SCENES)
def test_scene_smoke(name, tmp_path, monkeypatch, captured):
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    from ssf_taichi.run import run_scene
    scene = load_scene(name)
    smoke = getattr(scene, "SMOKE_TEST", None)
    assert smoke is not None, f"scene {name} has no SMOKE_TEST"
    out = tmp_path / "run"
    summ = run_scene(name, dict(smoke.get("set", {})), duration_s=smoke["duration_s"], out_dir=out,
                     frames=3, movie="gif", progress=False, log=lambda s: None)
    assert summ["status"] == "completed"
    for f in ["frames/frame_00000.png", "frames/frame_00002.png", "movie.gif", "metrics.csv",
              "summary.json"]:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    assert list((out / "plots").glob("*.png")) or scene.NAME == "box", "no plots written"
    data = json.loads((out / "summary.json").read_text())
    for k in REQUIRED_SUMMARY:
        assert k in data, k
    assert data["steps"] > 0 and data["particles"] > 0
    assert data["particle_steps_per_s"] > 0
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    for c in REQUIRED_METRICS:
        assert c in header, c
    rows = np.genfromtxt(out / "metrics.csv", delimiter=",", names=True)
    assert np.all(np.diff(rows["time_s"]) > 0)
    assert np.isfinite(rows["kinetic_energy_J"]).all()
    _check_physics(data, captured, rows)


def test_box_from_particle_file(tmp_path, monkeypatch, captured):
    """box starts from a CSV particle file (x, y, z, radius, vx, vy, vz) instead of pouring: the
    start state holds the written positions, radii and velocities value by value (the
    velocities are the leap-frog v(-dt/2)); the grains then fall onto the floor."""
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    from ssf_taichi.run import run_scene
    g = np.arange(4) * 0.006 - 0.009
    X, Y = np.meshgrid(g, g)
    n = X.size
    k = np.arange(n)
    rows = np.column_stack([X.ravel(), Y.ravel(), 0.01 + 0.0005 * (k % 3),
                            np.where(k % 2, 0.0023, 0.00255),
                            0.01 * np.sin(k), -0.02 * np.cos(k), -0.1 - 0.01 * k])
    f = tmp_path / "grains.csv"
    np.savetxt(f, rows, delimiter=",", header="x,y,z,radius,vx,vy,vz", comments="")
    summ = run_scene("box", {"init_file": str(f)}, duration_s=0.01, out_dir=tmp_path / "run",
                     frames=0, movie="none", progress=False, log=lambda s: None)
    assert summ["particles"] == n
    assert summ["status"] == "completed"
    st = captured["start"]
    np.testing.assert_array_equal(st["x"], rows[:, 0:3])
    np.testing.assert_array_equal(st["radius"], rows[:, 3])
    np.testing.assert_array_equal(st["v"], rows[:, 4:7])
    # 10 ms of free fall from 0.1 m/s downwards: every grain moved down, none through the floor
    end = captured["end"]
    assert np.all(end["x"][:, 2] < rows[:, 2]) and np.all(end["x"][:, 2] > 0.5 * rows[:, 3])
    metrics = np.genfromtxt(tmp_path / "run" / "metrics.csv", delimiter=",", names=True)
    _check_physics(summ, captured, metrics, settled=False)   # falling: energy balance only


def test_unexpected_error_is_recorded_as_failed(tmp_path, monkeypatch):
    """A non-simulation exception mid-run (a bug, a backend failure) keeps the outputs written so
    far and leaves summary.json saying 'failed', never 'completed'."""
    monkeypatch.setenv("SSF_CACHE", str(tmp_path / "cache"))
    from ssf_taichi import analysis_run
    from ssf_taichi.run import run_scene
    calls = {"n": 0}
    orig = analysis_run.RunAnalysis.sample

    def flaky(self):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("backend went away")
        return orig(self)

    monkeypatch.setattr(analysis_run.RunAnalysis, "sample", flaky)
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="backend went away"):
        run_scene("drum2d", {"n_particles": 60, "diameter": 0.12, "settle_time": 0.05},
                  duration_s=0.01, out_dir=out, frames=0, movie="none", progress=False,
                  log=lambda s: None)
    data = json.loads((out / "summary.json").read_text())
    assert data["status"] == "failed" and "backend went away" in data["error"]
    assert (out / "metrics.csv").read_text().count("\n") == 3  # header + the two samples taken
