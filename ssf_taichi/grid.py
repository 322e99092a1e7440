"""Dense uniform cell grid built by counting sort (docs/model.md section 1.7).

Contract: `CellGrid(lo, hi, cell_size, n_items, capacity)` owns the fields
  count   (n_cells,)    particles per cell,
  start   (n_cells,)    exclusive prefix sum of count (own blocked scan: deterministic, CPU-safe),
  sorted  (n_items,)    particle ids grouped by cell, ascending id inside each cell,
  pcell   (n_items,)    cell of each particle,
and flags `overflow_cell[None]` (a cell whose count exceeded `capacity`, else -1) and
`outside[None]` (a particle outside the grid box, else -1, counted in the nearest edge cell),
raised by `build` and by `recount` (the positions as they are, between builds).
`build(x, n)` is a `@ti.func` made of top-level loops, so a kernel can call it once per step
(parallel) or inside a serial step loop (fused small-N mode). `for_each_neighbour(i, body, ctx)`
is the one neighbour iterator: the Verlet list (neighbours.py) and the contact set of the
scalar-field modules (contact_set.py) are built through it. Cell size must be >= the largest
distance a caller looks for (contact distance plus skin or gap).
"""

import math

import numpy as np
import taichi as ti

SCAN_BLOCK = 1024


@ti.data_oriented
class CellGrid:
    def __init__(self, lo, hi, cell_size: float, n_items: int, capacity: int):
        self.dim = len(lo)
        self.cell_size = float(cell_size)
        self.lo = tuple(float(c) for c in lo)
        # one extra cell per axis: a point exactly on the upper face of the box still falls in
        # an interior cell, never in the (empty) margin layer
        self.shape = tuple(max(3, int(math.ceil((h - l) / cell_size)) + 1) for l, h in zip(lo, hi))
        self.n_cells = int(np.prod(self.shape))
        self.n_items = max(1, int(n_items))
        self.capacity = int(capacity)
        self.n_blocks = (self.n_cells + SCAN_BLOCK - 1) // SCAN_BLOCK
        self.count = ti.field(ti.i32, self.n_cells)
        self.fill = ti.field(ti.i32, self.n_cells)
        self.start = ti.field(ti.i32, self.n_cells + 1)  # start[n_cells] = total
        self.block_sum = ti.field(ti.i32, self.n_blocks)
        self.sorted = ti.field(ti.i32, self.n_items)
        self.pcell = ti.field(ti.i32, self.n_items)
        self.overflow_cell = ti.field(ti.i32, ())
        self.outside = ti.field(ti.i32, ())
        self.reset_flags()

    @property
    def nbytes(self) -> int:
        return 4 * (3 * self.n_cells + 1 + self.n_blocks + 2 * self.n_items)

    def reset_flags(self):
        self.overflow_cell[None] = -1
        self.outside[None] = -1

    @ti.func
    def cell_coord(self, x):
        """Integer cell coordinates of x and whether x is in the interior of the grid.

        The outermost layer of cells is a margin that must stay empty: a particle there (or
        beyond) is flagged as outside and counted in the nearest interior cell, so that every
        stencil of an interior cell stays inside the grid without bounds checks."""
        c = ti.Vector([0] * self.dim)
        inside = 1
        for d in ti.static(range(self.dim)):
            k = int(ti.floor((x[d] - self.lo[d]) * (1.0 / self.cell_size)))
            if k < 1 or k > self.shape[d] - 2:
                inside = 0
            c[d] = ti.min(ti.max(k, 1), self.shape[d] - 2)
        return c, inside

    @ti.func
    def flat(self, c):
        idx = c[0]
        for d in ti.static(range(1, self.dim)):
            idx = idx * self.shape[d] + c[d]
        return idx

    def row_offsets(self) -> list[int]:
        """Flat-index offsets of the rows of the 3^dim stencil (3 in 2D, 9 in 3D). Row r of
        cell f spans cells f + r - 1 .. f + r + 1, contiguous in `sorted` because the last axis
        varies fastest, i.e. `sorted[start[f + r - 1] : start[f + r + 2]]`."""
        if self.dim == 2:
            n1 = self.shape[1]
            return [-n1, 0, n1]
        n1, n2 = self.shape[1], self.shape[2]
        return [a * n1 * n2 + b * n2 for a in (-1, 0, 1) for b in (-1, 0, 1)]

    @ti.func
    def build(self, x: ti.template(), n: ti.i32, sort_cells: ti.template(), active=1):
        """Counting sort of the first n positions of field x into cells.

        sort_cells: order ids inside each cell (needed after a parallel scatter for
        reproducible sums; a serial scatter is already in ascending order).
        active: 0 skips the whole build (its loops run over empty ranges, so a parallel
        kernel can decide at run time, e.g. when a neighbour list needs no rebuild)."""
        nc = self.n_cells * active
        n = n * active
        for c in range(nc):
            self.count[c] = 0
            self.fill[c] = 0
        for i in range(n):
            f = self._flagged_cell(x, i)
            self.pcell[i] = f
            ti.atomic_add(self.count[f], 1)
        # blocked exclusive scan: block totals in parallel, block offsets serially, then fill in
        nb = self.n_blocks * active
        for b in range(nb):
            s = 0
            for k in range(b * SCAN_BLOCK, ti.min((b + 1) * SCAN_BLOCK, self.n_cells)):
                s += self.count[k]
            self.block_sum[b] = s
        for b in range(active):  # at most one iteration: runs serially
            acc = 0
            for k in range(self.n_blocks):
                s = self.block_sum[k]
                self.block_sum[k] = acc
                acc += s
        for b in range(nb):
            acc = self.block_sum[b]
            for k in range(b * SCAN_BLOCK, ti.min((b + 1) * SCAN_BLOCK, self.n_cells)):
                self.start[k] = acc
                cnt = self.count[k]
                acc += cnt
                if cnt > self.capacity:
                    ti.atomic_max(self.overflow_cell[None], k)
        if active:
            self.start[self.n_cells] = n
        for i in range(n):
            f = self.pcell[i]
            slot = ti.atomic_add(self.fill[f], 1)
            self.sorted[self.start[f] + slot] = i
        # ascending ids inside each cell: makes force sums independent of thread timing
        for c in range(nc if ti.static(sort_cells) else 0):
            s0 = self.start[c]
            m = self.count[c]
            for a in range(1, m):
                key = self.sorted[s0 + a]
                b = a - 1
                while b >= 0 and self.sorted[s0 + b] > key:
                    self.sorted[s0 + b + 1] = self.sorted[s0 + b]
                    b -= 1
                self.sorted[s0 + b + 1] = key

    @ti.func
    def _flagged_cell(self, x: ti.template(), i):
        """Flat cell of particle i (x[i]); raises `outside` if it is not in the interior."""
        c, inside = self.cell_coord(x[i])
        if not inside:
            ti.atomic_max(self.outside[None], i)
        return self.flat(c)

    @ti.func
    def recount(self, x: ti.template(), n: ti.i32):
        """The flags of the first n positions of x as they are now, without a build (the run-time
        guards between builds): `outside` for a particle outside the interior cells,
        `overflow_cell` for a cell holding more than `capacity` (counted in the scratch `fill`,
        which a build only fills for its scatter; `count`, `start`, `sorted` and `pcell` stay
        the last build's).
        Flags are only ever raised (atomic max), as by a build."""
        for c in range(self.n_cells):
            self.fill[c] = 0
        for i in range(n):
            f = self._flagged_cell(x, i)
            if ti.atomic_add(self.fill[f], 1) == self.capacity:
                ti.atomic_max(self.overflow_cell[None], f)

    @ti.func
    def for_each_neighbour(self, i, body: ti.template(), ctx: ti.template()):
        """The one neighbour iterator: calls `body(ctx, i, j)` (a `@ti.func`, e.g. a method of
        the data-oriented object `ctx`) for every particle j != i in the 3^dim stencil of i's
        cell, in cell order (ids ascending inside a cell after a sorted build). Callers filter
        by distance; the grid must be current (`build`)."""
        cf = self.pcell[i]
        for r in ti.static(self.row_offsets()):
            for k in range(self.start[cf + r - 1], self.start[cf + r + 2]):
                j = self.sorted[k]
                if j != i:
                    body(ctx, i, j)

    @ti.kernel
    def build_kernel(self, x: ti.template(), n: ti.i32):
        self.build(x, n, True)

    def stencil_offsets(self):
        """Static list of neighbour-cell offsets (9 in 2D, 27 in 3D)."""
        rng = [(-1, 0, 1)] * self.dim
        return [tuple(o) for o in np.array(np.meshgrid(*rng, indexing="ij")).reshape(self.dim, -1).T]
