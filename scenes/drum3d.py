"""drum3d: 3D rotating drum, thesis chapter 3 (Table 3.I, Figs. 3.4-3.9).

Drum axis along y (the drum frame), diameter D, length L, closed by two end plates that turn
with the mantle (normal force along y plus friction, Eq. 3.3; `end_plate_friction` sets their
Coulomb coefficient for a study of their effect, default the wall's mu_pw). Filled at rest: the
grains fall from a cubic lattice (default) or from random places (`fill_pattern`) and settle,
coloured in two horizontal layers (radial mixing) or two axial halves (axial mixing: y > 0 is
colour 1), or both at once (`colouring=both`: tag = half + 2 layer, four tags; the radial
entropy reads the layer bit and the axial profiles the half bit, so that one run of a design
measures its radial and its axial mixing), then turned.
Baffles (height 2/3 R by default, geometry particles turning with the drum):
  straight: four plates normal to the mantle along the full length;
  curved (a Decision, docs/model.md section 2.3): four helical strips on the mantle, each
  turning a quarter turn (`baffle_twist`) over the drum length; the thesis inclines this drum by 20 degrees,
  modelled by tilting gravity in the drum frame (incline_deg < 0 means: 20 for curved baffles,
  0 otherwise).
Rotation of grains (Eq. 3.5-3.7) is on by default for straight baffles, as in the thesis; with
rotation the tangential stability limit sets a smaller default dt.
Reports: radial entropy per axial slice and its mean vs rotations, axial concentration
profiles, the dispersion coefficient fitted to Eq. 3.10 (9 terms) and the extrapolated
rotations to S = 0.9, Froude number.
"""
import math

import numpy as np

from ssf_taichi.analysis import froude
from ssf_taichi.constants import PACKING_3D, THESIS_N_DRUM3D
from ssf_taichi.drums import drum_model, fill_count_3d
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.scene import Param, Setup

NAME = "drum3d"
DESCRIPTION = "3D rotating drum (ch. 3): radial and axial mixing, no/straight/curved baffles."
PARAMS = [
    Param("diameter", 0.3, "m", "drum diameter", lo=0.03, hi=3.0),
    Param("length", 0.2, "m", "drum length (axial)", lo=0.01, hi=3.0),
    Param("fill", 0.25, "-", "fill level (used when n_particles = 0)", lo=0.01, hi=1.0),
    Param("n_particles", THESIS_N_DRUM3D, "-", f"number of grains (0 = from fill at packing {PACKING_3D})",
          lo=0, hi=2000000),
    Param("rpm", 1.0, "rpm", "rotation speed (thesis 0.5-2)", lo=-200.0, hi=200.0),
    Param("baffles", "none", "-", "drum internals", choices=("none", "straight", "curved")),
    Param("baffle_height", 0.0, "m", "radial baffle height; 0 = 2/3 R", lo=0.0, hi=1.5),
    Param("baffle_twist", 0.25, "turns", "curved baffles: turns of each helical strip over the drum "
          "length (a Decision; the thesis gives no pitch); they carry the bed towards +y, the upper "
          "end, when the drum turns at rpm > 0", lo=0.05, hi=4.0),
    Param("incline_deg", -1.0, "deg", "drum axis inclination; < 0 = 20 for curved, else 0", lo=-1.0, hi=45.0),
    Param("rotation", "auto", "-", "integrate grain spins (auto: on for straight baffles)",
          choices=("auto", "on", "off")),
    Param("colouring", "halves", "-", "initial colours: axial halves, horizontal layers or both "
          "(four tags, radial and axial mixing from one run)", choices=("halves", "layers", "both")),
    Param("view", "top", "-", "frame view", choices=("top", "end", "section")),
    Param("init_file", "", "-", "CSV/NPZ particle file (x, y=axial, z, radius[, v..][, tag]) instead of fill-and-settle"),
    Param("settle_time", 0.6, "s", "maximum settling time", lo=0.0, hi=20.0),
    Param("end_plate_friction", -1.0, "-", "Coulomb coefficient of the two end plates; < 0: the "
          "wall value mu_pw", lo=-1.0, hi=10.0),
    Param("fill_pattern", "lattice", "-", "where the grains fall from when the drum is filled: a "
          "cubic lattice or random places", choices=("lattice", "random")),
]
DEFAULT_RUN = {"rotations": 0.25}
#: legend texts of the colours (y > 0: the half at the positive axial end)
TAG_NAMES = {"halves": {0: "half y < 0", 1: "half y > 0"}, "layers": {0: "lower layer", 1: "upper layer"},
             "both": {0: "lower, y < 0", 1: "lower, y > 0", 2: "upper, y < 0", 3: "upper, y > 0"}}
#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"n_particles": 300, "diameter": 0.1, "length": 0.04, "baffles": "straight",
                      "settle_time": 0.15, "rpm": 10.0}, "duration_s": 0.01}


def n_from_fill(D, L, eps, d, packing=PACKING_3D):
    return fill_count_3d(D, L, eps, d, packing)


def build(p, ctx):
    D, L = p["diameter"], p["length"]
    R = D / 2
    rot = {"auto": p["baffles"] == "straight", "on": True, "off": False}[p["rotation"]]
    mat = WHEAT.with_(rotation=rot)
    n = p["n_particles"] or n_from_fill(D, L, p["fill"], mat.d_p)
    omega = p["rpm"] * 2 * math.pi / 60
    bh = p["baffle_height"] or 2 * R / 3
    twist = 2 * math.pi * p["baffle_twist"]      # rad
    inc = p["incline_deg"] if p["incline_deg"] >= 0 else (20.0 if p["baffles"] == "curved" else 0.0)
    mu_end = p["end_plate_friction"] if p["end_plate_friction"] >= 0 else None   # None: mu_pw
    b, (lo, hi) = drum_model(3, mat, D, n, omega, baffle=p["baffles"], baffle_height=bh, L=L,
                             incline_deg=inc, colouring=p["colouring"], seed=ctx.seed,
                             settle_time_s=p["settle_time"], log=ctx.log, dt=ctx.dt, unsafe=ctx.unsafe,
                             init_file=p["init_file"] or None,
                             end_plate_mu=mu_end, fill_pattern=p["fill_pattern"],
                             baffle_twist=twist)
    b.info["title"] = f"drum3d {p['baffles']} baffles"
    model = b.finalize(lo, hi)
    n = model.n_grains
    d = mat.d_p
    analysis = {}
    n_slices = max(2, min(20, int(round(L / (4 * d)))))
    analysis["entropy"] = {"cell_size": max(2 * d, R / 5), "n_slices": n_slices,
                           "axis_range": (-L / 2, L / 2)}
    if p["colouring"] == "halves":
        analysis["entropy"] = None
        analysis["axial"] = {"length": L, "n_slices": 10}
    elif p["colouring"] == "both":    # tag bit 1: layer (radial entropy), bit 0: half (axial)
        analysis["entropy"]["tag_bit"] = 1
        analysis["axial"] = {"length": L, "n_slices": 10, "tag_bit": 0}
    draw_geometry = True
    if p["view"] == "top":
        # camera above the drum looking down: screen (x, y), depth -z (the renderer looks
        # along its second axis); baffles would hide the bed from above, so they are not drawn
        view = View(3, (-R, -R, -L / 2), (R, R, L / 2), width_px=480, mode="spheres")
        project = lambda x: np.ascontiguousarray(np.stack([x[:, 0], -x[:, 2], x[:, 1]], 1))
        overlay = [("rect", -R, -L / 2, R, L / 2)]
        draw_geometry = False
    elif p["view"] == "end":
        view = View(3, lo, hi, width_px=480, mode="spheres")
        project, overlay = None, [("circle", 0.0, 0.0, R)]
    else:
        view = View(3, lo, hi, width_px=480, mode="section", y_section=0.0)
        project, overlay = None, [("circle", 0.0, 0.0, R)]
    return Setup(model=model, view=view, omega=omega, analysis=analysis, project=project,
                 overlay=overlay, draw_geometry=draw_geometry, results={"froude": froude(omega, R)},
                 tag_names=TAG_NAMES.get(p["colouring"]),
                 parameters_si={"diameter_m": D, "length_m": L, "omega_rad_s": omega,
                                "baffle_height_m": bh if p["baffles"] != "none" else 0.0,
                                "baffle_twist_rad": twist if p["baffles"] == "curved" else 0.0,
                                "incline_rad": math.radians(inc), "n_particles": n,
                                "rotation": rot, "end_plate_mu": mat.mu_pw if mu_end is None else mu_end,
                                "fill_pattern": p["fill_pattern"]})
