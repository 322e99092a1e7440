"""ParaView/VTK export (ssf_taichi/io/vtk.py): snapshots read back with meshio hold the
simulation's values exactly (float64, binary), 2D (x, z) lands on (x, 0, z), the .pvd collections
list every snapshot at its simulated time, and a module's gas grid maps cell by cell.

The unit tests share one Taichi init (`ti_cpu`); the run-driver test (scene --vtk-every through
`run_scene`) re-initialises Taichi and therefore comes last.
"""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

meshio = pytest.importorskip("meshio")

from ssf_taichi.io import vtk  # noqa: E402


def _sim_3d_spin_heat():
    from ssf_taichi.engine import Simulation
    from ssf_taichi.material import WHEAT
    from ssf_taichi.model import ModelBuilder
    from ssf_taichi.modules.heat import HeatModule, HeatParams
    from ssf_taichi.walls import Plane
    mat = WHEAT.with_(rotation=True)
    d = mat.d_p
    g = np.arange(3) * 1.05 * d
    x = np.stack(np.meshgrid(g, g, g + d, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(3)
    b = ModelBuilder(3, mat)
    b.add_grains(x, v=rng.normal(0, 0.05, x.shape), tag=np.arange(len(x)) % 2,
                 w=rng.normal(0, 3.0, x.shape))
    b.add_geometry(np.array([[0.0, 0.0, -0.5 * d], [d, 0.0, -0.5 * d]]))
    b.add_wall(Plane((0.0, 0.0, -d), (0.0, 0.0, 1.0)))
    heat = HeatModule(HeatParams(), T0_K=300.0 + np.arange(len(x)))
    b.add_module(heat)
    lo, hi = x.min(0) - 2 * d, x.max(0) + 2 * d
    return Simulation(b.finalize(lo, hi)), heat


def test_snapshot_values_round_trip_3d(ti_cpu, tmp_path):
    sim, heat = _sim_3d_spin_heat()
    sim.advance(40)
    w = vtk.VTKWriter(tmp_path, sim, every_steps=40)
    w.write()
    st = sim.state()
    m = meshio.read(tmp_path / "vtk" / "particles_00000.vtu")
    assert m.points.shape == (27, 3)
    np.testing.assert_array_equal(m.points, st["x"])
    np.testing.assert_array_equal(m.point_data["velocity"], st["v"])
    np.testing.assert_array_equal(m.point_data["radius"], st["radius"])
    np.testing.assert_array_equal(m.point_data["tag"], st["tag"])
    np.testing.assert_array_equal(m.point_data["spin"], st["w"])
    np.testing.assert_array_equal(m.point_data["heat.T_K"], heat.temperatures())
    assert m.point_data["heat.T_C"][0] == pytest.approx(heat.temperatures()[0] - 273.15)
    assert m.cells[0].type == "vertex" and len(m.cells[0].data) == 27
    geo = meshio.read(tmp_path / "vtk" / "geometry_00000.vtu")
    np.testing.assert_array_equal(geo.points, st["geom_x"])
    np.testing.assert_array_equal(geo.point_data["radius"], st["geom_radius"])
    sim.advance(40)
    w.write()
    entries = vtk.read_pvd(tmp_path / "particles.pvd")
    assert [e[1].name for e in entries] == ["particles_00000.vtu", "particles_00001.vtu"]
    assert [e[0] for e in entries] == pytest.approx([40 * sim.dt, 80 * sim.dt], rel=1e-12)
    assert all(e[1].exists() for e in entries)
    assert w.info["snapshots"] == 2 and set(w.info["collections"]) == {"particles.pvd", "geometry.pvd"}


def test_2d_points_are_x_0_z(ti_cpu, tmp_path):
    from ssf_taichi.trajectory import frozen_bed
    x = np.array([[0.0, 0.0], [0.004, 0.001], [0.008, 0.003]])
    sim = frozen_bed(x, [])
    vtk.VTKWriter(tmp_path, sim).write()
    m = meshio.read(tmp_path / "vtk" / "particles_00000.vtu")
    np.testing.assert_array_equal(m.points, np.stack([x[:, 0], np.zeros(3), x[:, 1]], 1))
    assert m.point_data["velocity"].shape == (3, 3)


def test_gas_grid_cells_map_to_their_centres(tmp_path):
    M, R = 4, 0.02
    w = 2 * R / M
    kind = np.array([[0, 1, 1, 0], [1, 1, 2, 2], [1, 3, 1, 2], [0, 1, 1, 0]], np.int8)
    cells = np.flatnonzero((kind == 1) | (kind == 3))
    grid = SimpleNamespace(M=M, R=R, width_m=w, kind=kind, cells=cells,
                           centres=lambda: np.stack(np.meshgrid(-R + (np.arange(M) + 0.5) * w,
                                                                -R + (np.arange(M) + 0.5) * w,
                                                                indexing="ij"), -1),
                           to_map=lambda v: _to_map(M, cells, v))
    T = 300.0 + np.arange(len(cells))
    module = SimpleNamespace(name="twophase", grid=grid,
                             solver=SimpleNamespace(gas=lambda: dict(T=T, C=0.01 * np.arange(len(cells)))))
    g, data = vtk.grid_of(module)
    path = tmp_path / "g.vtu"
    meshio.write(path, vtk.grid_mesh(g, data), binary=True, compression="zlib")
    m = meshio.read(path)
    quads = m.cells[0].data
    assert m.cells[0].type == "quad" and quads.shape == (M * M, 4)
    centre = m.points[quads].mean(axis=1)                     # (M*M, 3), y = 0
    tmap = grid.to_map(T - 273.15)
    cen = grid.centres()
    for c in range(M * M):
        i = int(np.argmin(np.abs(cen[:, 0, 0] - centre[c, 0])))
        j = int(np.argmin(np.abs(cen[0, :, 1] - centre[c, 2])))
        assert centre[c, 0] == pytest.approx(cen[i, j, 0]) and centre[c, 2] == pytest.approx(cen[i, j, 1])
        assert centre[c, 1] == 0.0
        assert m.cell_data["kind"][0][c] == kind[i, j]
        v = m.cell_data["gas_T_C"][0][c]
        assert (np.isnan(v) and np.isnan(tmap[i, j])) or v == pytest.approx(tmap[i, j])
    assert np.isfinite(m.cell_data["gas_T_C"][0]).sum() == len(cells)


def _to_map(M, cells, v):
    out = np.full(M * M, np.nan)
    out[cells] = v
    return out.reshape(M, M)


def test_run_scene_vtk_every_writes_series(tmp_path, ssf_cache, monkeypatch):
    """The run driver's hook: one snapshot at t = 0 and every N steps, geometry (baffles) as
    their own series, summary.json's `vtk` entry. Re-initialises Taichi: keep it last."""
    from ssf_taichi.run import run_scene
    monkeypatch.setenv("SSF_CACHE", str(ssf_cache))
    vtk.request(50)
    try:
        summ = run_scene("drum2d", {"n_particles": 60, "diameter": 0.12, "settle_time": 0.05,
                                    "baffles": "small", "baffle_length": 0.02},
                         duration_s=0.0105, out_dir=tmp_path / "run", frames=0, movie="none",
                         progress=False, log=lambda s: None)
    finally:
        vtk.request(0)
    out = tmp_path / "run"
    n = summ["steps"] // 50 + 1
    entries = vtk.read_pvd(out / "particles.pvd")
    assert len(entries) == n and summ["vtk"]["snapshots"] == n
    assert [e[0] for e in entries] == pytest.approx([50 * k * summ["dt_s"] for k in range(n)], abs=1e-12)
    geo = vtk.read_pvd(out / "geometry.pvd")
    assert len(geo) == n and meshio.read(geo[-1][1]).points.shape[0] == summ["geometry_particles"] > 0
    last = meshio.read(entries[-1][1])
    assert last.points.shape == (60, 3) and np.all(last.points[:, 1] == 0.0)
    assert np.hypot(last.points[:, 0], last.points[:, 2]).max() < 0.06
    assert json.loads((out / "summary.json").read_text())["vtk"]["collections"] == ["particles.pvd",
                                                                                   "geometry.pvd"]


def test_a_resumed_run_continues_the_collection(tmp_path):
    """Snapshots at t = 0, 1, 2 s, then a run resumed at 1.5 s: the collection keeps 0 and 1 and
    continues; a fresh run at t = 0 starts it again."""
    pts = np.zeros((2, 3))
    mesh = meshio.Mesh(pts, [("vertex", np.arange(2).reshape(-1, 1))])
    w = vtk.VTKWriter(tmp_path, sim=None)
    for t in (0.0, 1.0, 2.0):
        w._write("particles", mesh, t)
    r = vtk.VTKWriter(tmp_path, sim=None)
    r._write("particles", mesh, 1.5)
    e = vtk.read_pvd(tmp_path / "particles.pvd")
    assert [t for t, _ in e] == [0.0, 1.0, 1.5]
    assert [p.name for _, p in e] == ["particles_00000.vtu", "particles_00001.vtu", "particles_00002.vtu"]
    f = vtk.VTKWriter(tmp_path, sim=None)
    f._write("particles", mesh, 0.0)
    assert len(vtk.read_pvd(tmp_path / "particles.pvd")) == 1
