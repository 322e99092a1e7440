"""drum2d: 2D rotating drum, thesis chapter 2 (Table 2.II, Figs. 2.5-2.10).

Discs of wheat-grain size and mass move in the drum's cross-section (x-z plane). The drum is
filled at rest by dropping grains from a hexagonal lattice and letting them settle, coloured in
two horizontal layers (lower half / upper half by count), then turned at `rpm`.
Baffles: four straight plates normal to the wall, evenly spaced, one grain thick (about the
5 mm plates of the thesis), `small` 5 cm (33% of R at D = 0.3 m) or `large` 10 cm (67% of R),
built from overlapping geometry particles turning with the mantle.
Particle counts: the thesis' N for (D, fill) when listed (docs/model.md section 2.5, Table 2.2),
otherwise the random-packing estimate of that section; `n_particles` > 0 overrides.
Reports: entropy of mixing vs rotations, mixing time at S = 0.9, dynamic surface angle (least-
squares line through the free surface, ssf_taichi.analysis.surface, mean and sd from 0.25
rotations on), top-area/volume ratio (Eq. A4) and Froude number.
stiffness_scale s (verification, docs/model.md section 1.6): k_n x s and eta_n x sqrt(s), so the
restitution is unchanged and the default dt (t_n/100) shrinks as 1/sqrt(s).
"""
import math

from ssf_taichi.analysis import entropy_cell_size_2d, froude, top_area_volume_ratio
from ssf_taichi.constants import PACKING_2D, THESIS_N_DRUM2D
from ssf_taichi.drums import drum_model, particle_count_2d
from ssf_taichi.errors import SSFInputError
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.scene import Param, Setup
from ssf_taichi.trajectory import TrajectoryRecorder

NAME = "drum2d"
DESCRIPTION = "2D rotating drum (ch. 2): fill level, scale, rpm and baffle studies."
PARAMS = [
    Param("diameter", 0.3, "m", "drum diameter (thesis: 0.148/0.15, 0.3, 1.0)", lo=0.03, hi=3.0),
    Param("fill", 0.33, "-", "fill level: bed volume / drum volume (thesis 0.2, 0.33, 0.4)", lo=0.01, hi=1.0),
    Param("rpm", 0.5, "rpm", "rotation speed (thesis 0.5, 2, 5)", lo=-200.0, hi=200.0),
    Param("baffles", "none", "-", "four straight baffles", choices=("none", "small", "large")),
    Param("baffle_length", 0.0, "m", "baffle length; 0 = 0.05 (small) / 0.10 (large)", lo=0.0, hi=1.5),
    Param("baffle_spacing", 0.5, "d", "distance of neighbouring baffle particles in grain diameters: "
          "the plates' roughness (bumps of 0.067 d at 0.5, 0.5 d at 1.0)", lo=0.1, hi=1.0),
    Param("n_particles", 0, "-", "number of grains; 0 = thesis count for (diameter, fill)", lo=0, hi=200000),
    Param("init_file", "", "-", "CSV/NPZ particle file (x, y=vertical, radius[, vx, vy][, tag]) instead of fill-and-settle"),
    Param("settle_time", 1.0, "s", "maximum settling time before rotation starts", lo=0.0, hi=20.0),
    Param("rotation", False, "-", "integrate grain spins (off in ch. 2)"),
    Param("friction_cap", "abs", "-", "Coulomb cap of Eq. 2.4: mu |F_n| (abs, thesis) or mu max(F_n, 0) "
          "(compressive: no friction while the dashpot pulls; docs/model.md section 1.3)",
          choices=("abs", "compressive")),
    Param("baffle_friction", "wall", "-", "friction of grains on the baffles: wall values (mu_pw, gamma_pw; "
          "a Decision) or grain values (mu_pp, gamma_pp)", choices=("wall", "grain")),
    Param("store_trajectory", 0.0, "s", "store positions every so many s in trajectory.h5 (0 = off), "
          "for post-processing (entropy on other cells)", lo=0.0, hi=1e4),
    Param("stiffness_scale", 1.0, "-", "k_n multiplier; eta_n scales with its square root so the "
          "restitution stays the same, and the default dt follows t_n ~ 1/sqrt(k_n)", lo=1e-3, hi=1e6),
]
DEFAULT_RUN = {"rotations": 3.0}
#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"n_particles": 120, "diameter": 0.15, "baffles": "small",
                      "baffle_length": 0.03, "settle_time": 0.2}, "duration_s": 0.02}

#: the thesis' grain counts by (diameter m, fill) (docs/model.md section 2.5)
THESIS_N = THESIS_N_DRUM2D


def particle_count(D, eps, d=WHEAT.d_p):
    return particle_count_2d(D, eps, d)


def build(p, ctx):
    D, eps = p["diameter"], p["fill"]
    R = D / 2
    ks = p["stiffness_scale"]
    # k_n x ks and eta_n x sqrt(ks): beta t_n, hence e = exp(-beta t_n), is unchanged
    mat = WHEAT.with_(rotation=p["rotation"], k_n=WHEAT.k_n * ks, eta_n=WHEAT.eta_n * math.sqrt(ks),
                      friction_cap=p["friction_cap"], geometry_friction=p["baffle_friction"])
    n = p["n_particles"] or particle_count(D, eps)
    omega = p["rpm"] * 2 * math.pi / 60
    blen = p["baffle_length"] or {"none": 0.0, "small": 0.05, "large": 0.10}[p["baffles"]]
    if blen >= R:
        raise SSFInputError(f"baffle_length = {blen} m must be < drum radius {R} m")
    b, (lo, hi) = drum_model(2, mat, D, n, omega, baffle=p["baffles"], baffle_height=blen,
                             seed=ctx.seed, settle_time_s=p["settle_time"], log=ctx.log, dt=ctx.dt, unsafe=ctx.unsafe,
                             init_file=p["init_file"] or None, baffle_spacing=p["baffle_spacing"])
    if p["store_trajectory"]:
        b.add_module(TrajectoryRecorder(p["store_trajectory"]))
    model = b.finalize(lo, hi)
    n = model.n_grains
    bed_area = n * math.pi * mat.d_p ** 2 / 4 / PACKING_2D    # for the entropy cells (section 3.2)
    # the fill in effect: `fill`, unless n_particles or a particle file set the grain count
    fill_eff = eps if n == particle_count(D, eps) else bed_area / (math.pi * R * R)
    model.info["title"] = f"drum2d D={D} m fill={fill_eff:.3g} N={n}"
    results = {"froude": froude(omega, R)}
    if fill_eff < 0.5:
        results["top_area_volume_ratio_per_m"] = top_area_volume_ratio(R, fill_eff)
    return Setup(model=model, view=View(2, lo, hi, width_px=480), omega=omega,
                 analysis=({"entropy": {"cell_size": entropy_cell_size_2d(n, bed_area)},
                            "surface": {"omega_sign": 1.0 if omega >= 0 else -1.0}} if n else {}),
                 results=results,
                 parameters_si={"diameter_m": D, "fill": eps, "fill_effective": fill_eff, "omega_rad_s": omega,
                                "baffle_length_m": blen, "n_particles": n, "stiffness_scale": ks,
                                "friction_cap": mat.friction_cap,
                                "k_n_N_m": mat.k_n, "eta_n_kg_s": mat.eta_n})
