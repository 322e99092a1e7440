"""Order of a settled or flowing 3D packing from stored positions (docs/model.md section 2.4).

Contract
--------
`packing_order(x, d, axis=1, reach=1.1, select=None)`: x (N, 3) grain centres (m), d the grain
diameter (m). Bonds are the pairs closer than reach x d. Returns
  coordination   mean number of bonds per grain (-),
  aligned_share  share of bonds within cos 0.1 of parallel or perpendicular to `axis`
                 (|cos| < 0.1 or > 0.9 to it; isotropic bonds: 0.2, a simple-cubic lattice
                 whose rows run along the axis: 1),
  lattice_grains share of grains with more than 80 % of their bonds aligned (of the grains in
                 the boolean mask `select` where given, each judged by all its bonds),
  bonds          number of bonds.
Pure numpy/scipy.
*Why:* the drum fill drops grains from a lattice; where the lattice survives settling the bed
is a stack of columns along the drum axis (coordination about 5, bonds along the axes), not the
random packing the thesis' free fall gives, and axial motion across the rows of such a bed
differs from motion in a random one.
"""

from __future__ import annotations

import numpy as np


def packing_order(x, d: float, axis: int = 1, reach: float = 1.1, select=None) -> dict:
    """Coordination and axis alignment of the near-contact bonds of the grains at x (see module
    docstring)."""
    from scipy.spatial import cKDTree
    x = np.asarray(x, dtype=float)
    n = len(x)
    pairs = cKDTree(x).query_pairs(reach * d, output_type="ndarray")
    if not len(pairs):
        return dict(coordination=0.0, aligned_share=float("nan"), lattice_grains=0.0, bonds=0)
    dx = x[pairs[:, 0]] - x[pairs[:, 1]]
    c = np.abs(dx[:, axis]) / np.linalg.norm(dx, axis=1)
    aligned = (c < 0.1) | (c > 0.9)
    per = np.bincount(pairs.ravel(), minlength=n)
    per_aligned = np.bincount(pairs.ravel(), weights=np.repeat(aligned, 2).astype(float), minlength=n)
    has = per > 0
    lattice = np.zeros(n, bool)
    lattice[has] = per_aligned[has] > 0.8 * per[has]
    sel = np.ones(n, bool) if select is None else np.asarray(select, bool)
    return dict(coordination=2.0 * len(pairs) / n, aligned_share=float(aligned.mean()),
                lattice_grains=float(lattice[sel].mean()) if sel.any() else float("nan"),
                bonds=int(len(pairs)))
