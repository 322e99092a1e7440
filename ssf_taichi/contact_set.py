"""Snapshot of the current contact set, for particle scalar-field modules (heat, water, bonds).

Contract: `sim.contact_set(gap)` returns the Simulation's one ContactSet for that surface gap
(m), shared by every module that asks for it. `ContactSet(sim, pairs_per_grain=8, gap=0)`
allocates capacity for `pairs_per_grain * N` grain-grain pairs and `walls_per_grain * N`
grain-wall contacts. `build(t)` (after the engine's grid is current, which Simulation guarantees
before module updates) fills
  pair_i, pair_j (n_pairs,)    grain pairs i < j whose surfaces are within `gap` (0: overlapping),
  pair_gap (n_pairs,)          surface gap (m, negative = overlap),
  wall_i, wall_k (n_walls,)    grain i touching wall k (0..len(walls)-1) or a geometry particle
                               (k = len(walls)); each (i, k) at most once,
through the grid's one neighbour iterator, and raises SimulationError if a capacity is exceeded.
A second `build` at the same step and positions reuses the first (modules updating together
share it). Order inside the lists depends on thread timing: modules must not depend on it
(accumulate with double buffering).
"""
import numpy as np
import taichi as ti

from .errors import SimulationError


@ti.data_oriented
class ContactSet:
    def __init__(self, sim, pairs_per_grain: int = 8, walls_per_grain: int = 3, gap: float = 0.0):
        self.sim = sim
        n = max(sim.n, 1)
        self.gap = float(gap)
        if 2 * float(sim.s.radius.to_numpy().max(initial=0.0)) + self.gap > sim.grid.cell_size * (1 + 1e-12):
            raise SimulationError(f"contact gap {self.gap:g} m plus a diameter exceeds the grid cell "
                                  f"{sim.grid.cell_size:.4g} m: build the model with a larger cell_size")
        self.cap_pairs = pairs_per_grain * n
        self.cap_walls = walls_per_grain * n
        self.n_kinds = len(sim.model.walls) + 1
        self.pair_i = ti.field(ti.i32, self.cap_pairs)
        self.pair_j = ti.field(ti.i32, self.cap_pairs)
        self.pair_gap = ti.field(ti.f64, self.cap_pairs)
        self.wall_i = ti.field(ti.i32, self.cap_walls)
        self.wall_k = ti.field(ti.i32, self.cap_walls)
        self.touch_geom = ti.field(ti.i32, n)
        self.n_pairs = ti.field(ti.i32, ())
        self.n_walls = ti.field(ti.i32, ())
        self._key = None

    def nbytes(self) -> int:
        return self.cap_pairs * 16 + self.cap_walls * 8

    @ti.func
    def _visit(self, i, j):
        sim = self.sim
        if j > i:
            g = (sim.x[i] - sim.x[j]).norm() - sim.radius[i] - sim.radius[j]
            if j < sim.n:
                if g <= self.gap:
                    q = ti.atomic_add(self.n_pairs[None], 1)
                    if q < self.cap_pairs:
                        self.pair_i[q] = i
                        self.pair_j[q] = j
                        self.pair_gap[q] = g
            elif g <= 0:
                self.touch_geom[i] = 1

    @ti.kernel
    def _build(self, t: ti.f64):
        sim = self.sim  # a data-oriented object: ti.static() refuses it
        self.n_pairs[None] = 0
        self.n_walls[None] = 0
        for i in range(sim.n):
            self.touch_geom[i] = 0
            sim.grid.for_each_neighbour(i, ContactSet._visit, self)
            if self.touch_geom[i]:
                q = ti.atomic_add(self.n_walls[None], 1)
                if q < self.cap_walls:
                    self.wall_i[q] = i
                    self.wall_k[q] = self.n_kinds - 1  # geometry particles
            for w in ti.static(range(len(sim.model.walls))):
                gap, _n, _v = sim.model.walls[w].query(sim.x[i], t)
                if gap < sim.radius[i]:
                    q = ti.atomic_add(self.n_walls[None], 1)
                    if q < self.cap_walls:
                        self.wall_i[q] = i
                        self.wall_k[q] = w

    def build(self, t: float | None = None):
        sim = self.sim
        t = sim.t if t is None else t
        ck = sim.contacts_key  # frozen beds: changes only when something moved
        key = ("frozen", ck) if ck is not None else (sim.step_count, sim.positions_version, t)
        if key == self._key:
            return self
        self._build(t)
        if self.n_pairs[None] > self.cap_pairs or self.n_walls[None] > self.cap_walls:
            raise SimulationError(
                f"contact set overflow: {self.n_pairs[None]} pairs (capacity {self.cap_pairs}), "
                f"{self.n_walls[None]} wall contacts (capacity {self.cap_walls})",
                sim.step_count, sim.t)
        self._key = key
        return self

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_pairs[None]
        return self.pair_i.to_numpy()[:n], self.pair_j.to_numpy()[:n]

    def wall_contacts(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_walls[None]
        return self.wall_i.to_numpy()[:n], self.wall_k.to_numpy()[:n]
