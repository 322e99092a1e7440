"""Per-run analysis: metric samples, frames, and end-of-run results and plots.

Contract: `RunAnalysis(setup, sim, writer)` only reads simulation state. `sample()` appends one
metrics row (time_s, rotations, entropy, kinetic_energy_J, max_overlap_rel, viscous_share, plus
3D slice entropy and each module's metrics); `render()` returns the current frame;
`finish()` computes the results (mixing time, dispersion fit in 3D, module summaries), writes
the plots and returns the results dict for summary.json.
"""
from __future__ import annotations

import math

import numpy as np

from .analysis import (axial_profile, entropy_3d_slices, entropy_of_mixing, fit_dispersion,
                       mixing_time, rotations_to_mixed)
from .constants import MIXED_ENTROPY
from .io import plots
from .io.render import render, scalar_colors, tag_colors

#: colour of the segments a scene overlays (bonds): near black
LINE_RGB = (0.1, 0.1, 0.1)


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
            x = st["x"]
            if ent.get("n_slices"):
                per, mean = entropy_3d_slices(x, st["tag"], ent["cell_size"], ent["n_slices"], axis=1,
                                              axis_range=ent.get("axis_range"))
                row["entropy"] = float(mean)
            else:
                row["entropy"] = float(entropy_of_mixing(x, st["tag"], ent["cell_size"]))
        else:
            row["entropy"] = ""
        row["kinetic_energy_J"] = diag["kinetic_energy_J"]
        row["max_overlap_rel"] = diag["max_overlap_rel"]
        nt = diag["tangential_contacts"]
        row["viscous_share"] = diag["viscous_contacts"] / nt if nt else ""
        ax = cfg.get("axial")
        if ax and sim.n:
            c, C = axial_profile(st["x"][:, 1], st["tag"], ax["length"], ax["n_slices"])
            self.profiles.append((rot or 0.0, c, C))
            row["axial_mixed_fraction_left"] = float(np.nanmean(C[: len(C) // 2]))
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
        return render(self.setup.view, proj(st["x"]), st["radius"], self.colors(st), walls=walls,
                      geometry=geom, lines=lines)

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
            plots.plot_series(w.dir / "plots" / "entropy.png", xs, {"entropy of mixing": ent},
                              xlabel, "S (-)", f"{self.setup.model.info.get('title', '')} entropy of mixing",
                              hline=MIXED_ENTROPY)
        vs = w.column("viscous_share")
        if np.isfinite(vs).any():
            res["viscous_share_mean"] = float(np.nanmean(vs))
        ax = self.setup.analysis.get("axial")
        if ax and self.profiles:
            L = ax["length"]
            use = [(n, c, C) for n, c, C in self.profiles if n > 0.05]
            sel = self.profiles[:: max(1, len(self.profiles) // 6)] + [self.profiles[-1]]
            plots.plot_profiles(w.dir / "plots" / "axial_profiles.png", sel[0][1] + L / 2,
                                {f"{n:.2f} rot": C for n, c, C in sel},
                                "axial position from end plate (m)", "fraction of colour 1 (-)",
                                "axial concentration profiles")
            if use:
                D = fit_dispersion([c + L / 2 for _, c, _ in use], [C for _, _, C in use],
                                   [n for n, _, _ in use], L, slice_width_m=L / ax["n_slices"])
                res["dispersion_m2_per_rev"] = float(D)
                res["rotations_to_axial_mixed"] = (float(rotations_to_mixed(D, L, MIXED_ENTROPY, ax["n_slices"]))
                                                   if D > 0 else None)
            else:
                res["dispersion_m2_per_rev"] = None
        for m in self.sim.model.modules:
            res[m.name] = m.summary(self.sim)
            if hasattr(m, "plots"):
                m.plots(w)
        return res
