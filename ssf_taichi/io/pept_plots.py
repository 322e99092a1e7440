"""Plots and numbers of the PEPT-style analysis (analysis/pept.py) from a stored trajectory.

Contract: `pept_report(traj, out_dir, omega=None, tracers=None, top_thickness_m=None)` reads a
Trajectory with velocities (trajectory.h5 of a helix_mixer run, or trajectory.npz of an older
one; omega, tracers and the top region come from its meta unless given) block by block
(analysis.pept.analyse_blocks: never the whole file in memory), writes into out_dir/plots:
  pept_speed_histogram.png   speed histograms 0-50 mm/s (whole bed, top region; Fig. 4.7),
  pept_radial_velocity.png   (v_rho, v_z) vectors on 7 x 7 mm cells, mirrored about the axis
                             (Fig. 4.8), coloured by speed,
  pept_occupancy.png         side-view occupancy (fraction of samples, x-z projection),
  pept_tracer_traces.png     x, y, z of the tracers against time (Fig. 4.5),
  pept_tracer_paths.png      the tracers' paths in side and top view (Fig. 4.6),
and returns the numbers of `analysis.pept.summary` plus the histogram (pept.json beside it).
`python -m ssf_taichi pept RUN_DIR` reruns it on RUN_DIR/trajectory.h5 (or .npz) without the DEM.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..analysis import pept
from ..errors import SSFInputError


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, ax, path, xlabel, ylabel, title, legend=False, equal=False):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if equal:
        ax.set_aspect("equal")
    if legend:
        ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    fig.clf()


def pept_report(traj, out_dir, omega: float | None = None, tracers=None, top_thickness_m: float | None = None,
                rotations=None) -> dict:
    """The PEPT-style report (plots and pept.json in out_dir) of a stored trajectory;
    `rotations` (from, to): only the frames between those blade rotations."""
    if traj.v is None:
        raise SSFInputError("the trajectory holds no velocities: record it with velocities "
                            "(helix_mixer --set store_every=S)")
    meta = traj.meta or {}
    omega = meta.get("omega_rad_s", 0.0) if omega is None else omega
    t_range = None
    if rotations is not None:
        r0, r1 = (float(r) for r in rotations)
        if not omega:
            raise SSFInputError("--rotations needs a turning blade; the trajectory's omega is 0")
        if not (0.0 <= r0 < r1):
            raise SSFInputError(f"--rotations {r0:g} {r1:g}: allowed 0 <= FROM < TO (blade rotations)")
        period = 2 * np.pi / abs(omega)
        t_range = (r0 * period, r1 * period)
        first, stop = traj.frame_range(t_range)
        if stop - first < 2:
            have = traj.times_s[-1] / period if traj.n_frames else 0.0
            raise SSFInputError(f"--rotations {r0:g} {r1:g} holds {max(stop - first, 0)} stored frames; "
                                f"allowed: a window with 2 or more (the trajectory spans 0-{have:.3g} rotations)")
    tracers = list(meta.get("tracers", [0]) if tracers is None else tracers)
    top = meta.get("top_thickness_m", 0.02) if top_thickness_m is None else top_thickness_m
    out = Path(out_dir)
    pdir = out / "plots"
    pdir.mkdir(parents=True, exist_ok=True)
    an = pept.analyse_blocks(traj, omega, tracers, top, t_range=t_range)
    res = an["summary"]
    if rotations is not None:
        res["rotations_window"] = [r0, r1]
    t, xt = an["t"], an["tracer_x"]              # (F,), (F, K, 3): the tracers only
    edges, pct = an["hist"]
    _e, pct_top = an["hist_top"] if an["any_top"] else (edges, np.zeros(len(edges) - 1))
    res["speed_histogram_pct"] = pct.tolist()
    res["speed_histogram_top_pct"] = pct_top.tolist()
    res["speed_bin_edges_mm_s"] = edges.tolist()
    plt = _plt()
    c = 0.5 * (edges[1:] + edges[:-1])
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.plot(c, pct, "-", label=f"whole bed (mean {res['mean_speed_mm_s']:.3g} mm/s)")
    if an["any_top"]:
        ax.plot(c, pct_top, "--", label=f"top {top * 1e3:.0f} mm (mean {res['mean_speed_top_mm_s']:.3g} mm/s)")
    ax.grid(alpha=0.3)
    _save(fig, ax, pdir / "pept_speed_histogram.png", "speed (mm/s)", "samples per 1 mm/s bin (%)",
          "speed histogram (cf. thesis Fig. 4.7)", legend=True)
    plt.close(fig)
    m = an["radial"]
    rc = 0.5 * (m["rho_edges"][1:] + m["rho_edges"][:-1])
    zc = 0.5 * (m["z_edges"][1:] + m["z_edges"][:-1])
    R, Z = np.meshgrid(rc, zc, indexing="ij")
    ok = m["count"] > 0
    fig, ax = plt.subplots(figsize=(6, 5))
    sp = np.hypot(m["v_rho"], m["v_z"]) * 1e3
    for sgn in (1, -1):
        q = ax.quiver(sgn * R[ok] * 1e3, Z[ok] * 1e3, sgn * m["v_rho"][ok], m["v_z"][ok], sp[ok],
                      cmap="viridis", angles="xy", pivot="mid")
    fig.colorbar(q, ax=ax, label="speed in the (rho, z) plane (mm/s)")
    _save(fig, ax, pdir / "pept_radial_velocity.png", "radius, mirrored (mm)", "z (mm)",
          "radial velocity map, 7 x 7 mm cells (cf. thesis Fig. 4.8)", equal=True)
    plt.close(fig)
    occ = an["occupancy"]
    side = occ["fraction"].sum(axis=1)
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    e = occ["edges"]
    im = ax.pcolormesh(e[0] * 1e3, e[2] * 1e3, side.T, cmap="magma", shading="flat")
    fig.colorbar(im, ax=ax, label="fraction of samples (-)")
    _save(fig, ax, pdir / "pept_occupancy.png", "x (mm)", "z (mm)",
          "occupancy, side view (7 mm cells summed over y)", equal=True)
    plt.close(fig)
    fig, axs = plt.subplots(3, 1, figsize=(6, 6), sharex=True)
    for i, k in enumerate(tracers):
        for a, comp, lab in zip(axs, range(3), "xyz"):
            a.plot(t, xt[:, i, comp] * 1e3, lw=0.8, label=f"grain {k}")
            a.set_ylabel(f"{lab} (mm)")
    axs[0].legend(fontsize=7)
    axs[-1].set_xlabel("time (s)")
    axs[0].set_title(f"tracer traces (cf. Fig. 4.5); blade period {res['blade_period_s'] or float('nan'):.3g} s, "
                     f"tracer z period {res['tracer_z_period_s'] or float('nan'):.3g} s "
                     f"({res.get('tracer_z_fast_period_s') or float('nan'):.3g} s below 4 blade periods)", fontsize=9)
    fig.tight_layout()
    fig.savefig(pdir / "pept_tracer_traces.png", dpi=110)
    plt.close(fig)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 4.5))
    for i, _k in enumerate(tracers):
        a1.plot(xt[:, i, 0] * 1e3, xt[:, i, 2] * 1e3, lw=0.7)
        a2.plot(xt[:, i, 0] * 1e3, xt[:, i, 1] * 1e3, lw=0.7)
    for a, yl, title in ((a1, "z (mm)", "side view"), (a2, "y (mm)", "top view")):
        a.set_xlabel("x (mm)")
        a.set_ylabel(yl)
        a.set_aspect("equal")
        a.set_title(f"tracer paths, {title} (cf. Fig. 4.6)", fontsize=9)
    fig.tight_layout()
    fig.savefig(pdir / "pept_tracer_paths.png", dpi=110)
    plt.close(fig)
    (out / "pept.json").write_text(json.dumps(res, indent=1))
    return res
