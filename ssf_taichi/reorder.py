"""Reordering the grains in memory by grid cell, so that neighbours in space are neighbours in
memory (docs/model.md section 1.7).

Why: the force loop reads the position, velocity and spin of every neighbour of every grain; a
bed that mixes scatters those reads over the whole arrays. Measured on a settled 3D box (serial
kernel, one thread; `python benchmarks/dem_throughput.py --order-study`): 45 / 46 / 43 ns per
grain-step in cell order at 1e5 / 3.6e4 / 1.3e4 grains against 110 / 78 / 58 in a random order,
the order a drum reaches after a few rotations.

Contract:
  `cell_order(x (N, dim) m, grid)` -> perm (N,) int: the grains sorted by the flat index of
      their grid cell, in the order the cell grid enumerates its cells (grid.CellGrid.flat);
      the sort is stable (ties keep the current order), so the permutation depends on the
      positions only: the same run reorders the same way at any thread count.
  `permute(state, perm, fields)`: slot k of every per-grain field then holds what slot perm[k]
      held; `fields` are the State's per-grain fields (`State.grain_fields()`): the first N
      entries move, the geometry particles after them stay where they are.
  `spread(i, j, slot_of=None)`: mean |slot(i) - slot(j)| over neighbour pairs, in the current
      slots or in those `slot_of` maps them to.
The Simulation (engine.py) checks every `reorder_every` steps and reorders when the cell order
would bring the neighbours more than REORDER_GAIN times closer in memory (a freshly poured bed
keeps its fill order, which is as local as the cell order and measured 10-15 % faster; a mixed
bed is reordered: after 0.45 rotations of the thesis drum the spread is 3.7x the cell order's,
in a shuffled bed 30x), keeps `order` (slot -> grain id, the grain's index in the Model) and maps every host read and write through it (`state()`,
`grain_array()`, `set_*`, error messages), so that nothing outside the engine sees the slots.
"""
from __future__ import annotations

import numpy as np


def cell_order(x: np.ndarray, grid) -> np.ndarray:
    """Stable permutation sorting the grains by the flat index of their grid cell."""
    x = np.asarray(x, float)
    c = np.floor((x - np.asarray(grid.lo)) / grid.cell_size).astype(np.int64)
    key = np.zeros(len(x), np.int64)
    for d, size in enumerate(grid.shape):   # the grid's flat index: last axis fastest
        key = key * size + np.clip(c[:, d], 0, size - 1)
    return np.argsort(key, kind="stable")


def spread(pairs_i: np.ndarray, pairs_j: np.ndarray, slot_of=None) -> float:
    """Mean distance in memory |slot(i) - slot(j)| over neighbour pairs (grain indices in the
    current slots; `slot_of` maps them to other slots): the locality the force loop sees."""
    if not len(pairs_i):
        return 0.0
    if slot_of is not None:
        pairs_i, pairs_j = slot_of[pairs_i], slot_of[pairs_j]
    return float(np.abs(pairs_i.astype(np.int64) - pairs_j).mean())


def permute(n: int, perm: np.ndarray, fields) -> None:
    """Move the first n entries of every field in `fields` by `perm` (slot k <- slot perm[k])."""
    for fld in fields:
        a = fld.to_numpy()
        a[:n] = a[:n][perm]
        fld.from_numpy(a)
