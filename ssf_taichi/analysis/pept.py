"""PEPT-style flow analysis of the helical mixer (thesis ch. 4, docs/model.md section 9.2).

Pure numpy, on stored trajectories (positions x (F, N, 3) m and velocities v (F, N, 3) m/s at
times t (F,) s; z is the mixer axis), so it can be rerun without the DEM:
  `speed_histogram(v)`       percentage of speed samples per 1 mm/s bin over 0-50 mm/s (of all
                             samples, as the thesis counted PEPT speeds),
  `radial_velocity_map(x, v)` mean radial and vertical velocity (v_rho, v_z) on 7 x 7 mm cells of
                             the (rho, z) plane, with sample counts (plotted mirrored about
                             the axis),
  `occupancy(x, cell, lo, hi)` fraction of samples per cubic cell,
  `dominant_frequency(t, s, f_min)` the frequency (Hz) of the highest peak of the spectrum of
                             a signal above f_min (mean removed, Hann window, peak refined by
                             a parabola); `tracer_z` the tracers' dominant z frequencies, of
                             the whole spectrum and of periods under FAST_PERIODS blade periods,
  `top_region(x, thickness)` samples within `thickness` of the local bed surface (the highest
                             grain within the same 7 mm rho cell of the frame).
  `analyse_blocks(traj, omega, tracers, top)` all of the above (and `summary`) accumulated over
                             blocks of frames of a Trajectory, so a trajectory file read lazily
                             is never held in memory whole.
"""
from __future__ import annotations

import numpy as np

BIN_MM_S = 1.0
MAX_MM_S = 50.0
CELL_M = 7e-3


def speeds_mm_s(v) -> np.ndarray:
    return 1e3 * np.linalg.norm(np.asarray(v, float), axis=-1)


def speed_histogram(v, bin_mm_s: float = BIN_MM_S, max_mm_s: float = MAX_MM_S):
    """(bin edges mm/s, percentage of all samples in each bin)."""
    s = speeds_mm_s(v).ravel()
    edges = np.arange(0.0, max_mm_s + 0.5 * bin_mm_s, bin_mm_s)
    counts, _ = np.histogram(s, edges)
    return edges, 100.0 * counts / max(len(s), 1)


def cylindrical(x, v):
    """(rho, z, v_rho, v_theta, v_z) of positions and velocities about the z axis."""
    x = np.asarray(x, float)
    v = np.asarray(v, float)
    rho = np.hypot(x[..., 0], x[..., 1])
    safe = np.where(rho > 0, rho, 1.0)
    er = np.stack([x[..., 0] / safe, x[..., 1] / safe], -1)
    vr = v[..., 0] * er[..., 0] + v[..., 1] * er[..., 1]
    vt = -v[..., 0] * er[..., 1] + v[..., 1] * er[..., 0]
    return rho, x[..., 2], vr, vt, v[..., 2]


def radial_velocity_map(x, v, cell: float = CELL_M, rho_max: float | None = None, z_range=None):
    """dict(rho_edges, z_edges, v_rho (R, Z), v_z (R, Z), count (R, Z)) m and m/s; cells
    without samples hold NaN."""
    rho, z, vr, _vt, vz = cylindrical(x, v)
    rho, z, vr, vz = (a.ravel() for a in (rho, z, vr, vz))
    rho_max = rho.max() + 1e-12 if rho_max is None else rho_max
    z0, z1 = (z.min(), z.max() + 1e-12) if z_range is None else z_range
    re = np.arange(0.0, rho_max + cell, cell)
    ze = np.arange(z0, z1 + cell, cell)
    cnt, _, _ = np.histogram2d(rho, z, [re, ze])
    sr, _, _ = np.histogram2d(rho, z, [re, ze], weights=vr)
    sz, _, _ = np.histogram2d(rho, z, [re, ze], weights=vz)
    with np.errstate(invalid="ignore", divide="ignore"):
        return dict(rho_edges=re, z_edges=ze, v_rho=np.where(cnt > 0, sr / cnt, np.nan),
                    v_z=np.where(cnt > 0, sz / cnt, np.nan), count=cnt)


def occupancy(x, cell: float, lo, hi) -> dict:
    """dict(edges (3 arrays), fraction (I, J, K)) of samples per cubic cell of edge `cell` m."""
    x = np.asarray(x, float).reshape(-1, 3)
    edges = [np.arange(l, h + cell, cell) for l, h in zip(lo, hi)]
    h, _ = np.histogramdd(x, edges)
    return dict(edges=edges, fraction=h / max(len(x), 1))


def dominant_frequency(t, s, f_min: float = 0.0) -> float:
    """Frequency (Hz) of the highest spectral peak of s(t) (uniform t), mean removed; with
    f_min > 0 only peaks above f_min count (nan if the spectrum has none there)."""
    t = np.asarray(t, float)
    s = np.asarray(s, float)
    if len(t) < 8:
        return float("nan")
    dt = float(np.median(np.diff(t)))
    y = (s - s.mean()) * np.hanning(len(s))
    P = np.abs(np.fft.rfft(y)) ** 2
    f = np.fft.rfftfreq(len(s), dt)
    above = np.nonzero(f[1:] > f_min)[0] + 1
    if not len(above):
        return float("nan")
    k = int(above[np.argmax(P[above])])
    if 1 <= k < len(P) - 1:
        a, b, c = np.log(P[k - 1] + 1e-300), np.log(P[k] + 1e-300), np.log(P[k + 1] + 1e-300)
        den = a - 2 * b + c
        if den < 0:
            return float(f[k] + 0.5 * (a - c) / den * (f[1] - f[0]))
    return float(f[k])


def top_region(x, thickness: float, cell: float = CELL_M) -> np.ndarray:
    """Mask (F, N) of samples within `thickness` (m) below the local bed surface: the highest
    grain of the same rho cell in the same frame."""
    x = np.asarray(x, float)
    if x.ndim == 2:
        x = x[None]
    rho = np.hypot(x[..., 0], x[..., 1])
    idx = np.floor(rho / cell).astype(int)
    out = np.zeros(rho.shape, bool)
    for f in range(x.shape[0]):
        top = np.full(idx[f].max() + 1, -np.inf)
        np.maximum.at(top, idx[f], x[f, :, 2])
        out[f] = x[f, :, 2] >= top[idx[f]] - thickness
    return out


#: the tracers' z oscillation is also looked for among periods shorter than this many blade
#: periods: over a long run the slow circulation of a grain through the bed (minutes) carries
#: the highest peak of the spectrum, and the blade-period oscillation rides on it
FAST_PERIODS = 4.0


def tracer_z(t, z_traces, omega: float) -> dict:
    """The tracers' dominant z frequencies (Hz) and median period (s), of the whole spectrum and
    of periods shorter than FAST_PERIODS blade periods, with the blade's frequency and period."""
    f_blade = abs(omega) / (2 * np.pi) if omega else float("nan")
    out = dict(blade_frequency_Hz=f_blade, blade_period_s=(1.0 / f_blade if f_blade > 0 else None))
    f_fast = f_blade / FAST_PERIODS if f_blade > 0 else 0.0
    for key, f_min in (("", 0.0), ("_fast", f_fast)):
        freqs = [dominant_frequency(t, z, f_min) for z in z_traces]
        fin = [q for q in freqs if np.isfinite(q)]
        f_med = float(np.median(fin)) if fin else float("nan")
        out.update({f"tracer_z{key}_frequency_Hz": [float(q) for q in freqs],
                    f"tracer_z{key}_frequency_median_Hz": f_med,
                    f"tracer_z{key}_period_s": (1.0 / f_med if f_med > 0 else None)})
    return out


def summary(t, x, v, omega: float, tracers, top_thickness: float, top=None) -> dict:
    """Numbers of the PEPT analysis: mean speeds (mm/s) of the whole bed and of the top region,
    the tracers' dominant z frequency (Hz) and period (s) next to the blade's. `top`: the
    `top_region(x, top_thickness)` mask when the caller has it already."""
    s = speeds_mm_s(v)
    top = top_region(x, top_thickness) if top is None else top
    out = dict(mean_speed_mm_s=float(s.mean()), mean_speed_top_mm_s=float(s[top].mean()) if top.any() else None,
               mean_speed_interior_mm_s=float(s[~top].mean()) if (~top).any() else None,
               top_region_thickness_m=top_thickness)
    out.update(tracer_z(t, [np.asarray(x)[:, k, 2] for k in tracers], omega))
    out.update(samples=int(s.size), frames=int(len(t)), duration_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0)
    return out


def analyse_blocks(traj, omega: float, tracers, top_thickness: float, max_bytes: int | None = None,
                   t_range=None) -> dict:
    """Everything the PEPT report needs, read block by block from a Trajectory (`blocks()`; a
    lazily loaded trajectory file is never held in memory whole), in two passes (extents, then
    sums). Equal to the array functions on all frames up to round-off: `summary` (its dict),
    hist / hist_top (`speed_histogram` of all samples and of the top region: edges, percent),
    radial (`radial_velocity_map` over the data's rho and z extent), occupancy (`occupancy` on
    CELL_M cells over the data's box), and the tracers' positions t (F,), tracer_x (F, K, 3).
    `t_range` (t0, t1) in s: only the frames in that window (Trajectory.frame_range). The
    summary adds mean_displacement_speed(_top, _interior)_mm_s: the displacement between
    consecutive stored frames over their interval (PEPT's read-out: a tracked position, not the
    instantaneous velocity, which also carries the grains' rattle in their contacts), the
    region by the earlier frame of each pair."""
    tracers = list(tracers)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    rho_max = 0.0
    for _a, _b, _t, x, _v in traj.blocks(max_bytes, velocities=False, t_range=t_range):
        p = x.reshape(-1, 3)
        lo, hi = np.minimum(lo, p.min(0)), np.maximum(hi, p.max(0))
        rho_max = max(rho_max, float(np.hypot(p[:, 0], p[:, 1]).max()))
    edges = np.arange(0.0, MAX_MM_S + 0.5 * BIN_MM_S, BIN_MM_S)
    re = np.arange(0.0, rho_max + 1e-12 + CELL_M, CELL_M)
    ze = np.arange(lo[2], hi[2] + 1e-12 + CELL_M, CELL_M)
    oe = [np.arange(l, h + CELL_M, CELL_M) for l, h in zip(lo, hi)]
    cnt_all = np.zeros(len(edges) - 1)
    cnt_top = np.zeros(len(edges) - 1)
    rc = np.zeros((len(re) - 1, len(ze) - 1))
    rsr, rsz = np.zeros_like(rc), np.zeros_like(rc)
    occ = np.zeros([len(e) - 1 for e in oe])
    s_sum = s_top = s_in = 0.0
    n_all = n_top = 0
    d_sum, d_top, d_in, nd_all, nd_top = 0.0, 0.0, 0.0, 0, 0   # displacement speeds
    prev = None    # the last frame of the block before: (t, x, its top mask)
    ts, tr = [], []
    for _a, _b, t, x, v in traj.blocks(max_bytes, t_range=t_range):
        s = speeds_mm_s(v)
        top = top_region(x, top_thickness)
        # PEPT's read-out: the displacement between consecutive stored frames over their interval
        # (instantaneous DEM velocities also carry the grains' rattle in their contacts)
        xs, tt, tops = (x, t, top) if prev is None else (np.concatenate([prev[1][None], x]),
                                                         np.concatenate([[prev[0]], t]),
                                                         np.concatenate([prev[2][None], top]))
        if len(tt) > 1:
            ds = 1e3 * np.linalg.norm(np.diff(xs, axis=0), axis=-1) / np.diff(tt)[:, None]
            tp = tops[:-1]
            d_sum += float(ds.sum())
            d_top += float(ds[tp].sum())
            d_in += float(ds[~tp].sum())
            nd_all += ds.size
            nd_top += int(tp.sum())
        prev = (t[-1], x[-1], top[-1])
        s_sum += float(s.sum())
        n_all += s.size
        s_top += float(s[top].sum())
        s_in += float(s[~top].sum())
        n_top += int(top.sum())
        cnt_all += np.histogram(s.ravel(), edges)[0]
        cnt_top += np.histogram(s[top], edges)[0]
        rho, z, vr, _vt, vz = (a.ravel() for a in cylindrical(x, v))
        rc += np.histogram2d(rho, z, [re, ze])[0]
        rsr += np.histogram2d(rho, z, [re, ze], weights=vr)[0]
        rsz += np.histogram2d(rho, z, [re, ze], weights=vz)[0]
        occ += np.histogramdd(x.reshape(-1, 3), oe)[0]
        ts.append(t)
        tr.append(x[:, tracers, :])
    t = np.concatenate(ts)
    tracer_x = np.concatenate(tr) if tr else np.zeros((0, len(tracers), 3))
    n_in = n_all - n_top
    nd_in = nd_all - nd_top
    summ = dict(mean_speed_mm_s=s_sum / n_all if n_all else float("nan"),
                mean_speed_top_mm_s=s_top / n_top if n_top else None,
                mean_speed_interior_mm_s=s_in / n_in if n_in else None,
                mean_displacement_speed_mm_s=d_sum / nd_all if nd_all else None,
                mean_displacement_speed_top_mm_s=d_top / nd_top if nd_top else None,
                mean_displacement_speed_interior_mm_s=d_in / nd_in if nd_in else None,
                top_region_thickness_m=top_thickness)
    summ.update(tracer_z(t, [tracer_x[:, k, 2] for k in range(len(tracers))], omega))
    summ.update(samples=int(n_all), frames=int(len(t)), duration_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        radial = dict(rho_edges=re, z_edges=ze, v_rho=np.where(rc > 0, rsr / rc, np.nan),
                      v_z=np.where(rc > 0, rsz / rc, np.nan), count=rc)
    return dict(summary=summ, hist=(edges, 100.0 * cnt_all / max(n_all, 1)),
                hist_top=(edges, 100.0 * cnt_top / max(n_top, 1)), any_top=n_top > 0, radial=radial,
                occupancy=dict(edges=oe, fraction=occ / max(n_all, 1)), t=t, tracer_x=tracer_x)
