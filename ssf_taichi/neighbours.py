"""Verlet neighbour lists with a skin, built from the cell grid (docs/model.md section 1.7).

Contract: `VerletList(state, grid, skin, cap_pairs, cap_geometry, reverse)` owns, for the N grains,
  nbr (N * cap_pairs,), n_nbr (N,)      grain neighbours j > i with |x_i - x_j| < r_i + r_j + skin,
  gnbr (N * cap_geometry,), n_gnbr (N,) geometry particles within r_i + r_g + skin,
  off (N,)                              (reverse=True) exclusive prefix sum of n_nbr: pair k of
                                        grain i has the compact slot p = off[i] + k (`slot`), so
                                        that per-pair values fill one dense array,
  rev (N * cap_rev,), n_rev (N,)        (reverse=True) for each grain j, the compact slots p of
                                        the pairs (i < j) that hold j, so that a parallel kernel
                                        can gather reactions without atomics,
  bounds (P + 1,), home (N,), n_touch (N,)
                                        (partitions = P > 0) P contiguous ranges of grains,
                                        partition p = [bounds[p], bounds[p + 1]), balanced by
                                        the force work of each grain (`cost`: list entries and
                                        touching pairs, n_touch) at each build; home[i] is grain
                                        i's partition,
  x_ref (N + NG, dim)                   positions at the last build,
  rebuild[None]                         1 when a particle has moved more than skin / 2 since the
                                        last build (set by `flag_moved`), or after `invalidate`,
  overflow[None]                        a grain whose list exceeded its capacity, else -1.
`VerletList(..., partitions=P)` adds the partitions for the partitioned kernel.
`build(sort_cells)` is a `@ti.func` made of top-level loops whose ranges are empty unless the
rebuild flag is set, so one kernel (serial or parallel) can call it every step. List order
follows the (sorted) cell grid, so forces summed along the lists are reproducible bit for bit.
A pair closer than r_i + r_j at any moment between builds is in the list: no particle moves more
than skin / 2 (so no pair approaches by more than skin) without a rebuild.
"""

import taichi as ti

#: partition balance (partitions > 0): a grain's force work counted as COST_GRAIN + its list
#: entries + COST_TOUCH per touching pair (the force law on top of the distance test). Measured
#: on the 2-core machine (benchmarks/dem_throughput.py --kernels partitioned --threads 2, box 36k
#: / thesis drum3d, steps/s): list entries only 806 / 463, COST_TOUCH 2: 971 / 564, 4: 1006 /
#: 639, 6: 961 / 550, 10: 650 / 617 (a poured box's lower half touches more than its top)
COST_GRAIN = 2
COST_TOUCH = 4
#: a loop over partitions runs one per task by striding: Taichi's CPU backend hands a parallel
#: loop out in blocks of 512 iterations (a plain range(P) runs on one thread), so the loop is
#: range(P * PART_STRIDE) and every PART_STRIDE-th iteration works
PART_STRIDE = 512


@ti.data_oriented
class VerletList:
    #: what only the parallel kernel builds (reverse=True): a checkpoint of the other kernel
    #: skips these and the list is rebuilt (checkpoint.restore)
    KERNEL_SPECIFIC = ("reverse", "off", "rev", "n_rev", "parts", "bounds", "home", "n_touch")

    def __init__(self, state, grid, skin: float, cap_pairs: int, cap_geometry: int,
                 reverse: bool, partitions: int = 0):
        self.s, self.grid = state, grid
        self.parts = int(partitions)
        self.skin = float(skin)
        self.cap = int(cap_pairs)
        self.gcap = int(cap_geometry)
        self.rcap = int(cap_pairs) + 4  # j's lower neighbours: as many as its upper ones on average
        self.reverse = bool(reverse)
        n = max(state.n, 1)
        self.nbr = ti.field(ti.i32, n * self.cap)
        self.n_nbr = ti.field(ti.i32, n)
        self.gnbr = ti.field(ti.i32, n * self.gcap)
        self.n_gnbr = ti.field(ti.i32, n)
        if self.reverse:
            self.off = ti.field(ti.i32, n)
            self.rev = ti.field(ti.i32, n * self.rcap)
            self.n_rev = ti.field(ti.i32, n)
        if self.parts:
            self.bounds = ti.field(ti.i32, self.parts + 1)
            self.home = ti.field(ti.i32, n)
            self.n_touch = ti.field(ti.i32, n)
        self.x_ref = ti.Vector.field(state.dim, state.real, max(state.nt, 1))
        self.rebuild = ti.field(ti.i32, ())
        self.overflow = ti.field(ti.i32, ())
        self.builds = ti.field(ti.i64, ())
        self.rebuild[None] = 1
        self.overflow[None] = -1

    @property
    def nbytes(self) -> int:
        n = max(self.s.n, 1)
        b = 4 * n * (self.cap + self.gcap + 2 + (self.rcap + 2 if self.reverse else 0)
                     + (2 if self.parts else 0))
        return b + self.s.dim * (8 if self.s.real == ti.f64 else 4) * max(self.s.nt, 1)

    def invalidate(self):
        """Force a rebuild before the next force evaluation (positions were set from outside)."""
        self.rebuild[None] = 1

    @ti.func
    def moved(self, i, xi) -> ti.i32:
        """1 if particle i at xi is more than skin / 2 from where the list was built."""
        d = xi - self.x_ref[i]
        return ti.cast(d.norm_sqr() > (0.5 * self.skin) ** 2, ti.i32)

    @ti.func
    def flag_moved(self, i, xi):
        if self.moved(i, xi):
            self.rebuild[None] = 1

    @ti.func
    def cost(self, i):
        """Work of grain i's forces in list entries (a touching pair costs more: the force law)."""
        return COST_GRAIN + self.n_nbr[i] + self.n_gnbr[i] + COST_TOUCH * self.n_touch[i]

    @ti.func
    def slot(self, i, k):
        """Compact slot of pair k of grain i's list (reverse lists only)."""
        return self.off[i] + k

    @ti.func
    def _visit(self, i, j):
        """Forward lists: j > i within the cut-off goes to i's pair or geometry list."""
        s = self.s
        if j > i:
            cut = s.radius[i] + s.radius[j] + self.skin
            d2 = (s.x[i] - s.x[j]).norm_sqr()
            if d2 < cut * cut:
                if ti.static(self.parts):
                    rs = s.radius[i] + s.radius[j]
                    if d2 < rs * rs:
                        self.n_touch[i] = self.n_touch[i] + 1
                if j < s.n:
                    c = self.n_nbr[i]
                    if c < self.cap:
                        self.nbr[i * self.cap + c] = j
                    self.n_nbr[i] = c + 1
                else:
                    c = self.n_gnbr[i]
                    if c < self.gcap:
                        self.gnbr[i * self.gcap + c] = j
                    self.n_gnbr[i] = c + 1

    @ti.func
    def _visit_reverse(self, j, i):
        """Reverse list of grain j: the slots of the pairs (i < j) whose list holds j."""
        s = self.s
        if i < j:
            cut = s.radius[i] + s.radius[j] + self.skin
            if (s.x[i] - s.x[j]).norm_sqr() < cut * cut:
                for q in range(ti.min(self.n_nbr[i], self.cap)):
                    if self.nbr[i * self.cap + q] == j:
                        c = self.n_rev[j]
                        if c < self.rcap:
                            self.rev[j * self.rcap + c] = self.off[i] + q
                        self.n_rev[j] = c + 1

    @ti.func
    def build(self, sort_cells: ti.template()):
        s = self.s
        g = self.grid
        active = self.rebuild[None]
        g.build(s.x, s.nt, sort_cells, active)
        n = s.n * active
        for i in range(n):
            self.n_nbr[i] = 0
            self.n_gnbr[i] = 0
            if ti.static(self.parts):
                self.n_touch[i] = 0
            g.for_each_neighbour(i, VerletList._visit, self)
            if self.n_nbr[i] > self.cap or self.n_gnbr[i] > self.gcap:
                ti.atomic_max(self.overflow[None], i)
                self.n_nbr[i] = ti.min(self.n_nbr[i], self.cap)
                self.n_gnbr[i] = ti.min(self.n_gnbr[i], self.gcap)
        nt = s.nt * active
        for i in range(nt):
            self.x_ref[i] = s.x[i]
        if ti.static(self.reverse):
            # compact slots: dense per-pair arrays keep the gather in cache (the padded
            # i * cap + k layout spreads ~3 live pairs per grain over cap slots)
            for _ in range(active):   # one iteration: a serial scan
                acc = 0
                for i in range(s.n):
                    self.off[i] = acc
                    acc += self.n_nbr[i]
            for j in range(n):
                self.n_rev[j] = 0
                g.for_each_neighbour(j, VerletList._visit_reverse, self)
                if self.n_rev[j] > self.rcap:
                    ti.atomic_max(self.overflow[None], j)
                    self.n_rev[j] = self.rcap
        if ti.static(self.parts):
            for _ in range(active):   # one iteration: a serial scan
                total = ti.cast(0, ti.i64)
                for i in range(s.n):
                    total += self.cost(i)
                acc = ti.cast(0, ti.i64)
                p = 0
                self.bounds[0] = 0
                for i in range(s.n):
                    while p + 1 < self.parts and acc * self.parts >= (p + 1) * total:
                        p += 1
                        self.bounds[p] = i
                    self.home[i] = p
                    acc += self.cost(i)
                for q in range(p + 1, self.parts + 1):
                    self.bounds[q] = s.n
        if active:
            self.rebuild[None] = 0
            self.builds[None] += 1
