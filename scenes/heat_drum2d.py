"""heat_drum2d: a static or mixed 2D drum bed heated or cooled through its wall (ch. 5, Figs. 5.5-5.6;
docs/model.md sections 5.1-5.2 and 5.4).

The drum2d bed (D = 0.3 m, fill 0.33, settled, cached) starts at `T_bed`; the wall temperature
follows a prescribed history: `T_wall_before` until `t_step`, then `T_wall` (a step up heats, a
step down cools), or the table in `wall_csv` (time_s, T_C). Heat flows through particle contacts
(alpha(T) = 0.0113 + 9e-5 T[degC] 1/s, or the constant `alpha`) and from the mantle
(alpha_wall = 0.003 1/s), on the contact set of the current DEM state every `dt_h` seconds.
rpm = 0: the static bed: the DEM is off after settling (the bed does not move) and heat runs
on the frozen contact set, so hours of heating cost seconds. rpm > 0: the mixed bed, coupled to
the DEM (about 8 s of CPU per simulated second at N = 1137). Post-processing: `store_trajectory`
> 0 writes trajectory.h5 (positions every so many seconds); `trajectory=PATH` replays one (of the
same scene parameters) instead of running the DEM, looped if `loop` (record whole rotations).
Sensors (Fig. 5.2): four points on the vertical below the non-rotating axis at `probe_depths`
below the settled bed surface, each reading the mean of the grains within `probe_radius`.
Reports: metrics heat_T_T1..T4_C, heat_T_mean_C, heat_T_wall_C; plots/temperature.png; a
temperature-coloured movie; summary results.heat with the heat balance.
"""
import math

import numpy as np

from ssf_taichi.drums import drum_model, particle_count_2d
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.modules.heat import HeatModule, HeatParams
from ssf_taichi.modules.history import ZERO_C_K, from_scene
from ssf_taichi.scene import Param, Setup
from ssf_taichi.trajectory import TrajectoryRecorder, parse_floats, scene_simulation

NAME = "heat_drum2d"
DESCRIPTION = "Static or mixed 2D drum heated/cooled through the wall (ch. 5, Figs. 5.5-5.6)."
PARAMS = [
    Param("diameter", 0.3, "m", "drum diameter", lo=0.03, hi=3.0),
    Param("fill", 0.33, "-", "fill level", lo=0.01, hi=0.9),
    Param("rpm", 0.5, "rpm", "rotation speed; 0 = static bed (DEM frozen after settling)", lo=-20.0, hi=20.0),
    Param("n_particles", 0, "-", "number of grains; 0 = drum2d's count (1137 at 0.3 m, 0.33)", lo=0, hi=200000),
    Param("settle_time", 1.0, "s", "maximum settling time", lo=0.0, hi=20.0),
    Param("T_bed", 20.0, "degC", "initial bed temperature", lo=-50.0, hi=150.0),
    Param("T_wall_before", 20.0, "degC", "wall temperature before the step", lo=-50.0, hi=150.0),
    Param("T_wall", 40.0, "degC", "wall temperature from t_step on (below T_bed: cooling)", lo=-50.0, hi=150.0),
    Param("t_step", 0.0, "s", "time of the wall temperature step", lo=0.0, hi=1e6),
    Param("wall_csv", "", "-", "wall temperature table (CSV time_s,T_C or T_K); overrides the step"),
    Param("alpha", 0.0, "1/s", "constant contact coefficient; 0 = alpha(T) law", lo=0.0, hi=1.0),
    Param("alpha_wall", 0.003, "1/s", "particle-wall coefficient", lo=0.0, hi=1.0),
    Param("dt_h", 0.1, "s", "heat step", lo=1e-4, hi=10.0),
    Param("probe_depths", "0.01,0.03,0.05,0.07", "m", "sensor depths below the bed surface"),
    Param("probe_x", 0.0, "m", "horizontal position of the sensors", lo=-1.5, hi=1.5),
    Param("probe_radius", 0.0049, "m", "sensor averaging radius", lo=1e-4, hi=0.1),
    Param("store_trajectory", 0.0, "s", "store positions every so many s (0 = off)", lo=0.0, hi=1e4),
    Param("trajectory", "", "-", "replay this trajectory file (.h5; .npz of older runs) instead of running the DEM"),
    Param("loop", True, "-", "repeat a replayed trajectory"),
    Param("loop_start", 0.0, "s", "a looped replay repeats the trajectory from this time on", lo=0.0, hi=1e6),
]

#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"diameter": 0.06, "fill": 0.3, "n_particles": 25, "settle_time": 0.1,
                      "probe_depths": "0.005,0.01"}, "duration_s": 0.3}


def DEFAULT_RUN(p):
    static = p["rpm"] == 0 or p["trajectory"]
    return {"duration_s": 3600.0 if static else 120.0}


def build(p, ctx):
    D, eps = p["diameter"], p["fill"]
    n = p["n_particles"] or particle_count_2d(D, eps, WHEAT.d_p)
    omega = p["rpm"] * 2 * math.pi / 60
    b, (lo, hi) = drum_model(2, WHEAT, D, n, omega, seed=ctx.seed, settle_time_s=p["settle_time"],
                             log=ctx.log, dt=ctx.dt)
    x = b.finalize(lo, hi).x          # settled positions (the modules are added below)
    r = WHEAT.radius
    near = np.abs(x[:, 0] - p["probe_x"]) < 2 * r
    z_top = (x[near, 1].max() if near.any() else x[:, 1].max()) + r
    depths = parse_floats(p["probe_depths"], "probe_depths")
    probes = tuple((f"T{k + 1}", (p["probe_x"], z_top - dz)) for k, dz in enumerate(depths))
    wall = from_scene(p["T_wall_before"], p["T_wall"], p["t_step"], p["wall_csv"] or None)
    kw = dict(dt_h_s=p["dt_h"], alpha_wall_per_s=p["alpha_wall"], wall=wall,
              T_init_K=p["T_bed"] + ZERO_C_K, probes=probes, probe_radius_m=p["probe_radius"],
              walls=("mantle",))
    heat = HeatParams.constant_alpha(p["alpha"], **kw) if p["alpha"] else HeatParams(**kw)
    b.add_module(HeatModule(heat))
    if p["store_trajectory"]:
        b.add_module(TrajectoryRecorder(p["store_trajectory"]))
    b.info["title"] = f"heat_drum2d D={D} m fill={eps} rpm={p['rpm']}"
    model = b.finalize(lo, hi)
    lo_T, hi_T = wall.bounds_K()
    vmin = min(lo_T, heat.T_init_K) - ZERO_C_K
    vmax = max(hi_T, heat.T_init_K) - ZERO_C_K
    return Setup(model=model, view=View(2, lo, hi, width_px=480), omega=omega or None,
                 simulation=scene_simulation(frozen=omega == 0, trajectory=p["trajectory"], loop=p["loop"],
                                             loop_start_s=p["loop_start"] or None),
                 color=("heat", "T_C", vmin, vmax if vmax > vmin else vmin + 1.0),
                 parameters_si={"diameter_m": D, "fill": eps, "omega_rad_s": omega, "n_particles": n,
                                "T_bed_K": heat.T_init_K, "wall_history": wall.describe(),
                                "probes_m": {k: list(v) for k, v in probes},
                                "dem": ("replayed trajectory " + p["trajectory"]) if p["trajectory"] else
                                       ("frozen after settling (static bed)" if omega == 0 else "coupled")})
