"""Bed geometry and operating numbers of a partly filled rotating drum (thesis ch. 2, Appendix;
docs/model.md section 3.3).

Contract
--------
Pure functions of scalars; no state. The bed is a circular segment of a drum of radius r (m)
with a flat top surface, cut off by the central angle theta (rad):

    (A1)  eps = (theta - sin theta) / (2 pi)                fill level (volume fraction, -)
    (A2)  A_top = 2 r sin(theta/2) L                        top surface of the bed
    (A3)  V_bed = eps pi r^2 L
    (A4)  R_b = A_top / V_bed = (4/r) sin(theta/2) / (theta - sin theta)   in 1/m

The thesis states the appendix for eps < 0.5; :func:`top_area_volume_ratio` keeps that limit.
:func:`fill_angle` and :func:`bed_height` work for any eps in (0, 1).
"""

from __future__ import annotations

import math

from scipy.optimize import brentq

from ..constants import GRAVITY

__all__ = ["fill_angle", "top_area_volume_ratio", "froude", "bed_height"]


def _theta_minus_sin(theta: float) -> float:
    """theta - sin(theta) without cancellation for small theta (rad)."""
    if theta < 1e-2:
        t2 = theta * theta
        return theta * t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0))
    return theta - math.sin(theta)


def _check_fill_level(eps) -> float:
    try:
        e = float(eps)
    except (TypeError, ValueError):
        raise ValueError(f"fill_level eps must be a number in the open interval (0, 1), got {eps!r}")
    if not (0.0 < e < 1.0):
        raise ValueError(f"fill_level eps must be in the open interval (0, 1), got {eps!r}")
    return e


def _check_radius(radius_m) -> float:
    r = float(radius_m)
    if not (r > 0.0 and math.isfinite(r)):
        raise ValueError(f"radius_m must be a finite value > 0 m, got {radius_m!r}")
    return r


def fill_angle(eps) -> float:
    """Central angle theta (rad) of the bed segment for fill level ``eps`` (Eq. A1).

    Solves ``(theta - sin theta) / (2 pi) = eps`` on [0, 2 pi] with Brent's method; the left
    side increases monotonically (derivative (1 - cos theta)/(2 pi) >= 0), so the root is unique.

    Parameters
    ----------
    eps : float
        Fill level, volume fraction of the drum occupied by the bed, in the open interval (0, 1)
        (values >= 0.5 give theta > pi).

    Returns
    -------
    float
        theta in (0, 2 pi) rad.
    """
    e = _check_fill_level(eps)
    target = 2.0 * math.pi * e
    f = lambda t: _theta_minus_sin(t) - target  # noqa: E731
    return float(brentq(f, 0.0, 2.0 * math.pi, xtol=1e-15, rtol=1e-15, maxiter=200))


def top_area_volume_ratio(radius_m, eps) -> float:
    """Top surface / bed volume ratio R_b in 1/m (Eq. A4).

    Parameters
    ----------
    radius_m : float
        Drum radius r in m (> 0).
    eps : float
        Fill level in (0, 0.5); the thesis derives A4 for eps < 0.5 and larger values raise.

    Returns
    -------
    float
        ``(4/r) sin(theta/2) / (theta - sin theta)`` in 1/m.
    """
    r = _check_radius(radius_m)
    e = _check_fill_level(eps)
    if e >= 0.5:
        raise ValueError(f"top_area_volume_ratio: formula valid for fill_level < 0.5 (Eq. A4), got {eps!r}")
    theta = fill_angle(e)
    return 4.0 / r * math.sin(theta / 2.0) / _theta_minus_sin(theta)


def froude(omega_rad_s, radius_m, g=GRAVITY) -> float:
    """Froude number ``Fr = omega^2 R / g`` (-) (thesis ch. 3; docs/model.md section 3.3).

    Parameters
    ----------
    omega_rad_s : float
        Drum angular velocity in rad/s (sign ignored).
    radius_m : float
        Drum radius in m (> 0).
    g : float
        Gravitational acceleration in m/s^2 (> 0); default ``constants.GRAVITY`` = 9.81.
    """
    r = _check_radius(radius_m)
    if not g > 0:
        raise ValueError(f"g must be > 0 m/s^2, got {g!r}")
    return float(omega_rad_s) ** 2 * r / float(g)


def bed_height(radius_m, eps) -> float:
    """Depth of the bed at the drum centre line, ``r (1 - cos(theta/2))``, in m.

    Parameters
    ----------
    radius_m : float
        Drum radius in m (> 0).
    eps : float
        Fill level in (0, 1); eps = 0.5 gives r, eps > 0.5 gives more than r.
    """
    r = _check_radius(radius_m)
    return r * (1.0 - math.cos(fill_angle(eps) / 2.0))
