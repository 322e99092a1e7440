"""Per-run analysis: metric samples, frames, and end-of-run results and plots.

Contract: `RunAnalysis(setup, sim, writer)` only reads simulation state. `sample()` appends one
metrics row (time_s, rotations, entropy, kinetic_energy_J, max_overlap_rel, viscous_share, plus
3D slice entropy, the 2D surface angle when the scene asks for it (analysis "surface") and each
module's metrics); `render()` returns the current frame, readable
on its own (io/render.decorate: scene title, time, rotations, the main metric (entropy; the range
of the coloured field in its unit; moisture range; aggregate count), the view in 3D, a scale bar,
and a colour legend or a colour bar in physical units; the picture is padded by FRAME_PAD_PX so
that the walls are drawn completely);
`finish()` computes the results (mixing time, the entropy a random mixture of the final bed
reaches on the same cells, dispersion fit in 3D, module summaries), writes
the plots and returns the results dict for summary.json.
"""
from __future__ import annotations

import math

import numpy as np

from .analysis import (axial_entropy, axial_profile, dispersion_by_rotation, entropy_3d_slices,
                       entropy_of_mixing, fit_dispersion, mixing_time, random_mixture_entropy, rotations_to_mixed,
                       surface_angle)
from .constants import MIXED_ENTROPY
from .io import plots
from .io.render import GEOMETRY_RGB, decorate, pad_view, render, scalar_colors, tag_colors, view_label

#: colour of the segments a scene overlays (bonds): near black
LINE_RGB = (0.1, 0.1, 0.1)
#: white margin around the scene's view box in frames, px
FRAME_PAD_PX = 8
#: particle fields -> (what, unit) for colour bars and ranges
FIELD_LABELS = {"T_C": ("temperature", "\u00b0C"), "T_K": ("temperature", "K"),
                "total_uL": ("water per grain", "uL"), "abs_uL": ("absorbed water", "uL"),
                "free_uL": ("free water", "uL"), "moisture": ("moisture", "kg/kg dry"),
                "biomass_mg": ("biomass", "mg"), "aw": ("water activity", "-"),
                "aggregate_size": ("aggregate size", "grains")}


def field_label(name: str) -> tuple:
    return FIELD_LABELS.get(name, (name.replace("_", " "), ""))


def colours(tag, cfg: dict) -> np.ndarray:
    """The two colours (0, 1) an analysis reads from the grains' tags: the tags themselves, or
    with cfg['tag_bit'] = b one bit of them (a scene that colours two ways at once, e.g.
    drum3d colouring=both: bit 0 the axial half, bit 1 the horizontal layer)."""
    tag = np.asarray(tag)
    b = cfg.get("tag_bit")
    return tag if b is None else (tag >> int(b)) & 1


def _entropy(st, ent: dict, tag=None) -> float:
    """The entropy of mixing of the state's grains as the scene's analysis 'entropy' asks: mean
    over axial slices (3D, n_slices) or over the whole bed; `tag`: colours in place of the
    state's."""
    tag = colours(st["tag"], ent) if tag is None else tag
    if ent.get("n_slices"):
        _per, mean = entropy_3d_slices(st["x"], tag, ent["cell_size"], ent["n_slices"], axis=1,
                                       axis_range=ent.get("axis_range"))
        return float(mean)
    return float(entropy_of_mixing(st["x"], tag, ent["cell_size"]))


def random_mixture_level(st, ent: dict) -> tuple[float, float]:
    """Mean and sd of the entropy of the state's grains with their colours shuffled: the level
    of a random mixture on the same cells (analysis.random_mixture_entropy)."""
    return random_mixture_entropy(colours(st["tag"], ent), lambda tag: _entropy(st, ent, tag))


class RunAnalysis:
    def __init__(self, setup, sim, writer):
        self.setup, self.sim, self.writer = setup, sim, writer
        self.profiles = []  # (rotations, centres, C) in 3D

    def rotations(self) -> float | None:
        om = self.setup.omega
        return self.sim.t * abs(om) / (2 * math.pi) if om else None

    def sample(self):
        sim, cfg = self.sim, self.setup.analysis
        st = sim.state()
        diag = sim.diagnostics()
        rot = self.rotations()
        row = dict(time_s=sim.t, rotations=rot if rot is not None else "")
        ent = cfg.get("entropy")
        if ent and sim.n:
            row["entropy"] = _entropy(st, ent)
        else:
            row["entropy"] = ""
        srf = cfg.get("surface")
        if srf is not None:
            ang = surface_angle(st["x"], st["radius"], omega_sign=srf.get("omega_sign", 1.0)) if sim.n else math.nan
            row["surface_angle_deg"] = ang if math.isfinite(ang) else ""
        row["kinetic_energy_J"] = diag["kinetic_energy_J"]
        row["max_overlap_rel"] = diag["max_overlap_rel"]
        nt = diag["tangential_contacts"]
        row["viscous_share"] = diag["viscous_contacts"] / nt if nt else ""
        ax = cfg.get("axial")
        if ax and sim.n:
            c, C = axial_profile(st["x"][:, 1], colours(st["tag"], ax), ax["length"], ax["n_slices"])
            self.profiles.append((rot or 0.0, c, C))
            row["axial_mixed_fraction_left"] = float(np.nanmean(C[: len(C) // 2]))
            # entropy of the slice profile (Eq. 3.11): measured axial mixing, where diffusion
            # (Eq. 3.10) does not describe it (curved baffles mix by convection)
            row["axial_entropy"] = float(axial_entropy(C))
            # where the bed lies along the axis (m from the middle; > 0 towards +y): an inclined
            # drum drifts downhill, curved baffles carry it back
            row["axial_centre_m"] = float(np.mean(st["x"][:, 1]))
        for m in sim.model.modules:
            row.update(m.metrics(sim))
        self.writer.metric(row)

    def colors(self, st):
        col = self.setup.color
        if col == "tag":
            return tag_colors(st["tag"])
        vals = self.sim.model.module(col[0]).particle_values(self.sim)[col[1]]
        if len(col) == 3:   # categorical: classes index a palette
            return np.asarray(col[2], float)[np.asarray(vals, int)]
        return scalar_colors(vals, col[2], col[3])

    def render(self):
        st = self.sim.state()
        return self.decorate(self._picture(st), st)

    def _picture(self, st):
        proj = self.setup.project or (lambda p: p)
        if self.setup.overlay is not None:
            walls = list(self.setup.overlay)
        else:
            walls = []
            for w in self.sim.model.walls:
                walls += w.drawables(self.sim.t)
        geom = ((proj(st["geom_x"]), st["geom_radius"])
                if "geom_x" in st and self.setup.draw_geometry else None)
        lines = None
        if self.setup.lines is not None:
            seg = np.asarray(self.setup.lines(self.sim), float)
            seg = proj(seg.reshape(-1, seg.shape[-1])).reshape(seg.shape[0], 2, -1) if len(seg) else seg
            lines = (seg, LINE_RGB)
        if getattr(self, "_view", None) is None:
            self._view = pad_view(self.setup.view, FRAME_PAD_PX)
        return render(self._view, proj(st["x"]), st["radius"], self.colors(st), walls=walls,
                      geometry=geom, lines=lines)

    def frame_text(self, st) -> tuple:
        """(title, status line, legend, colorbar) of the current frame."""
        sim, setup = self.sim, self.setup
        title = setup.model.info.get("title") or ""
        rot = self.rotations()
        parts = [f"t = {sim.t:.2f} s" if sim.t < 3600 else f"t = {sim.t:.0f} s ({sim.t / 3600:.2f} h)"]
        if rot is not None:
            parts.append(f"{rot:.2f} rotations")
        ent = setup.analysis.get("entropy")
        if ent and sim.n:
            parts.append(f"entropy S = {_entropy(st, ent):.3f}")
        ax = setup.analysis.get("axial")
        if ax and sim.n:
            _c, C = axial_profile(st["x"][:, 1], colours(st["tag"], ax), ax["length"], ax["n_slices"])
            parts.append(f"y > 0 colour in the left half {float(np.nanmean(C[: len(C) // 2])):.3f}")
        legend = colorbar = None
        col = setup.color
        if col == "tag":
            tags = np.unique(st["tag"])[:8]
            names = setup.tag_names or {}
            legend = [(names.get(int(t), f"tag {int(t)}"), tag_colors([t])[0]) for t in tags]
        else:
            mod = sim.model.module(col[0])
            vals = mod.particle_values(sim)
            what, unit = field_label(col[1])
            v = np.asarray(vals[col[1]], float)
            if len(col) == 3:   # categorical: named classes
                names = getattr(mod, "class_names", None) or [f"class {k}" for k in range(len(col[2]))]
                legend = list(zip(names, np.asarray(col[2], float)))
            elif len(v):
                parts.append(f"{what} {np.nanmin(v):.3g} - {np.nanmax(v):.3g} {unit}".rstrip())
                colorbar = (col[2], col[3], "inferno", f"{what} ({unit})" if unit else what)
            if "moisture" in vals and col[1] != "moisture" and len(vals["moisture"]):
                m = np.asarray(vals["moisture"], float)
                parts.append(f"moisture {np.nanmin(m):.3g} - {np.nanmax(m):.3g} kg/kg")
            if "aggregate_size" in vals:
                size = np.asarray(vals["aggregate_size"], float)
                agg = float(np.sum(1.0 / size[size > 1])) if np.any(size > 1) else 0.0
                parts.append(f"aggregates {int(round(agg))} (largest {int(size.max()) if len(size) else 0} grains)")
        if "geom_x" in st and len(st["geom_x"]) and setup.draw_geometry:
            legend = (legend or []) + [("geometry", GEOMETRY_RGB)]
        return title, "   ".join(parts), legend, colorbar

    def decorate(self, img, st):
        title, status, legend, colorbar = self.frame_text(st)
        return decorate(img, self._view, title, status, legend=legend, colorbar=colorbar,
                        view_text=view_label(self.setup.view, self.setup.project))

    def _surface_results(self, w, rot, srf) -> dict:
        """Mean and standard deviation of the surface angle over the samples after the start-up
        (rotations >= srf['from_rotations'], default 0.25: the bed first tilts from rest), and
        its plot."""
        ang = w.column("surface_angle_deg")
        t0 = srf.get("from_rotations", 0.25)
        use = np.isfinite(ang) & (np.nan_to_num(rot, nan=-1.0) >= t0)
        if not use.any():
            return {"surface_angle_deg": None, "surface_angle_sd_deg": None}
        plots.plot_series(w.dir / "plots" / "surface_angle.png", rot, {"surface angle": ang}, "rotations (-)",
                          "angle (deg)", f"{self.setup.model.info.get('title', '')} dynamic surface angle",
                          hline=float(np.mean(ang[use])), hline_label=f"mean from {t0:g} rotations")
        return {"surface_angle_deg": float(np.mean(ang[use])), "surface_angle_sd_deg": float(np.std(ang[use])),
                "surface_angle_samples": int(use.sum())}

    def finish(self) -> dict:
        res = {}
        w = self.writer
        if not w.rows:
            return res
        rot = w.column("rotations")
        ent = w.column("entropy")
        xs, xlabel = (rot, "rotations (-)") if np.isfinite(rot).any() else (w.column("time_s"), "time (s)")
        if np.isfinite(ent).any():
            mt = mixing_time(xs, ent, MIXED_ENTROPY) if np.isfinite(rot).any() else None
            res["mixing_time_rotations"] = mt
            res["final_entropy"] = float(ent[np.isfinite(ent)][-1])
            series = {"entropy of mixing": ent}
            cfg = self.setup.analysis.get("entropy")
            if cfg and self.sim.n:      # the level a random mixture reaches on the same cells
                sr, sd = random_mixture_level(self.sim.state(), cfg)
                res["entropy_random_mixture"], res["entropy_random_mixture_sd"] = sr, sd
                series[f"random mixture, same cells ({sr:.3f})"] = np.full(len(ent), sr)
            plots.plot_series(w.dir / "plots" / "entropy.png", xs, series,
                              xlabel, "S (-)", f"{self.setup.model.info.get('title', '')} entropy of mixing",
                              hline=MIXED_ENTROPY)
        srf = self.setup.analysis.get("surface")
        if srf is not None:
            res.update(self._surface_results(w, rot, srf))
        vs = w.column("viscous_share")
        if np.isfinite(vs).any():
            res["viscous_share_mean"] = float(np.nanmean(vs))
        ax = self.setup.analysis.get("axial")
        if ax and self.profiles:
            L = ax["length"]
            sel = self.profiles[:: max(1, len(self.profiles) // 6)] + [self.profiles[-1]]
            plots.plot_profiles(w.dir / "plots" / "axial_profiles.png", sel[0][1] + L / 2,
                                {f"{n:.2f} rot": C for n, c, C in sel},
                                "axial position from end plate (m)", "fraction of colour 1 (-)",
                                "axial concentration profiles")
            n_s, sa = _axial_entropy_series(self.profiles)
            out = axial_results(self.profiles, L, ax["n_slices"], bool(self.setup.omega), series=(n_s, sa))
            res.update(out)
            if "final_axial_entropy" in out:
                plots.plot_series(w.dir / "plots" / "axial_entropy.png", n_s, {"axial slice entropy": sa},
                                  "rotations (-)", "S (-)", f"{self.setup.model.info.get('title', '')} "
                                  "axial mixing (entropy of the slice profile)", hline=MIXED_ENTROPY)
            ac = w.column("axial_centre_m")
            if np.isfinite(ac).any():
                res["final_axial_centre_m"] = float(ac[np.isfinite(ac)][-1])
        for m in self.sim.model.modules:
            res[m.name] = m.summary(self.sim)
            if hasattr(m, "plots"):
                m.plots(w)
        return res


def axial_results(profiles, length_m: float, n_slices: int, rotating: bool, series=None) -> dict:
    """Axial-mixing results of a 3D drum run (docs/model.md section 4) from its profiles
    [(rotations, slice centres in drum-centred coordinates (m), fraction of colour 1)]:
    `dispersion_m2_per_rev` (Eq. 3.10 fitted jointly to the profiles after 0.05 rotation; None
    without any), `dispersion_by_rotation_m2_per_rev` (one fit per whole rotation, the thesis'
    read-out), `rotations_to_axial_mixed` (Eq. 3.10 extrapolated to S = 0.9) and, for a rotating
    drum, the measured `final_axial_entropy` and `rotations_to_axial_mixed_measured` (Eq. 3.11 of
    the slice profiles, no diffusion assumed; `series`: their (rotations, entropy) where the
    caller has worked them out already)."""
    L = float(length_m)
    res = {}
    use = [(n, c, C) for n, c, C in profiles if n > 0.05]
    if use:
        D = fit_dispersion([np.asarray(c, float) + L / 2 for _, c, _ in use], [C for _, _, C in use],
                           [n for n, _, _ in use], L, slice_width_m=L / n_slices)
        res["dispersion_m2_per_rev"] = float(D)
        res["dispersion_by_rotation_m2_per_rev"] = {
            str(k): float(v) for k, v in dispersion_by_rotation(profiles, L, L / n_slices).items()}
        res["rotations_to_axial_mixed"] = (float(rotations_to_mixed(D, L, MIXED_ENTROPY, n_slices))
                                           if D > 0 else None)
    else:
        res["dispersion_m2_per_rev"] = None
    # measured, not extrapolated: the read-out without diffusion, from the profiles (kept over
    # resumes in the checkpoint, unlike a metrics column added later)
    n_s, sa = _axial_entropy_series(profiles) if series is None else series
    ok = np.isfinite(n_s) & np.isfinite(sa)
    if ok.any() and rotating:
        res["final_axial_entropy"] = float(sa[ok][-1])
        res["rotations_to_axial_mixed_measured"] = mixing_time(n_s[ok], sa[ok], MIXED_ENTROPY)
    return res


def _axial_entropy_series(profiles):
    """Rotations and Eq. 3.11 slice entropy of each stored profile (two arrays)."""
    n_s = np.array([n for n, _c, _C in profiles], float)
    sa = np.array([axial_entropy(C) for _n, _c, C in profiles], float)
    return n_s, sa
