"""probe: needle-probe measurement of the contact heat coefficient alpha (thesis ch. 5, Fig. 5.3;
docs/model.md section 5.3).

A 2D bed of wheat grains (discs) in a cylinder of radius `cylinder_radius`, with the 2 mm pen of
the needle probe at the centre. The pen is a fixed particle while the bed is dropped from a
lattice and settles (DEM, cached); it then becomes a heated grain (index N, the last) and the
heat step runs on the frozen contact set of the settled bed: the DEM is off during heating (the
bed in the probe does not move), so 200 s of response cost seconds. The pen heats at
  dT/dt = Q_l / (A rho c_p),  Q_l = R I^2 = 119.333 ohm/m x (0.05 A)^2,  A rho c_p = 10 J/(m K)
(Eq. 5.6) and conducts with the same alpha as the grains (Eq. 5.7); the cylinder wall and the
bed start at the bath temperature `ambient`, the wall stays there (alpha_wall 0.003 1/s).
Reports: pen temperature rise over time (metrics heat_T_pen_C, response.csv, probe_response.png)
and a least-squares fit of a constant alpha to `fit_csv` (time_s, dT_K) or, by default, to this
run's own curve: the fit must recover the alpha used (summary results.probe).
"""
import math

import numpy as np

from ssf_taichi.errors import SSFInputError
from ssf_taichi.fill import hex_in_circle
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.modules.heat import HeatModule, HeatParams, HeatSource
from ssf_taichi.modules.history import ZERO_C_K, ConstantT
from ssf_taichi.modules.probe_fit import NeedleProbe
from ssf_taichi.scene import Param, Setup
from ssf_taichi.settle import settle
from ssf_taichi.trajectory import FrozenSimulation
from ssf_taichi.walls import DrumMantle, Rotation

NAME = "probe"
DESCRIPTION = "Needle probe (ch. 5, Fig. 5.3): heated pen in a static 2D bed; fit of alpha."
PARAMS = [
    Param("cylinder_radius", 0.04, "m", "radius of the probe cylinder (2D section)", lo=0.01, hi=0.2),
    Param("pen_diameter", 0.002, "m", "diameter of the pen particle", lo=0.0005, hi=0.0049),
    Param("ambient", 34.7, "degC", "bath (wall and initial bed) temperature (Table 5.I: 22-42.3)", lo=-50.0, hi=150.0),
    Param("alpha", 0.0146, "1/s", "contact coefficient used; 0 = alpha(ambient) from the linear law", lo=0.0, hi=1.0),
    Param("alpha_wall", 0.003, "1/s", "particle-wall coefficient", lo=0.0, hi=1.0),
    Param("resistance", 119.333, "ohm/m", "heating wire resistance per length", lo=0.0, hi=1e4),
    Param("current", 0.05, "A", "heating current", lo=0.0, hi=10.0),
    Param("heat_capacity", 10.0, "J/(m K)", "A rho c_p of the pen per length", lo=1e-3, hi=1e4),
    Param("dt_h", 0.1, "s", "heat step", lo=1e-4, hi=10.0),
    Param("contact_gap", 0.0, "m", "pairs closer than this surface gap conduct (0: touching only)", lo=0.0, hi=0.005),
    Param("fit_csv", "", "-", "response curve to fit (CSV time_s,dT_K); empty = this run's own curve"),
    Param("settle_time", 1.5, "s", "maximum settling time of the bed", lo=0.0, hi=20.0),
]
DEFAULT_RUN = {"duration_s": 200.0}
#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"cylinder_radius": 0.015, "settle_time": 0.2}, "duration_s": 1.0}


def _fill(R, pen_r, d, rng):
    """All hexagonal-lattice sites in the cylinder clear of the pen (the bed fills it)."""
    pen = (np.zeros((1, 2)), np.array([pen_r]))
    n = int(0.95 * (R / d) ** 2 * math.pi / 0.866)
    while n > 1:
        try:
            return hex_in_circle(R, n, d, rng=rng, exclude=pen)
        except SSFInputError:
            n = int(n * 0.98)
    raise SSFInputError(f"cylinder_radius = {R} m holds no grains")


def build(p, ctx):
    R, d = p["cylinder_radius"], WHEAT.d_p
    pen_r = 0.5 * p["pen_diameter"]
    T_amb = p["ambient"] + ZERO_C_K
    rate = p["resistance"] * p["current"] ** 2 / p["heat_capacity"]   # K/s
    wall = DrumMantle(R, Rotation((0.0, 0.0), omega=0.0))
    lo, hi = (-R, -R), (R, R)
    x0 = _fill(R, pen_r, d, np.random.default_rng(ctx.seed))
    still = ModelBuilder(2, WHEAT)
    still.add_wall(wall)
    still.add_geometry([[0.0, 0.0]], radius=pen_r)
    still.add_grains(x0)
    x = settle(still.finalize(lo, hi), max_time_s=p["settle_time"], log=ctx.log, dt=ctx.dt)
    n = len(x)
    b = ModelBuilder(2, WHEAT)
    b.add_wall(wall)
    b.add_grains(x)
    b.add_grains([[0.0, 0.0]], radius=pen_r, mass=WHEAT.mass * (pen_r / WHEAT.radius) ** 2, tag=1)
    alpha = p["alpha"] or float(HeatParams().alpha(T_amb))
    heat = HeatParams.constant_alpha(
        alpha, dt_h_s=p["dt_h"], alpha_wall_per_s=p["alpha_wall"], wall=ConstantT(T_amb),
        T_init_K=T_amb, sources=(HeatSource((n,), rate),), tracked=(("pen", n),),
        contact_gap_m=p["contact_gap"])
    b.add_module(HeatModule(heat))
    b.add_module(NeedleProbe(pen=n, rate_K_s=rate, fit_csv=p["fit_csv"] or None, alpha_used=alpha))
    b.info["title"] = f"needle probe R={R} m"
    model = b.finalize(lo, hi)
    return Setup(model=model, view=View(2, lo, hi, width_px=400), simulation=FrozenSimulation,
                 color=("heat", "T_C", p["ambient"], p["ambient"] + 1.0),
                 parameters_si={"cylinder_radius_m": R, "pen_radius_m": pen_r, "ambient_K": T_amb,
                                "alpha_per_s": alpha, "alpha_wall_per_s": p["alpha_wall"],
                                "pen_heating_rate_K_s": rate, "n_grains": n,
                                "dem": "settled, then frozen: heat on the fixed contact set"})
