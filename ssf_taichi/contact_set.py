"""Snapshot of the current contact set, for particle scalar-field modules (heat, water, bonds).

Contract: `ContactSet(sim, pairs_per_grain=8)` allocates capacity for `pairs_per_grain * N`
grain-grain pairs and `walls_per_grain * N` grain-wall contacts. `build(t)` (after the engine's
grid is current, which Simulation guarantees before module updates) fills
  pair_i, pair_j (n_pairs,)    grain pairs i < j whose spheres overlap (gap <= `gap` m if given),
  pair_gap (n_pairs,)          surface gap (m, negative = overlap),
  wall_i, wall_k (n_walls,)    grain i touching wall k (0..len(walls)-1) or a geometry particle
                               (k = len(walls)); each (i, k) at most once,
and raises SimulationError if a capacity is exceeded. Order inside the lists depends on thread
timing: modules must not depend on it (accumulate with double buffering).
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
        self.cap_pairs = pairs_per_grain * n
        self.cap_walls = walls_per_grain * n
        self.n_kinds = len(sim.model.walls) + 1
        self.pair_i = ti.field(ti.i32, self.cap_pairs)
        self.pair_j = ti.field(ti.i32, self.cap_pairs)
        self.pair_gap = ti.field(ti.f64, self.cap_pairs)
        self.wall_i = ti.field(ti.i32, self.cap_walls)
        self.wall_k = ti.field(ti.i32, self.cap_walls)
        self.n_pairs = ti.field(ti.i32, ())
        self.n_walls = ti.field(ti.i32, ())

    def nbytes(self) -> int:
        return self.cap_pairs * 16 + self.cap_walls * 8

    @ti.kernel
    def _build(self, t: ti.f64):
        sim = self.sim  # a data-oriented object: ti.static() refuses it
        self.n_pairs[None] = 0
        self.n_walls[None] = 0
        for i in range(sim.n):
            xi = sim.x[i]
            ri = sim.radius[i]
            cf = sim.grid.pcell[i]
            touches_geom = 0
            for r in ti.static(sim.grid.row_offsets()):
                for k in range(sim.grid.start[cf + r - 1], sim.grid.start[cf + r + 2]):
                    j = sim.grid.sorted[k]
                    if j > i:
                        g = (xi - sim.x[j]).norm() - ri - sim.radius[j]
                        if g <= self.gap:
                            if j < sim.n:
                                q = ti.atomic_add(self.n_pairs[None], 1)
                                if q < self.cap_pairs:
                                    self.pair_i[q] = i
                                    self.pair_j[q] = j
                                    self.pair_gap[q] = g
                            elif g <= 0:
                                touches_geom = 1
            if touches_geom:
                q = ti.atomic_add(self.n_walls[None], 1)
                if q < self.cap_walls:
                    self.wall_i[q] = i
                    self.wall_k[q] = self.n_kinds - 1  # geometry particles
            for w in ti.static(range(len(sim.model.walls))):
                gap, _n, _v = sim.model.walls[w].query(xi, t)
                if gap < ri:
                    q = ti.atomic_add(self.n_walls[None], 1)
                    if q < self.cap_walls:
                        self.wall_i[q] = i
                        self.wall_k[q] = w

    def build(self, t: float | None = None):
        self._build(self.sim.t if t is None else t)
        if self.n_pairs[None] > self.cap_pairs or self.n_walls[None] > self.cap_walls:
            raise SimulationError(
                f"contact set overflow: {self.n_pairs[None]} pairs (capacity {self.cap_pairs}), "
                f"{self.n_walls[None]} wall contacts (capacity {self.cap_walls})",
                self.sim.step_count, self.sim.t)
        return self

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_pairs[None]
        return self.pair_i.to_numpy()[:n], self.pair_j.to_numpy()[:n]

    def wall_contacts(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n_walls[None]
        return self.wall_i.to_numpy()[:n], self.wall_k.to_numpy()[:n]
