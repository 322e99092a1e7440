"""Aggregates of bonded grains (thesis ch. 6, docs/model.md section 7.3).

An aggregate is a connected component of the graph whose nodes are the grains and whose edges
are the live bonds (scipy.sparse.csgraph.connected_components). Classes, as the thesis sorted
the bed after mixing: single grain (size 1), small aggregate (2..SMALL_MAX grains), large
aggregate (> SMALL_MAX grains). Fractions count grains (all grains have the same mass in the
thesis, so they equal its weight fractions).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

#: the largest "small" aggregate, grains (thesis ch. 6: small 2-20, large > 20)
SMALL_MAX = 20
SINGLE, SMALL, LARGE = 0, 1, 2
CLASS_NAMES = ("single", "small", "large")


def components(n: int, i, j) -> tuple[np.ndarray, np.ndarray]:
    """(label per grain (n,), size of each grain's component (n,)) for the undirected graph
    with n nodes and edges (i[k], j[k])."""
    i = np.asarray(i, np.int64).reshape(-1)
    j = np.asarray(j, np.int64).reshape(-1)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if len(i) and (min(i.min(), j.min()) < 0 or max(i.max(), j.max()) >= n):
        raise ValueError(f"bond endpoints must lie in 0..{n - 1}")
    g = coo_matrix((np.ones(len(i), np.int8), (i, j)), shape=(n, n)).tocsr()
    _k, label = connected_components(g, directed=False)
    size = np.bincount(label)
    return label, size[label]


def classify(size_per_grain, small_max: int = SMALL_MAX) -> np.ndarray:
    """Class per grain from the size of its aggregate: SINGLE, SMALL or LARGE."""
    s = np.asarray(size_per_grain)
    return np.where(s <= 1, SINGLE, np.where(s <= small_max, SMALL, LARGE)).astype(np.int32)


def aggregate_stats(n: int, i, j, small_max: int = SMALL_MAX, labels=None) -> dict:
    """Fractions of grains that are single / in small / in large aggregates, the number of
    small and large aggregates and the largest aggregate (grains). `labels`: the (label, size)
    of `components(n, i, j)` when the caller has them already."""
    label, size = components(n, i, j) if labels is None else labels
    cls = classify(size, small_max)
    if n == 0:
        return dict(frac_single=float("nan"), frac_small=float("nan"), frac_large=float("nan"),
                    frac_aggregated=float("nan"), n_small=0, n_large=0, largest=0)
    comp_size = np.bincount(label)
    return dict(frac_single=float(np.mean(cls == SINGLE)), frac_small=float(np.mean(cls == SMALL)),
                frac_large=float(np.mean(cls == LARGE)), frac_aggregated=float(np.mean(cls != SINGLE)),
                n_small=int(np.sum((comp_size >= 2) & (comp_size <= small_max))),
                n_large=int(np.sum(comp_size > small_max)), largest=int(comp_size.max()))
