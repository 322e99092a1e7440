"""The gas grid: M x M square cells over the drum cross-section, classified from the grain
positions (thesis ch. 7, Fig. 1; docs/model.md section 8.1).

Contract: `GasGrid.build(x, d_p, R, gas)` with grain centres x (N, 2) m in the drum frame (the
drum centred at the origin), the slab thickness d_p (m, one grain), drum radius R (m) and a
GasParams returns a GasGrid:
  kind (M, M) int8   darcy.OUTSIDE (cell centre outside the drum), BED (holds a grain centre,
                     or, on grids finer than two diameters, its centre lies inside a grain, or it
                     is a hole enclosed by such cells, or a pocket of inside cells cut off from the
                     largest one, e.g. between the bed and the wall), HEADSPACE (the largest
                     connected region of the other inside cells; P = 0),
                     INLET (the pipe: `inlet_cells`^2 bed cells at `inlet_xz_m`, default the
                     bed's centroid);
  cell_of (N,)       flat index i * M + j of every grain's cell (a grain whose centre falls in an
                     outside cell near the wall belongs to the next cell towards the axis);
  width_m, volume_m3 (= d_p width^2, Eq. 4c), face_m2 (= d_p width), index (M, M) -> compact
  gas-cell number (-1 for headspace/outside), cells (the BED and INLET flat indices in compact
  order), counts (grains per gas cell).
Refused (SSFInputError naming the parameter): a grid too coarse for the bed (fewer than
MIN_CELLS_ACROSS cells over the bed's depth or width: names M and the smallest M allowed), an
inlet outside the bed (names the position, the cell and the bed's extent), grains outside the
drum.
"""
import math
from dataclasses import dataclass

import numpy as np

from ..errors import SSFInputError
from .darcy import BED, HEADSPACE, INLET, OUTSIDE

MIN_CELLS_ACROSS = 4


@dataclass
class GasGrid:
    M: int
    R: float
    width_m: float
    volume_m3: float
    face_m2: float
    kind: np.ndarray
    cell_of: np.ndarray
    index: np.ndarray
    cells: np.ndarray
    counts: np.ndarray
    inlet_xz_m: tuple

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    def centres(self) -> np.ndarray:
        """(M, M, 2) cell centres (m)."""
        c = -self.R + (np.arange(self.M) + 0.5) * self.width_m
        return np.stack(np.meshgrid(c, c, indexing="ij"), axis=-1)

    def to_map(self, values) -> np.ndarray:
        """(M, M) array of per-gas-cell values (NaN outside the gas cells), [i, j] = (x, z)."""
        out = np.full(self.M * self.M, np.nan)
        out[self.cells] = values
        return out.reshape(self.M, self.M)

    def describe(self) -> dict:
        k = self.kind
        return dict(M=self.M, cell_width_m=self.width_m, cell_volume_m3=self.volume_m3,
                    bed_cells=int((k == BED).sum()), inlet_cells=int((k == INLET).sum()),
                    headspace_cells=int((k == HEADSPACE).sum()), grains_per_cell_mean=float(self.counts.mean()),
                    grains_per_cell_max=int(self.counts.max()), inlet_xz_m=list(self.inlet_xz_m))

    @staticmethod
    def build(x, d_p: float, R: float, gas) -> "GasGrid":
        from scipy.ndimage import binary_fill_holes, label
        x = np.asarray(x, float)
        M = gas.M
        w = 2 * R / M
        if len(x) == 0:
            raise SSFInputError("the two-phase model needs grains; the bed is empty")
        r = np.hypot(x[:, 0], x[:, 1])
        if (r > R).any():
            i = int(np.argmax(r))
            raise SSFInputError(f"grain {i} at ({x[i, 0]:.4g}, {x[i, 1]:.4g}) m lies outside the drum "
                                f"(radius {R:g} m)")
        c = -R + (np.arange(M) + 0.5) * w
        cx, cz = np.meshgrid(c, c, indexing="ij")
        inside = np.hypot(cx, cz) <= R
        ij = _cells(x, R, w, M)
        for _ in range(3):   # a centre in an outside cell at the rim: step towards the axis
            out = ~inside[ij[:, 0], ij[:, 1]]
            if not out.any():
                break
            u = x[out] / np.maximum(r[out], 1e-30)[:, None]
            ij[out] = _cells(x[out] - u * w * (1 + _ + 1e-9), R, w, M)
        bed = np.zeros((M, M), bool)
        bed[ij[:, 0], ij[:, 1]] = True
        if w < 2 * d_p:      # fine grids: also the cells whose centre a grain covers
            from scipy.spatial import cKDTree
            dist, _ = cKDTree(x).query(np.stack([cx.ravel(), cz.ravel()], 1))
            bed |= (dist <= 0.5 * d_p).reshape(M, M)
        bed = binary_fill_holes(bed) & inside
        head, n_head = label(inside & ~bed)
        if n_head > 1:       # pockets between the bed and the wall, voids: bed; the largest is the headspace
            sizes = np.bincount(head.ravel())[1:]
            bed |= (head > 0) & (head != 1 + int(np.argmax(sizes)))
        kind = np.where(inside, HEADSPACE, OUTSIDE).astype(np.int8)
        kind[bed] = BED
        _check_resolution(bed, M, w, R)
        xz = tuple(map(float, gas.inlet_xz_m)) if gas.inlet_xz_m is not None else tuple(x.mean(0))
        k = gas.inlet_cells
        i0, j0 = _cells(np.array([xz]) - 0.5 * (k - 1) * w, R, w, M)[0]
        block = [(i, j) for i in range(i0, i0 + k) for j in range(j0, j0 + k)]
        for i, j in block:
            if not (0 <= i < M and 0 <= j < M) or kind[i, j] != BED:
                zs = x[:, 1]
                raise SSFInputError(
                    f"inlet position ({xz[0]:.4g}, {xz[1]:.4g}) m (inlet_cells = {k}) reaches grid cell "
                    f"({i}, {j}), which is not a bed cell; allowed: a position inside the bed, which spans "
                    f"x {x[:, 0].min():.3g}..{x[:, 0].max():.3g} m, z {zs.min():.3g}..{zs.max():.3g} m")
        for i, j in block:
            kind[i, j] = INLET
        flat = kind.ravel()
        cells = np.flatnonzero((flat == BED) | (flat == INLET))
        index = np.full(M * M, -1, np.int64)
        index[cells] = np.arange(len(cells))
        cell_of = ij[:, 0] * M + ij[:, 1]
        counts = np.bincount(index[cell_of], minlength=len(cells))
        return GasGrid(M=M, R=R, width_m=w, volume_m3=d_p * w * w, face_m2=d_p * w, kind=kind,
                       cell_of=cell_of, index=index.reshape(M, M), cells=cells, counts=counts,
                       inlet_xz_m=xz)


def _cells(x, R, w, M):
    return np.clip(np.floor((np.asarray(x) + R) / w).astype(np.int64), 0, M - 1)


def _check_resolution(bed, M, w, R):
    depth = int(bed.sum(axis=1).max(initial=0))    # cells in the deepest column (along z)
    width = int(bed.sum(axis=0).max(initial=0))    # cells in the widest row (along x)
    across = min(depth, width)
    if across < MIN_CELLS_ACROSS:
        extent = max(across, 1) * w
        m_min = int(math.ceil(MIN_CELLS_ACROSS * 2 * R / extent))
        raise SSFInputError(f"gas grid M = {M} is too coarse for the bed: {across} cell(s) across its "
                            f"{'depth' if depth <= width else 'width'}; allowed: M >= {m_min} "
                            f"(at least {MIN_CELLS_ACROSS} cells across the bed)")
