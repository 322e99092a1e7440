"""How far a 3D drum's bed turns with the drum, from one snapshot of positions and velocities
(docs/model.md section 3.5).

Contract
--------
`rate_profile(x, v, omega_rad_s, radius_m, d_m, bands_d=(0, 1, 3, 6, 10, 15, 25), select=None)`:
x, v (N, 3) grain centres (m) and velocities (m/s) in the drum frame (axis y through the
origin), the drum turning at omega (rad/s) of either sign. Each grain's angular rate about the
axis in units of the drum's, q = ((r x v) . e_y) / (omega |r_xz|^2) (+1: turning with the drum
as a solid body; < -0.5: carried back down the slope, the flowing layer as in `flowing_layer`).
Returns one dict per band of distance from the mantle, [bands_d[k], bands_d[k+1]) grain
diameters, over the grains in the boolean mask `select` (all by default): lo_d, hi_d, n,
median_q, flowing (share with q < -0.5), solid (share with 0.8 < q < 1.2).
Pure numpy.
*Why:* the thesis saw "a solid body rotation of the bed ... except for the top layer of the
bed, where discrete avalanches of grains occurred"; a bed that lags the drum below its surface
passes its grains through the flowing layer, where axial mixing happens, less often per drum
rotation.
"""

from __future__ import annotations

import numpy as np


def rate_profile(x, v, omega_rad_s: float, radius_m: float, d_m: float,
                 bands_d=(0, 1, 3, 6, 10, 15, 25), select=None) -> list[dict]:
    """Median angular rate of the grains (in units of the drum's) per band of distance from the
    mantle (see module docstring)."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    r2 = x[:, 0] ** 2 + x[:, 2] ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        q = (x[:, 2] * v[:, 0] - x[:, 0] * v[:, 2]) / (r2 * omega_rad_s)
    depth = (radius_m - np.sqrt(r2)) / d_m
    sel = np.ones(len(x), bool) if select is None else np.asarray(select, bool)
    out = []
    for lo, hi in zip(bands_d[:-1], bands_d[1:]):
        m = sel & (depth >= lo) & (depth < hi) & np.isfinite(q)
        qm = q[m]
        out.append(dict(lo_d=lo, hi_d=hi, n=int(m.sum()),
                        median_q=float(np.median(qm)) if len(qm) else float("nan"),
                        flowing=float(np.mean(qm < -0.5)) if len(qm) else float("nan"),
                        solid=float(np.mean((qm > 0.8) & (qm < 1.2))) if len(qm) else float("nan")))
    return out
