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
  x_ref (N + NG, dim)                   positions at the last build,
  rebuild[None]                         1 when a particle has moved more than skin / 2 since the
                                        last build (set by `flag_moved`), or after `invalidate`,
  overflow[None]                        a grain whose list exceeded its capacity, else -1.
`build(sort_cells)` is a `@ti.func` made of top-level loops whose ranges are empty unless the
rebuild flag is set, so one kernel (serial or parallel) can call it every step. List order
follows the (sorted) cell grid, so forces summed along the lists are reproducible bit for bit.
A pair closer than r_i + r_j at any moment between builds is in the list: no particle moves more
than skin / 2 (so no pair approaches by more than skin) without a rebuild.
"""

import taichi as ti


@ti.data_oriented
class VerletList:
    #: what only the parallel kernel builds (reverse=True): a checkpoint of the other kernel
    #: skips these and the list is rebuilt (checkpoint.restore)
    KERNEL_SPECIFIC = ("reverse", "off", "rev", "n_rev")

    def __init__(self, state, grid, skin: float, cap_pairs: int, cap_geometry: int,
                 reverse: bool):
        self.s, self.grid = state, grid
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
        self.x_ref = ti.Vector.field(state.dim, state.real, max(state.nt, 1))
        self.rebuild = ti.field(ti.i32, ())
        self.overflow = ti.field(ti.i32, ())
        self.builds = ti.field(ti.i64, ())
        self.rebuild[None] = 1
        self.overflow[None] = -1

    @property
    def nbytes(self) -> int:
        n = max(self.s.n, 1)
        b = 4 * n * (self.cap + self.gcap + 2 + (self.rcap + 2 if self.reverse else 0))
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
    def slot(self, i, k):
        """Compact slot of pair k of grain i's list (reverse lists only)."""
        return self.off[i] + k

    @ti.func
    def _visit(self, i, j):
        """Forward lists: j > i within the cut-off goes to i's pair or geometry list."""
        s = self.s
        if j > i:
            cut = s.radius[i] + s.radius[j] + self.skin
            if (s.x[i] - s.x[j]).norm_sqr() < cut * cut:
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
        if active:
            self.rebuild[None] = 0
            self.builds[None] += 1
