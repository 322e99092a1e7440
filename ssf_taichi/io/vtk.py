"""ParaView/VTK export of particle snapshots as the run goes (files through meshio).

Contract
--------
``VTKWriter(out_dir, sim)``; ``write()`` writes one snapshot of the simulation's current state:

* ``out_dir/vtk/particles_00000.vtu, ...``: the grains as VTK_VERTEX cells (points = centres,
  m). Point data: ``velocity`` (m/s, 3 components), ``radius`` (m), ``tag`` (colour), ``id``
  (grain index), ``spin`` (rad/s; 3 components in 3D, the scalar about y in 2D) when the run
  integrates spins, and every module's ``particle_values`` as ``<module>.<name>``
  (e.g. ``heat.T_C``, ``bonds.aggregate_class``).
* ``out_dir/vtk/geometry_00000.vtu, ...``: geometry particles (baffles, blades, axis) with
  ``radius``, when the model has any.
* ``out_dir/vtk/<module>_grid_00000.vtu, ...``: the gas grid of a module that has one (the
  two-phase model: ``module.grid`` a GasGrid, ``module.solver.gas()``), as VTK_QUAD cells in
  the x-z plane (y = 0; ParaView shows them like image data). Cell data: ``kind`` (darcy
  OUTSIDE/BED/HEADSPACE/INLET), ``gas_T_C`` (deg C), ``gas_vapour_kg_m3`` (water vapour), NaN
  where no gas flows (headspace, outside the drum).
* ``out_dir/particles.pvd`` (and ``geometry.pvd``, ``<module>_grid.pvd``): ParaView
  collections, ``timestep`` = simulated time (s), rewritten (atomically) after every snapshot,
  so a run cut short still opens in ParaView. A collection already in out_dir keeps its entries
  before the first new snapshot's time (a resumed run continues it; a fresh run at t = 0
  replaces it).

2D runs hold (x, z): points and vectors are written as (x, 0, z), so z is up in ParaView too.
Files are VTK XML unstructured grids (binary, zlib-compressed), written by ``meshio``; the
collections are XML written with ``xml.etree``. ``info`` (a dict: every_steps, snapshots,
folder, collections) goes into summary.json as ``vtk``.

Run-wide setting: ``request(every_steps)`` (the CLI's ``scene --vtk-every N``) asks the next
runs in this process for a snapshot every N DEM steps (0 = none); ``requested()`` reads it.
The run driver attaches the writer through ``io.exports.attach_run_exports``.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

_REQUEST = {"every_steps": 0}


def request(every_steps: int = 0) -> None:
    """Ask runs started from now on in this process for VTK snapshots every N steps (0 = off)."""
    n = int(every_steps or 0)
    if n < 0:
        from ..errors import SSFInputError
        raise SSFInputError(f"--vtk-every must be >= 0 steps; got {n}")
    _REQUEST["every_steps"] = n


def requested() -> int:
    return int(_REQUEST["every_steps"])


def _xyz(a, dim: int) -> np.ndarray:
    """(N, dim) -> (N, 3): 2D (x, z) becomes (x, 0, z)."""
    a = np.asarray(a, float).reshape(-1, dim)
    if dim == 3:
        return np.ascontiguousarray(a)
    out = np.zeros((len(a), 3))
    out[:, 0], out[:, 2] = a[:, 0], a[:, 1]
    return out


def write_pvd(path, entries) -> Path:
    """ParaView collection file: entries = [(time_s, relative file name), ...]."""
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, name in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=str(name))
    ET.indent(root)
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    os.replace(tmp, path)
    return path


def read_pvd(path) -> list:
    """[(time_s, Path of the data file), ...] of a .pvd collection."""
    path = Path(path)
    root = ET.parse(path).getroot()
    return [(float(d.get("timestep")), path.parent / d.get("file")) for d in root.iter("DataSet")]


def grid_of(module):
    """(grid, cell data dict) of a module with a gas grid, or None."""
    grid = getattr(module, "grid", None)
    solver = getattr(module, "solver", None)
    if grid is None or solver is None or not hasattr(grid, "to_map") or not hasattr(solver, "gas"):
        return None
    from ..modules.history import ZERO_C_K
    g = solver.gas()
    data = {"kind": np.asarray(grid.kind, float)}
    if "T" in g:
        data["gas_T_C"] = grid.to_map(np.asarray(g["T"]) - ZERO_C_K)
    if "C" in g:
        data["gas_vapour_kg_m3"] = grid.to_map(np.asarray(g["C"]))
    return grid, data


def grid_mesh(grid, data):
    """A GasGrid (M x M square cells of width_m, [i, j] = (x, z), centres from grid.centres())
    as meshio points (nodes, y = 0) and quad cells, cell data flattened in the same order."""
    import meshio
    M, w = int(grid.M), float(grid.width_m)
    c = np.asarray(grid.centres())                 # (M, M, 2)
    x0, z0 = c[0, 0, 0] - w / 2, c[0, 0, 1] - w / 2
    nodes = np.arange(M + 1) * w
    X, Z = np.meshgrid(x0 + nodes, z0 + nodes, indexing="ij")   # (M+1, M+1)
    pts = np.stack([X.ravel(), np.zeros(X.size), Z.ravel()], 1)
    i, j = np.meshgrid(np.arange(M), np.arange(M), indexing="ij")
    i, j = i.ravel(), j.ravel()
    nid = lambda a, b: a * (M + 1) + b  # noqa: E731
    quads = np.stack([nid(i, j), nid(i + 1, j), nid(i + 1, j + 1), nid(i, j + 1)], 1)
    cell_data = {k: [np.asarray(v, float).reshape(M, M)[i, j]] for k, v in data.items()}
    return meshio.Mesh(pts, [("quad", quads)], cell_data=cell_data)


class VTKWriter:
    """Snapshots of `sim` into `out_dir` (see the module docstring)."""

    def __init__(self, out_dir, sim, every_steps: int | None = None):
        self.out = Path(out_dir)
        self.dir = self.out / "vtk"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.sim = sim
        self.series: dict[str, list] = {}
        self.info = dict(every_steps=every_steps, snapshots=0, folder="vtk", collections=[])

    def _earlier(self, series: str, t: float) -> list:
        """Entries of an existing collection before time t (a resumed run continues it)."""
        f = self.out / f"{series}.pvd"
        try:
            return [(tt, str(q.relative_to(self.out))) for tt, q in read_pvd(f) if tt < t - 1e-12 and q.exists()]
        except (OSError, ET.ParseError, ValueError):
            return []

    def _write(self, series: str, mesh, t: float) -> None:
        import meshio
        if series not in self.series:
            self.series[series] = self._earlier(series, t)
        k = len(self.series[series])
        name = f"{series}_{k:05d}.vtu"
        meshio.write(self.dir / name, mesh, file_format="vtu", binary=True, compression="zlib")
        self.series[series].append((t, f"vtk/{name}"))
        write_pvd(self.out / f"{series}.pvd", self.series[series])
        if f"{series}.pvd" not in self.info["collections"]:
            self.info["collections"].append(f"{series}.pvd")

    def particle_mesh(self):
        import meshio
        sim = self.sim
        st = sim.state()
        dim = sim.dim
        n = len(st["radius"])
        pd = {"velocity": _xyz(st["v"], dim), "radius": np.asarray(st["radius"], float),
              "tag": np.asarray(st["tag"], np.int32), "id": np.arange(n, dtype=np.int32)}
        if "w" in st:
            w = np.asarray(st["w"], float)
            pd["spin"] = w.reshape(n) if dim == 2 else w.reshape(n, 3)
        for m in sim.model.modules:
            for key, val in (m.particle_values(sim) or {}).items():
                a = np.asarray(val)
                if a.shape[:1] == (n,) and a.dtype.kind in "biuf":
                    pd[f"{m.name}.{key}"] = a.astype(np.int32 if a.dtype.kind in "biu" else float)
        cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
        return meshio.Mesh(_xyz(st["x"], dim), cells, point_data=pd), st

    def write(self) -> None:
        """One snapshot of every series at the simulation's current time."""
        import meshio
        sim, t = self.sim, float(self.sim.t)
        mesh, st = self.particle_mesh()
        self._write("particles", mesh, t)
        if "geom_x" in st and len(st["geom_x"]):
            g = len(st["geom_radius"])
            self._write("geometry", meshio.Mesh(_xyz(st["geom_x"], sim.dim),
                                                [("vertex", np.arange(g, dtype=np.int64).reshape(-1, 1))],
                                                point_data={"radius": np.asarray(st["geom_radius"], float)}), t)
        for m in sim.model.modules:
            gd = grid_of(m)
            if gd is not None:
                self._write(f"{m.name}_grid", grid_mesh(*gd), t)
        self.info["snapshots"] += 1
