"""Plots of a two-phase run (thesis Figs. 7.4-7.6): O2 uptake, temperatures, outlet air, and
maps of gas and grain temperature, moisture and biomass at the snapshot hours.

Contract: `write_plots(module, run_dir)` writes plots/o2_uptake.png, plots/temperatures.png,
plots/outlet.png (when there is a gas phase), plots/maps.png and snapshots.npz (when snapshots
were taken) into run_dir; returns the paths written.
"""
from pathlib import Path

import numpy as np

from ..modules.history import ZERO_C_K


def write_plots(m, run_dir, movie: str = "mp4") -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = Path(run_dir) / "plots"
    d.mkdir(parents=True, exist_ok=True)
    rows = m.series
    if len(rows) < 2:
        return []
    t = np.array([r["t_s"] for r in rows]) / 3600.0
    paths = []

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(t, [r["o2_mol_h"] for r in rows], label="model")
    tt = np.linspace(t[0], t[-1], 200)
    ax.plot(tt, m.optimum_o2_mol_h(tt * 3600.0), "--", label=f"optimum ({m.T_opt_K - ZERO_C_K:g} degC everywhere)")
    ax.plot([40.0], [0.14], "ks", label="thesis: 0.14 mol/h near 40 h")
    ax.set(xlabel="time (h)", ylabel="O2 uptake of the drum (mol/h)", title="oxygen uptake (Fig. 7.4)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, d / "o2_uptake.png"))

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for key, lab in [("T_mean_C", "bed mean"), ("T_max_C", "bed max"), ("T_min_C", "bed min")]:
        ax.plot(t, [r[key] for r in rows], label=lab)
    for name, _pt in m.p.sensors:
        ax.plot(t, [r[f"T_{name}_C"] for r in rows], ":", label=f"sensor {name}")
    if m.p.gas is not None:
        ax.plot(t, [r["T_outlet_C"] for r in rows], "-.", label="outlet air")
    ax.axhline(m.p.T_wall_K - ZERO_C_K, color="0.4", ls="--", lw=1, label="wall")
    ax.axhline(40.0, color="r", ls=":", lw=0.8)
    ax.set(xlabel="time (h)", ylabel="temperature (degC)", title="bed temperatures (Fig. 7.5)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, d / "temperatures.png"))

    if m.p.gas is not None:
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        ax.plot(t, [r["rh_outlet"] for r in rows], label="outlet relative humidity")
        ax.plot(t, [r["moisture"] for r in rows], label="bed moisture X_w/C_s (kg/kg DM)")
        ax.plot(t, [r["aw_mean"] for r in rows], label="mean water activity")
        ax.set(xlabel="time (h)", ylabel="-", title="outlet air and bed water")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        paths.append(_save(fig, d / "outlet.png"))

    if m.snapshots:
        paths.append(_maps(m, d / "maps.png", plt))
        arrays = {}
        for s in m.snapshots:
            for k, v in s.items():
                if k != "hour":
                    arrays[f"h{s['hour']:g}_{k}"] = np.asarray(v)
        np.savez_compressed(Path(run_dir) / "snapshots.npz", hours=np.array([s["hour"] for s in m.snapshots]),
                            x=m.x, radius=m.r, **arrays)
        paths.append(Path(run_dir) / "snapshots.npz")
    if m.map_frames and movie != "none":
        paths.append(_maps_movie(m, Path(run_dir), plt, movie))
    return paths


TITLES = {"gas_T_C": "gas T (degC)", "T_C": "grain T (degC)", "moisture": "X_w/C_s (kg/kg)",
          "X_mg": "biomass (mg/grain)"}


def _columns(m):
    return (["gas_T_C"] if m.p.gas is not None else []) + ["T_C", "moisture", "X_mg"]


def _limits(snaps, cols):
    lim = {}
    for k in cols:
        vals = np.concatenate([np.ravel(s[k])[np.isfinite(np.ravel(s[k]))] for s in snaps])
        lim[k] = (float(vals.min()), float(max(vals.max(), vals.min() + 1e-9)))
    return lim


def _maps(m, path, plt, snaps=None, lim=None):
    """One row per snapshot: gas T, grain T, moisture, biomass (shared colour limits)."""
    snaps = m.snapshots if snaps is None else snaps
    cols = _columns(m)
    fig, axes = plt.subplots(len(snaps), len(cols), figsize=(3.0 * len(cols), 2.3 * len(snaps)), squeeze=False)
    lim = lim or _limits(snaps, cols)
    R = m.p.drum_radius_m
    zmax = float(m.x[:, 1].max() + m.d_p)
    for r, s in enumerate(snaps):
        for c, k in enumerate(cols):
            ax = axes[r, c]
            if k == "gas_T_C":
                im = ax.imshow(s[k].T, origin="lower", extent=(-R, R, -R, R), cmap="inferno",
                               vmin=lim[k][0], vmax=lim[k][1])
            else:
                im = ax.scatter(m.x[:, 0], m.x[:, 1], c=s[k], s=4, cmap="viridis" if k != "T_C" else "inferno",
                                vmin=lim[k][0], vmax=lim[k][1])
            ax.add_patch(plt.Circle((0, 0), R, fill=False, lw=0.5))
            ax.set(xlim=(-R, R), ylim=(-R, min(R, zmax + 0.02)), aspect="equal", xticks=[], yticks=[])
            if r == 0:
                ax.set_title(TITLES[k], fontsize=9)
            if c == 0:
                ax.set_ylabel(f"{s['hour']:g} h")
            fig.colorbar(im, ax=ax, shrink=0.7)
    fig.suptitle("gas and grain fields (Fig. 7.6 style)" if len(snaps) > 1 else f"t = {snaps[0]['hour']:.1f} h")
    return _save(fig, path)


def _maps_movie(m, run_dir, plt, movie):
    """The maps every maps_every_h hours as frames (maps/frames/*.png) and a movie."""
    import imageio.v2 as imageio
    from ..io.movie import FrameWriter
    lim = _limits(m.map_frames, _columns(m))
    tmp = run_dir / "maps" / "_frame.png"
    tmp.parent.mkdir(parents=True, exist_ok=True)
    w = FrameWriter(run_dir / "maps", movie=movie, fps=6)
    try:
        for snap in m.map_frames:
            _maps(m, tmp, plt, snaps=[snap], lim=lim)
            w.write(np.asarray(imageio.imread(tmp))[..., :3])
    finally:
        path = w.close()
        tmp.unlink(missing_ok=True)
    return path


def _save(fig, path):
    import matplotlib.pyplot as plt
    from ..io.plots import _save as save_png
    save_png(fig, path)
    plt.close(fig)
    return path
