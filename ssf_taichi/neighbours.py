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
  x_ref (N + NG, dim)                   positions at the last build (a repaired grain's: at its
                                        last repair),
  rebuild[None]                         1 when every list must be rebuilt: a particle moved more
                                        than skin / 2 since the last build (with repair on, a
                                        geometry particle; set by `flag_moved`), a repair gave
                                        up, or after `invalidate`,
  pending, mv (B * ESC_CAP), n_mv (B), escaped (N), esc (ESC_CAP), n_esc, repairs
                                        (repair on) a grain moved more than skin / 2: its list is
                                        to be repaired, and the grains that did, in B = max(P, 1)
                                        buckets (one per partition, filled by its own task in
                                        index order); the grains repaired since the build, as
                                        flags and as a list; repair passes run (one that gave
                                        up for a build included),
  overflow[None]                        a grain whose list exceeded its capacity, else -1.
`VerletList(..., partitions=P)` adds the partitions for the partitioned kernel.
`build(sort_cells)` is a `@ti.func` made of top-level loops whose ranges are empty unless the
rebuild flag is set, so one kernel (serial or parallel) can call it every step. List order
follows the (sorted) cell grid, so forces summed along the lists are reproducible bit for bit.
A pair closer than r_i + r_j at any moment between builds is in the list: no particle moves more
than skin / 2 (so no pair approaches by more than skin) without a rebuild.

Repair (`repair=True`, forward lists with a skin > 0; the serial and partitioned kernels): a
GRAIN past skin / 2 does not rebuild every list. It sets `pending[None]`, and `repair()` (run
where the full build runs, before it) redoes the lists of the grains that are past skin / 2, in
index order (reproducible; the grains flagged since the last repair, from the buckets, so that
a repair costs what its grains cost, not a scan of all N): grain p's own list from the
build-time grid (a 5^dim stencil around its present cell) plus the grains already repaired
since the build (`esc`, whose grid cells are stale), with the longer reach r_p + r_j + REPAIR_REACH * skin, and p appended to the lists
of the partners j < p that lack it; p's reference position becomes its present one. Bound: a
repaired grain then moves at most skin / 2 and a partner at most skin from where they were at
the repair (skin / 2 since the build, skin / 2 more), so a pair outside the reach cannot touch
before the next build or repair. A moved geometry particle, more than ESC_CAP repaired grains
(or flagged in one bucket), a full list or a grain that left the grid (the build flags it)
still rebuild everything (`rebuild`), and a full build empties `esc` and the buckets. `builds`
counts builds, `repairs` repair passes run (one that gave up for a build included).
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
#: grains repaired since the last full build (`repair`); one more rebuilds every list
ESC_CAP = 256
#: a repaired grain's list reaches r_i + r_j + REPAIR_REACH * skin: it moves at most skin / 2 from
#: where it is repaired, a partner at most skin (skin / 2 since the build and skin / 2 more)
REPAIR_REACH = 1.5


@ti.data_oriented
class VerletList:
    #: what only one kernel builds (reverse=True: the parallel kernel; the partitions) or what is
    #: shaped by the partition count (the repair buckets): a checkpoint of another kernel or
    #: partition count skips these and the list is rebuilt (checkpoint.restore)
    KERNEL_SPECIFIC = ("reverse", "off", "rev", "n_rev", "parts", "bounds", "home", "n_touch",
                       "mv", "n_mv")

    def __init__(self, state, grid, skin: float, cap_pairs: int, cap_geometry: int,
                 reverse: bool, partitions: int = 0, repair: bool = True):
        self.s, self.grid = state, grid
        self.parts = int(partitions)
        self.skin = float(skin)
        self.cap = int(cap_pairs)
        self.gcap = int(cap_geometry)
        self.rcap = int(cap_pairs) + 4  # j's lower neighbours: as many as its upper ones on average
        self.reverse = bool(reverse)
        self.repair_asked = bool(repair)
        self.esc_cap = int(ESC_CAP)
        self.buckets = max(self.parts, 1)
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
        # repair (allocated with every kernel, so that checkpoints restore across kernels)
        self.pending = ti.field(ti.i32, ())
        self.mv = ti.field(ti.i32, self.buckets * self.esc_cap)
        self.n_mv = ti.field(ti.i32, self.buckets)
        self.escaped = ti.field(ti.i32, n)
        self.esc = ti.field(ti.i32, self.esc_cap)
        self.n_esc = ti.field(ti.i32, ())
        self.repairs = ti.field(ti.i64, ())
        self.rebuild[None] = 1
        self.overflow[None] = -1

    @property
    def repair_on(self) -> bool:
        """Repair needs forward lists (the reverse lists and compact slots would go stale) and a
        skin (with none, every grain that moves is past skin / 2). A property of this list's own
        layout, so that a checkpoint of another kernel cannot switch it."""
        return self.repair_asked and not self.reverse and self.skin > 0

    @property
    def nbytes(self) -> int:
        n = max(self.s.n, 1)
        b = 4 * n * (self.cap + self.gcap + 2 + (self.rcap + 2 if self.reverse else 0)
                     + (2 if self.parts else 0) + 1) + 4 * (self.buckets + 1) * self.esc_cap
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
        """Particle i (grains i < N, geometry particles after them) now at xi: a rebuild, or a
        repair of its list if it is a grain and repair is on, when it is past skin / 2 (the
        grain goes to its partition's bucket: only its own task moves it, in index order)."""
        if self.moved(i, xi):
            if ti.static(self.repair_on):
                if i < self.s.n:
                    self.pending[None] = 1
                    b = 0
                    if ti.static(self.parts):
                        b = self.home[i]
                    c = self.n_mv[b]
                    if c < self.esc_cap:
                        self.mv[b * self.esc_cap + c] = i
                    else:
                        self.rebuild[None] = 1   # more than the repair set holds: a build
                    self.n_mv[b] = c + 1
                else:
                    self.rebuild[None] = 1
            else:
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
                self._append(i, j, d2)

    @ti.func
    def _append(self, i, j, d2):
        """j (> i, at squared distance d2) to i's pair or geometry list; counts past the
        capacity (the overflow check) and, for the partitioned kernel, touching pairs."""
        s = self.s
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
    def _repair_pair(self, p, j):
        """Repair of grain p: partner j (a grain or a geometry particle) within the reach goes
        to p's list if j > p, else p goes to j's list if it is not there yet."""
        s = self.s
        cut = s.radius[p] + s.radius[j] + REPAIR_REACH * self.skin
        d2 = (s.x[p] - s.x[j]).norm_sqr()
        if d2 < cut * cut:
            if j > p:
                self._append(p, j, d2)
            else:
                m = self.n_nbr[j]
                found = 0
                for q in range(m):
                    if self.nbr[j * self.cap + q] == p:
                        found = 1
                if found == 0:
                    if m < self.cap:
                        self.nbr[j * self.cap + m] = p
                        self.n_nbr[j] = m + 1
                    else:
                        self.rebuild[None] = 1   # j's list is full: rebuild everything

    @ti.func
    def _repair_grain(self, p):
        """Grain p's list redone at its present position (serial; see the module docstring)."""
        s = self.s
        g = self.grid
        if self.escaped[p] == 0:
            if self.n_esc[None] >= self.esc_cap:
                self.rebuild[None] = 1
            else:
                self.esc[self.n_esc[None]] = p
                self.n_esc[None] += 1
                self.escaped[p] = 1
        c, inside = g.cell_coord(s.x[p])
        if inside == 0:
            self.rebuild[None] = 1   # left the grid: the build flags it (grid.outside)
        if self.rebuild[None] == 0:
            self.n_nbr[p] = 0
            self.n_gnbr[p] = 0
            if ti.static(self.parts):
                self.n_touch[p] = 0
            # 5^dim cells: a partner's grid cell is where it was at the build, up to
            # r_p + r_j + (REPAIR_REACH + 0.5) skin = 2 r_max + 2 skin < 2 cells from p
            for o in ti.grouped(ti.ndrange(*([(-2, 3)] * s.dim))):
                cc = c + o
                ok = 1
                for d in ti.static(range(s.dim)):
                    if cc[d] < 0 or cc[d] >= g.shape[d]:
                        ok = 0
                if ok:
                    f = g.flat(cc)
                    for k in range(g.start[f], g.start[f + 1]):
                        j = g.sorted[k]
                        if j != p:
                            if j >= s.n:
                                self._repair_pair(p, j)
                            elif self.escaped[j] == 0:   # escaped grains: from `esc` below
                                self._repair_pair(p, j)
            for e in range(self.n_esc[None]):
                q = self.esc[e]
                if q != p:
                    self._repair_pair(p, q)
            if self.n_nbr[p] > self.cap or self.n_gnbr[p] > self.gcap:
                self.rebuild[None] = 1
            self.x_ref[p] = s.x[p]

    @ti.func
    def repair(self):
        """If a grain flagged a repair and no full build is due: the lists of every grain past
        skin / 2, in index order (the buckets in partition order), in one serial loop (a
        `@ti.func` of top-level loops whose range is empty otherwise, like `build`; call it
        before `build`, which runs if the repair gave up)."""
        s = self.s
        if ti.static(self.repair_on):   # not compiled otherwise
            go = self.pending[None] * (1 - self.rebuild[None])
            for _ in range(go):   # at most one iteration: runs serially
                for b in range(self.buckets):
                    for k in range(ti.min(self.n_mv[b], self.esc_cap)):
                        p = self.mv[b * self.esc_cap + k]
                        if self.rebuild[None] == 0:
                            if self.moved(p, s.x[p]):   # listed twice: done the first time
                                self._repair_grain(p)
                    self.n_mv[b] = 0
                self.pending[None] = 0
                self.repairs[None] += 1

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
        for _ in range(active):   # one iteration: the repaired grains' set emptied
            for e in range(self.n_esc[None]):
                self.escaped[self.esc[e]] = 0
        if active:
            # scalar resets here, not in the loop above: Taichi 1.7.4 drops a scalar store of
            # an earlier loop (repair's pending = 0) when a later loop of the same kernel
            # stores the same scalar, even if that loop runs no iteration
            # (tests/test_list_repair.py::test_repair_clears_its_flag_in_a_kernel_that_also_builds)
            self.n_esc[None] = 0
            for b in ti.static(range(self.buckets)):
                self.n_mv[b] = 0
            self.pending[None] = 0
            self.rebuild[None] = 0
            self.builds[None] += 1
