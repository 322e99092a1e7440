"""Entropy of mixing of two coloured fractions on a grid of cells (thesis Eq. 2.5/2.6, 3.11, 4.7;
docs/model.md section 3).

Contract
--------
Pure numpy; reads particle positions and colour tags, never simulation state.

For a grid of cubic (3D) or square (2D) cells of edge ``cell_size`` (m), with ``x1(c)``, ``x2(c)``
the fractions of colour 1 and colour 0 in cell ``c`` and ``N_c`` its particle count,

    S = (1/S0) * sum_c (x1 ln x1 + x2 ln x2) * N_c / N,     0 ln 0 = 0,

where ``S0 = X1 ln X1 + X2 ln X2`` uses the fractions ``X1``, ``X2`` of the whole (selected)
system. ``S = 0`` when every cell holds one colour only, ``S -> 1`` for a random mixture with many
particles per cell (finite cells bias it slightly below 1). With only one colour present ``S0 = 0``
and the entropy is undefined: ``nan`` is returned. Complete mixing is taken at ``S >= 0.9``
(thesis ch. 2) and the mixing time is counted in drum rotations.

Only occupied cells enter the sum, so the grid may extend beyond the bed; the thesis used
about 100 cells across the 2D drum and about 40 particles per occupied cell
(:func:`entropy_cell_size_2d`). The mixer of ch. 4 uses cubic cells of 2 d_p.
"""

from __future__ import annotations

import numpy as np

from ..constants import MIXED_ENTROPY

__all__ = [
    "entropy_of_mixing",
    "entropy_cell_size_2d",
    "entropy_3d_slices",
    "mixing_time",
    "entropy_plateau",
    "random_mixture_entropy",
]


def _xlogx(x: np.ndarray) -> np.ndarray:
    """x ln x with the limit 0 ln 0 = 0; x of any shape, values in [0, 1]."""
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros_like(x)
    pos = x > 0.0
    out[pos] = x[pos] * np.log(x[pos])
    return out


def _two_fraction(x1: np.ndarray) -> np.ndarray:
    """Local entropy x1 ln x1 + x2 ln x2 with x2 = 1 - x1; same shape as ``x1``."""
    x1 = np.asarray(x1, dtype=np.float64)
    return _xlogx(x1) + _xlogx(1.0 - x1)


def _check_pos_tag(pos, tag, mask):
    """Validate inputs; return (pos (M, dim) float64, tag (M,) bool colour-1) after the mask."""
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] not in (1, 2, 3):
        raise ValueError(f"pos must have shape (N, dim) with dim 1, 2 or 3, got {pos.shape}")
    tag = np.asarray(tag)
    if tag.shape != (pos.shape[0],):
        raise ValueError(f"tag must have shape ({pos.shape[0]},), got {tag.shape}")
    if tag.size and not np.all((tag == 0) | (tag == 1)):
        raise ValueError("tag must contain only the colours 0 and 1")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (pos.shape[0],):
            raise ValueError(f"mask must have shape ({pos.shape[0]},), got {mask.shape}")
        pos, tag = pos[mask], tag[mask]
    if not np.all(np.isfinite(pos)):
        raise ValueError("pos contains non-finite values")
    return pos, tag == 1


def entropy_of_mixing(pos, tag, cell_size, origin=None, mask=None) -> float:
    """Entropy of mixing S of two colours on a regular grid (Eq. 2.5/2.6).

    Parameters
    ----------
    pos : array_like, shape (N, dim)
        Particle centres in m; every given axis is gridded (dim = 2 gives squares,
        dim = 3 cubes). Pass ``pos[:, [0, 2]]`` to grid the x-z plane of a 3D run.
    tag : array_like of int, shape (N,)
        Colour of each particle, 0 or 1.
    cell_size : float
        Cell edge in m, > 0.
    origin : array_like, shape (dim,), optional
        Corner of the grid in m (a cell spans ``[origin + k*cell_size, origin + (k+1)*cell_size)``
        on each axis). Default: the component-wise minimum of the selected positions.
    mask : array_like of bool, shape (N,), optional
        True for the particles to include (e.g. grains only, or a region of the bed).

    Returns
    -------
    float
        S, 0 for fully segregated cells, about 1 when fully mixed; ``nan`` if fewer than two
        colours (or no particles) are selected.
    """
    pos, is1 = _check_pos_tag(pos, tag, mask)
    cell_size = float(cell_size)
    if not cell_size > 0.0:
        raise ValueError(f"cell_size must be > 0 m, got {cell_size}")
    n = is1.size
    if n == 0:
        return float("nan")
    x1_total = is1.mean()
    s0 = float(_two_fraction(x1_total))
    if s0 == 0.0:
        return float("nan")
    if origin is None:
        origin = pos.min(axis=0)
    origin = np.asarray(origin, dtype=np.float64)
    if origin.shape != (pos.shape[1],):
        raise ValueError(f"origin must have shape ({pos.shape[1]},), got {origin.shape}")
    idx = np.floor((pos - origin) / cell_size).astype(np.int64)
    _, cell = np.unique(idx, axis=0, return_inverse=True)
    cell = cell.reshape(-1)
    n_cell = np.bincount(cell)
    n1_cell = np.bincount(cell, weights=is1.astype(np.float64), minlength=n_cell.size)
    s_cells = _two_fraction(n1_cell / n_cell)
    return float(np.sum(s_cells * n_cell) / n / s0)


def entropy_cell_size_2d(n_particles, bed_area_m2, target_per_cell=40) -> float:
    """Cell edge (m) giving about ``target_per_cell`` particles per occupied cell in 2D.

    ``edge = sqrt(bed_area_m2 * target_per_cell / n_particles)``: the bed area divided into
    ``n_particles / target_per_cell`` squares. Cells cut by the bed boundary hold fewer
    particles, so the realised mean per occupied cell is somewhat lower.
    For a 2D drum of radius R and fill level eps the bed area is ``eps * pi * R**2``. Thesis
    example: D = 0.3 m, eps = 0.33, N = 1137 gives about 0.029 m, i.e. a 10 x 10 grid over the
    drum (the thesis' "about 100 cells, about 40 particles per cell").

    Parameters
    ----------
    n_particles : int
        Number of particles in the bed, > 0.
    bed_area_m2 : float
        Area of the bed in m^2, > 0.
    target_per_cell : float
        Desired particles per cell, > 0 (thesis: 40).
    """
    if not n_particles > 0:
        raise ValueError(f"n_particles must be > 0, got {n_particles}")
    if not bed_area_m2 > 0:
        raise ValueError(f"bed_area_m2 must be > 0 m^2, got {bed_area_m2}")
    if not target_per_cell > 0:
        raise ValueError(f"target_per_cell must be > 0, got {target_per_cell}")
    return float(np.sqrt(bed_area_m2 * target_per_cell / n_particles))


def entropy_3d_slices(pos, tag, cell_size, n_slices, axis=1, axis_range=None, origin=None,
                      mask=None):
    """Radial entropy of mixing per axial slice of a 3D bed, and its particle-weighted mean.

    The bed is cut into ``n_slices`` equal slices along ``axis`` (the drum axis, y by default).
    In each slice :func:`entropy_of_mixing` is evaluated on a square grid over the two other
    coordinates, normalised by that slice's own composition (S0 of the slice), so it measures
    radial mixing independently of any axial segregation. The same 2D grid origin is used in
    every slice.

    Parameters
    ----------
    pos : array_like, shape (N, 3)
        Particle centres in m.
    tag : array_like of int, shape (N,)
        Colour 0 or 1.
    cell_size : float
        Edge of the square cells in the cross-section, m.
    n_slices : int
        Number of axial slices, >= 1.
    axis : int
        Axis along which to slice (0, 1 or 2), default 1 (y, the drum axis).
    axis_range : (float, float), optional
        (lo, hi) extent in m of the sliced axis, e.g. ``(-L/2, L/2)``; default the min/max of
        the selected positions. Particles outside are ignored.
    origin : array_like, shape (2,), optional
        Grid corner in m for the two remaining axes (in increasing axis order); default their
        minimum over all selected particles.
    mask : array_like of bool, shape (N,), optional
        True for particles to include.

    Returns
    -------
    per_slice : ndarray, shape (n_slices,)
        S of each slice; ``nan`` for an empty slice or one holding a single colour.
    mean : float
        Mean of the finite slice values weighted by their particle counts (``nan`` if none).
    """
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos must have shape (N, 3), got {pos.shape}")
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis}")
    n_slices = int(n_slices)
    if n_slices < 1:
        raise ValueError(f"n_slices must be >= 1, got {n_slices}")
    pos, is1 = _check_pos_tag(pos, tag, mask)
    tag01 = is1.astype(np.int64)
    per_slice = np.full(n_slices, np.nan)
    if pos.shape[0] == 0:
        return per_slice, float("nan")
    other = [a for a in (0, 1, 2) if a != axis]
    cross = pos[:, other]
    if origin is None:
        origin = cross.min(axis=0)
    lo, hi = (pos[:, axis].min(), pos[:, axis].max()) if axis_range is None else axis_range
    lo, hi = float(lo), float(hi)
    if not hi > lo:
        raise ValueError(f"axis_range must have hi > lo, got ({lo}, {hi})")
    u = (pos[:, axis] - lo) / (hi - lo) * n_slices
    inside = (u >= 0.0) & (u <= n_slices)
    k = np.minimum(np.floor(u).astype(np.int64), n_slices - 1)
    counts = np.zeros(n_slices)
    for s in range(n_slices):
        sel = inside & (k == s)
        counts[s] = np.count_nonzero(sel)
        if counts[s]:
            per_slice[s] = entropy_of_mixing(cross[sel], tag01[sel], cell_size, origin=origin)
    ok = np.isfinite(per_slice)
    if not np.any(ok):
        return per_slice, float("nan")
    mean = float(np.sum(per_slice[ok] * counts[ok]) / np.sum(counts[ok]))
    return per_slice, mean


def mixing_time(rotations, entropy, threshold=MIXED_ENTROPY):
    """Rotations at which the entropy first reaches ``threshold``, linearly interpolated.

    Parameters
    ----------
    rotations : array_like, shape (K,)
        Sample times in drum rotations (-), strictly increasing.
    entropy : array_like, shape (K,)
        Entropy of mixing at those times (-); ``nan`` samples are skipped.
    threshold : float
        Level defining complete mixing (thesis: 0.9).

    Returns
    -------
    float or None
        The first crossing ``S >= threshold``, interpolated between the last sample below and
        the first sample at or above it (the first sample itself if it already qualifies);
        ``None`` if the threshold is never reached.
    """
    r = np.asarray(rotations, dtype=np.float64)
    s = np.asarray(entropy, dtype=np.float64)
    if r.ndim != 1 or r.shape != s.shape:
        raise ValueError(f"rotations and entropy must be 1D of equal length, got {r.shape}, {s.shape}")
    keep = np.isfinite(s)
    r, s = r[keep], s[keep]
    if np.any(np.diff(r) <= 0):
        raise ValueError("rotations must be strictly increasing")
    hit = np.flatnonzero(s >= threshold)
    if hit.size == 0:
        return None
    i = int(hit[0])
    if i == 0:
        return float(r[0])
    r0, r1, s0, s1 = r[i - 1], r[i], s[i - 1], s[i]
    return float(r0 + (threshold - s0) * (r1 - r0) / (s1 - s0))


def entropy_plateau(rotations, entropy, from_rotation=1.0, tail_rotations=3.0, tau_max=1000.0) -> dict:
    """How far an entropy curve has levelled off: a saturating fit and the slope of its tail.

    The thesis says the mixer's entropy "levels off at about 0.87 after 30-40 rotations"
    (ch. 4, Fig. 4.10). A run shorter than that can only say how fast it still rises; this
    read-out gives both, so that a 12-rotation and a 60-rotation run are compared alike.

    Fit, by least squares over the samples from ``from_rotation`` on (the first rotation is the
    start-up transient of a bed at rest),

        S(n) = S_inf - A * exp(-n / tau),

    linear in ``S_inf`` and ``A`` for a given ``tau`` (rotations), ``tau`` found on a log grid
    from 0.1 to ``tau_max`` and refined by golden section. The tail slope is the linear
    regression slope (per rotation) over the last ``tail_rotations`` rotations of data.

    Parameters
    ----------
    rotations, entropy : array_like, shape (K,)
        Blade (or drum) rotations (-), increasing, and the entropy (-); ``nan`` skipped, of
        samples at the same rotation the last kept.
    from_rotation : float
        First rotation fitted (-).
    tail_rotations : float
        Span of the tail slope (-), > 0.
    tau_max : float
        Largest time constant tried (rotations).

    Returns
    -------
    dict
        ``s_inf`` (-), ``tau_rotations``, ``rms`` (-, fit residual), ``n_fitted`` (samples),
        ``constrained`` (False when the best ``tau`` is longer than the fitted span: the curve has
        not bent over yet, so ``s_inf`` is an extrapolation, not a plateau seen),
        ``fit_tail_slope_per_rotation`` (the fit's slope in the middle of the tail span: a
        measured tail slope well above it means the curve is not levelling off as fitted),
        ``tail_outruns_fit`` (the measured tail slope is more than twice the fit's and 0.002 per
        rotation above it),
        ``rotations_to_within_0_01`` (where the fit comes within 0.01 of ``s_inf``), and
        ``tail_slope_per_rotation`` with ``tail_span`` (its first and last rotation).
        ``s_inf`` and the fit keys are None with fewer than 4 samples to fit.
    """
    r = np.asarray(rotations, dtype=np.float64)
    s = np.asarray(entropy, dtype=np.float64)
    if r.ndim != 1 or r.shape != s.shape:
        raise ValueError(f"rotations and entropy must be 1D of equal length, got {r.shape}, {s.shape}")
    if not tail_rotations > 0:
        raise ValueError(f"tail_rotations must be > 0, got {tail_rotations}")
    if not tau_max > 0.1:
        raise ValueError(f"tau_max must be > 0.1 rotations, got {tau_max}")
    keep = np.isfinite(s)
    r, s = r[keep], s[keep]
    if np.any(np.diff(r) < 0):
        raise ValueError("rotations must be increasing")
    last = np.append(np.diff(r) > 0, True)      # a repeated sample time (a run's final row): the last
    r, s = r[last], s[last]
    out = dict(s_inf=None, tau_rotations=None, rms=None, constrained=None, rotations_to_within_0_01=None,
               tail_slope_per_rotation=None, tail_span=None, fit_tail_slope_per_rotation=None,
               tail_outruns_fit=None)
    if r.size >= 2:
        t = r >= r[-1] - tail_rotations
        if np.count_nonzero(t) >= 2:
            out["tail_slope_per_rotation"] = float(np.polyfit(r[t], s[t], 1)[0])
            out["tail_span"] = [float(r[t][0]), float(r[-1])]
    sel = r >= from_rotation
    rf, sf = r[sel], s[sel]
    out["n_fitted"] = int(rf.size)
    if rf.size < 4:
        return out

    def solve(tau):
        e = np.exp(-(rf - rf[0]) / tau)
        m = np.stack([np.ones_like(rf), -e], axis=1)
        coef, *_ = np.linalg.lstsq(m, sf, rcond=None)
        res = sf - m @ coef
        return float(res @ res), coef

    grid = np.geomspace(0.1, tau_max, 200)
    costs = np.array([solve(t)[0] for t in grid])
    k = int(np.argmin(costs))
    lo, hi = np.log(grid[max(k - 1, 0)]), np.log(grid[min(k + 1, grid.size - 1)])
    g = (np.sqrt(5.0) - 1) / 2
    for _ in range(60):     # golden section on log(tau)
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if solve(np.exp(a))[0] < solve(np.exp(b))[0]:
            hi = b
        else:
            lo = a
    tau = float(np.exp(0.5 * (lo + hi)))
    cost, (s_inf, amp) = solve(tau)
    amp_at_0 = float(amp) * np.exp(rf[0] / tau)          # A of S_inf - A exp(-n / tau)
    span = float(rf[-1] - rf[0])
    out.update(s_inf=float(s_inf), tau_rotations=tau, rms=float(np.sqrt(cost / rf.size)),
               constrained=bool(tau <= span))
    if out["tail_span"]:       # the fit's own slope over the tail, to set against the measured one
        mid = 0.5 * (out["tail_span"][0] + out["tail_span"][1])
        out["fit_tail_slope_per_rotation"] = f = float(amp_at_0 / tau * np.exp(-mid / tau))
        out["tail_outruns_fit"] = bool(out["tail_slope_per_rotation"] > 2 * max(f, 0.0) + 0.002)
    if abs(amp_at_0) > 0.01:
        out["rotations_to_within_0_01"] = float(tau * np.log(abs(amp_at_0) / 0.01))
    else:
        out["rotations_to_within_0_01"] = float(rf[0])
    return out


def random_mixture_entropy(tag, entropy_of, n_draws: int = 8, seed: int = 0) -> tuple[float, float]:
    """Entropy of a random mixture of the same grains: the level a perfectly mixed bed reaches.

    With few grains per cell a random mixture does not give S = 1 (a cell of 2 grains of a
    50/50 bed holds one colour only half the time: S = 0.5 for it), so a curve that "levels
    off" must be read against this level, not against 1. The colour tags are permuted at random
    over the same positions (the same counts of each colour) and ``entropy_of(tag)`` evaluated
    for each draw.

    Parameters
    ----------
    tag : array_like of int, shape (N,)
        Colour tags 0/1 of the grains.
    entropy_of : callable
        ``entropy_of(tag) -> float``: the entropy of these grains (fixed positions, cells,
        slices) for a tag array.
    n_draws : int
        Random permutations (>= 1).
    seed : int
        Seed of the permutations (reproducible).

    Returns
    -------
    (float, float)
        Mean and standard deviation (-) of the entropy over the draws (nan draws skipped).
    """
    if int(n_draws) < 1:
        raise ValueError(f"n_draws must be >= 1, got {n_draws}")
    tag = np.asarray(tag)
    rng = np.random.default_rng(seed)
    vals = np.array([float(entropy_of(rng.permutation(tag))) for _ in range(int(n_draws))])
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return float("nan"), float("nan")
    return float(vals.mean()), float(vals.std())
