"""Axial mixing in a 3D drum: slice profiles, Fick/Hogg dispersion model, extrapolation (ch. 3;
docs/model.md section 4).

Contract
--------
Pure numpy/scipy; reads particle coordinates and tags only. The drum axis is y, the drum has
length L (m) and, in simulation coordinates, spans ``y0 <= y <= y0 + L`` (default
``y0 = -L/2``: origin at the drum centre, as in the thesis). C is the fraction of colour 1
(``tag == 1``) in a slice.

Dispersion model (thesis Eq. 3.9-3.10, Hogg et al. 1966). With ``yc`` the axial coordinate
measured from the drum *centre*, zero-flux end plates and N the number of rotations,

    C(yc, N) = 1/2 + (2/pi) sum_{n=1..n_terms} 1/(2n-1) exp(-(2n-1)^2 pi^2 D N / L^2)
                                                     sin((2n-1) pi yc / L),

which at N = 0 is the step C = 0 for yc < 0, C = 1 for yc > 0 (Eq. 10a). Note that the sine
series only represents this step in centred coordinates: evaluated literally with y measured
from an end plate (0..L) it gives C = 1 everywhere at N = 0 and violates the zero-flux
conditions. The public functions here take ``s``, the distance from the end plate at
``y0`` (0..L), and convert: by default (``colour1_half="second"``, the thesis' convention and
the y > 0 half of a drum-centred scene) colour 1 starts in ``L/2 < s <= L``; with
``colour1_half="first"`` it starts in ``0 <= s < L/2`` (the mirror image).
D is the axial dispersion coefficient in m^2 per revolution; the model depends on D and N only
through ``D N / L^2``.

The axial entropy of a profile uses the two-fraction formula with x1 = C, x2 = 1 - C per slice
and equal slice weights (a uniformly filled drum), normalised by the entropy of the mean
composition.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq, least_squares

from ..constants import MIXED_ENTROPY
from .entropy import _two_fraction

__all__ = [
    "axial_profile",
    "hogg_profile",
    "fit_dispersion",
    "dispersion_by_rotation",
    "axial_entropy",
    "rotations_to_mixed",
    "DEFAULT_N_SLICES",
]

#: Default number of axial slices for the extrapolated entropy: 10 slices of 2 cm over the
#: 0.2 m drum of ch. 3, the gelatin sections used in the validation experiments.
DEFAULT_N_SLICES = 10


def _check_length(length_m) -> float:
    L = float(length_m)
    if not (L > 0.0 and np.isfinite(L)):
        raise ValueError(f"length_m must be a finite value > 0 m, got {length_m!r}")
    return L


def _centred(s, L, colour1_half):
    """Distance from the end plate s (m) -> centred coordinate yc (m) with colour 1 at yc > 0."""
    if colour1_half == "second":
        return np.asarray(s, dtype=np.float64) - 0.5 * L
    if colour1_half == "first":
        return 0.5 * L - np.asarray(s, dtype=np.float64)
    raise ValueError(f"colour1_half must be 'first' or 'second', got {colour1_half!r}")


def _series(yc, tau, L, n_terms, width=None):
    """Truncated Eq. 10 at centred positions yc (m, any shape), tau = D N / L^2 (-).

    ``tau`` is a scalar or an array broadcastable to ``yc`` (one value per point).

    With ``width`` (m) the slice average over [yc - width/2, yc + width/2] is returned instead
    of the point value (exact integral of the truncated series).
    """
    n_terms = int(n_terms)
    if n_terms < 1:
        raise ValueError(f"n_terms must be >= 1, got {n_terms}")
    yc = np.asarray(yc, dtype=np.float64)
    k = (2.0 * np.arange(1, n_terms + 1) - 1.0).reshape((-1,) + (1,) * yc.ndim)
    amp = np.exp(-(k**2) * np.pi**2 * tau) / k
    if width is None:
        shape = np.sin(k * np.pi * yc / L)
    else:
        a, b = yc - 0.5 * width, yc + 0.5 * width
        shape = L / (k * np.pi * width) * (np.cos(k * np.pi * a / L) - np.cos(k * np.pi * b / L))
    return 0.5 + 2.0 / np.pi * np.sum(amp * shape, axis=0)


def axial_profile(y, tag, length_m, n_slices, y0=None):
    """Fraction of colour 1 in each of ``n_slices`` equal axial slices.

    Parameters
    ----------
    y : array_like, shape (N,)
        Axial particle coordinates in m.
    tag : array_like of int, shape (N,)
        Colour 0 or 1.
    length_m : float
        Drum length L in m.
    n_slices : int
        Number of slices, >= 1.
    y0 : float, optional
        Position of the first end plate in m; default ``-L/2`` (drum-centred coordinates).
        Particles outside ``[y0, y0 + L]`` are ignored.

    Returns
    -------
    centres : ndarray, shape (n_slices,)
        Slice centres in m, in the coordinates of ``y`` (``centres - y0`` is the distance from
        the end plate expected by :func:`fit_dispersion`).
    C : ndarray, shape (n_slices,)
        Fraction of ``tag == 1`` per slice; ``nan`` for empty slices.
    """
    L = _check_length(length_m)
    n_slices = int(n_slices)
    if n_slices < 1:
        raise ValueError(f"n_slices must be >= 1, got {n_slices}")
    y0 = -0.5 * L if y0 is None else float(y0)
    y = np.asarray(y, dtype=np.float64)
    tag = np.asarray(tag)
    if y.ndim != 1 or tag.shape != y.shape:
        raise ValueError(f"y and tag must be 1D of equal length, got {y.shape}, {tag.shape}")
    if tag.size and not np.all((tag == 0) | (tag == 1)):
        raise ValueError("tag must contain only the colours 0 and 1")
    u = (y - y0) / L * n_slices
    inside = (u >= 0.0) & (u <= n_slices)
    k = np.minimum(np.floor(u[inside]).astype(np.int64), n_slices - 1)
    n_all = np.bincount(k, minlength=n_slices).astype(np.float64)
    n_one = np.bincount(k, weights=(tag[inside] == 1).astype(np.float64), minlength=n_slices)
    with np.errstate(invalid="ignore", divide="ignore"):
        C = np.where(n_all > 0, n_one / n_all, np.nan)
    centres = y0 + (np.arange(n_slices) + 0.5) * L / n_slices
    return centres, C


def hogg_profile(y, N_rot, D, length_m, n_terms=9, colour1_half="second"):
    """Concentration of colour 1 predicted by Eq. 10 after ``N_rot`` rotations.

    Parameters
    ----------
    y : array_like, any shape
        Distance from the end plate in m, 0..L (see the module docstring for the conversion
        to the centred coordinate of Eq. 10).
    N_rot : float
        Number of drum rotations (-), >= 0.
    D : float
        Axial dispersion coefficient in m^2/rev, >= 0.
    length_m : float
        Drum length L in m.
    n_terms : int
        Number of series terms (thesis: the first 9).
    colour1_half : {"second", "first"}
        Half of the drum that colour 1 fills at N = 0: "second" (L/2 < y <= L, default, the
        thesis' y > 0 side) or "first" (0 <= y < L/2).

    Returns
    -------
    ndarray, same shape as ``y``
        C (-). At N = 0 the truncated series shows Gibbs ripples around 0 and 1.
    """
    L = _check_length(length_m)
    if not float(N_rot) >= 0.0:
        raise ValueError(f"N_rot must be >= 0, got {N_rot!r}")
    if not float(D) >= 0.0:
        raise ValueError(f"D must be >= 0 m^2/rev, got {D!r}")
    tau = float(D) * float(N_rot) / L**2
    return _series(_centred(y, L, colour1_half), tau, L, n_terms)


def fit_dispersion(centres_from_end, C, N_rot, length_m, n_terms=9, colour1_half="second",
                   slice_width_m=None) -> float:
    """Least-squares fit of the dispersion coefficient D >= 0 (m^2/rev) to Eq. 10.

    One profile: ``centres_from_end`` and ``C`` of shape (n,) and a scalar ``N_rot``.
    Several profiles fitted jointly (one D): ``N_rot`` a sequence of K values and
    ``centres_from_end``, ``C`` sequences of K arrays (or arrays of shape (K, n)); the profile
    lengths may differ. ``nan`` entries of C (empty slices) are ignored.

    Parameters
    ----------
    centres_from_end : array_like, shape (n,) or K x (n_k,)
        Slice centres as distance from the end plate in m (``centres - y0`` of
        :func:`axial_profile`).
    C : array_like, shape (n,) or K x (n_k,)
        Measured fraction of colour 1 (-).
    N_rot : float or array_like, shape (K,)
        Rotations at which each profile was taken (-).
    length_m : float
        Drum length L in m.
    n_terms : int
        Series terms (thesis: 9).
    colour1_half : {"second", "first"}
        Initial half of colour 1, as in :func:`hogg_profile`.
    slice_width_m : float, optional
        If given (m), compare slice averages of the model over this width instead of point
        values at the centres (matches particle counts per slice more closely).

    Returns
    -------
    float
        D in m^2/rev. The start value comes from a log-spaced scan of ``D N_max / L^2`` over
        [1e-7, 10] (plus 0), refined by ``scipy.optimize.least_squares`` with the bound D >= 0.
        A profile that is already flat (fully mixed) does not determine D; the value returned
        then is merely large and should not be trusted.
    """
    L = _check_length(length_m)
    if np.ndim(N_rot) == 0:
        profiles = [(centres_from_end, C, N_rot)]
    else:
        if not (len(centres_from_end) == len(C) == len(N_rot)):
            raise ValueError("for a joint fit, centres_from_end, C and N_rot need the same length K")
        profiles = list(zip(centres_from_end, C, N_rot))
    ys, cs, ns = [], [], []
    for s, c, n in profiles:
        s = np.asarray(s, dtype=np.float64).reshape(-1)
        c = np.asarray(c, dtype=np.float64).reshape(-1)
        if s.shape != c.shape:
            raise ValueError(f"centres and C differ in shape: {s.shape} vs {c.shape}")
        if not float(n) >= 0.0:
            raise ValueError(f"N_rot must be >= 0, got {n!r}")
        ok = np.isfinite(c)
        ys.append(_centred(s[ok], L, colour1_half))
        cs.append(c[ok])
        ns.append(np.full(np.count_nonzero(ok), float(n)))
    yc, c_obs, n_obs = np.concatenate(ys), np.concatenate(cs), np.concatenate(ns)
    if c_obs.size == 0:
        raise ValueError("no finite concentration values to fit")
    n_ref = n_obs.max()
    if not n_ref > 0.0:
        raise ValueError("D is not identifiable from profiles at N_rot = 0 only")

    if int(n_terms) < 1:
        raise ValueError(f"n_terms must be >= 1, got {n_terms}")
    width = None if slice_width_m is None else float(slice_width_m)

    # Fit u = D * n_ref / L^2 (dimensionless, order 1e-3..1) for good conditioning.
    def resid(u):
        return _series(yc, float(u[0]) * n_obs / n_ref, L, n_terms, width=width) - c_obs

    grid = np.concatenate([[0.0], np.logspace(-7, 1, 161)])
    cost = [np.sum(resid([u]) ** 2) for u in grid]
    u0 = grid[int(np.argmin(cost))]
    sol = least_squares(resid, x0=[max(u0, 1e-9)], bounds=([0.0], [np.inf]),
                        x_scale=[max(u0, 1e-6)], xtol=1e-12, ftol=1e-12, gtol=1e-12)
    u = float(sol.x[0]) if 2.0 * sol.cost <= min(cost) else u0
    return u * L**2 / n_ref


def dispersion_by_rotation(profiles, length_m, slice_width_m=None, tol=None) -> dict:
    """D (m^2/rev) fitted to the single profile at each whole rotation, as the thesis reads it
    (one fit after 5 and one after 7 rotations, Table 3.I), where the joint fit of
    :func:`fit_dispersion` weighs every profile of the run at once.

    ``profiles``: (N_rot, slice centres in drum-centred coordinates (m), C) in the order taken
    (as ``RunAnalysis.profiles``); rotation k >= 1 takes the profile nearest to it when that is
    within ``tol`` rotations (default: a quarter of the median spacing of the profiles, since
    sample times are whole steps and drift off the whole rotations by up to half a step per
    sample). Returns {k: D_k} (int keys, ascending); rotations without such a profile are left
    out (a run sampled every 0.07 rotation has none near 5: sample at a divisor of the rotation).
    """
    L = _check_length(length_m)
    ns = np.array([float(n) for n, _c, _C in profiles])
    if ns.size == 0:
        return {}
    if tol is None:
        gaps = np.diff(np.sort(ns))
        gaps = gaps[gaps > 0]
        tol = 0.25 * float(np.median(gaps)) if gaps.size else 1e-3
    out = {}
    for k in range(1, int(np.floor(ns.max() + tol)) + 1):
        i = int(np.argmin(np.abs(ns - k)))
        if abs(ns[i] - k) <= tol:
            _n, c, C = profiles[i]
            out[k] = fit_dispersion(np.asarray(c, float) + L / 2, C, float(ns[i]), L, slice_width_m=slice_width_m)
    return out


def axial_entropy(C, weights=None) -> float:
    """Entropy of mixing over axial slices from their colour-1 fractions (-).

    ``S = sum_i w_i h(C_i) / sum_i w_i / h(Cbar)``, ``h(x) = x ln x + (1-x) ln(1-x)``,
    ``Cbar`` the weighted mean of C. C is clipped to [0, 1] (the truncated series can
    overshoot); ``nan`` slices are skipped.

    Parameters
    ----------
    C : array_like, shape (n_slices,)
        Fraction of colour 1 per slice (-).
    weights : array_like, shape (n_slices,), optional
        Particles per slice; default equal weights.

    Returns
    -------
    float
        S, or ``nan`` if the mean composition holds one colour only.
    """
    C = np.asarray(C, dtype=np.float64).reshape(-1)
    w = np.ones_like(C) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != C.shape:
        raise ValueError(f"weights must have shape {C.shape}, got {w.shape}")
    ok = np.isfinite(C) & (w > 0)
    if not np.any(ok):
        return float("nan")
    C, w = np.clip(C[ok], 0.0, 1.0), w[ok]
    s0 = float(_two_fraction(np.sum(w * C) / np.sum(w)))
    if s0 == 0.0:
        return float("nan")
    return float(np.sum(w * _two_fraction(C)) / np.sum(w) / s0)


def rotations_to_mixed(D, length_m, threshold=MIXED_ENTROPY, n_slices=DEFAULT_N_SLICES, n_terms=9) -> float:
    """Rotations for the predicted axial profile to reach an axial entropy of ``threshold``.

    The profile of Eq. 10 is averaged exactly over ``n_slices`` equal slices, the axial entropy
    (:func:`axial_entropy`, equal weights) is evaluated, and the first crossing in N is found by a
    log-spaced scan followed by Brent's method. Because the model depends on ``D N / L^2`` only,
    the result scales as ``L^2 / D``.

    Parameters
    ----------
    D : float
        Dispersion coefficient in m^2/rev, > 0.
    length_m : float
        Drum length L in m.
    threshold : float
        Entropy defining complete mixing, in (0, 1) (thesis: 0.9).
    n_slices : int
        Axial slices for the entropy; default :data:`DEFAULT_N_SLICES` = 10 (2 cm sections of
        the 0.2 m drum of ch. 3). The count converges slowly upward with n_slices.
    n_terms : int
        Series terms (thesis: 9).

    Returns
    -------
    float
        N in rotations (0.0 if the initial profile already qualifies).
    """
    L = _check_length(length_m)
    if not float(D) > 0.0:
        raise ValueError(f"D must be > 0 m^2/rev, got {D!r}")
    if not 0.0 < float(threshold) < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold!r}")
    n_slices = int(n_slices)
    if n_slices < 1:
        raise ValueError(f"n_slices must be >= 1, got {n_slices}")
    width = L / n_slices
    yc = -0.5 * L + (np.arange(n_slices) + 0.5) * width

    def excess(tau):
        return axial_entropy(_series(yc, tau, L, n_terms, width=width)) - threshold

    if excess(0.0) >= 0.0:
        return 0.0
    taus = np.logspace(-6, 2, 321)
    vals = np.array([excess(t) for t in taus])
    hit = np.flatnonzero(vals >= 0.0)
    if hit.size == 0:  # pragma: no cover - S -> 1 as tau grows, so tau = 100 always qualifies
        raise RuntimeError("axial entropy did not reach the threshold")
    i = int(hit[0])
    lo = 0.0 if i == 0 else taus[i - 1]
    tau = brentq(excess, lo, taus[i], xtol=1e-14, rtol=1e-12)
    return float(tau * L**2 / float(D))
