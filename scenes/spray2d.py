"""spray2d: water sprayed onto a mixed 2D drum bed (thesis ch. 5, Figs. 5.8-5.12).

The drum2d bed (D = 0.3 m, fill 0.33 or 0.4, settled, cached) turns at `rpm` (1; 5 for Fig.
5.11). From `spray_start` for `spray_time` seconds water is sprayed from nozzles on the drum
axis onto the exposed surface grains of the upper half of the bed (weighted by the angle they
show the nozzle) and onto the grains touching the wall (a share `wall_fraction`, a Decision).
The 2D spray rate is the experimental one scaled by N_model / N_experiment (1137/86051 at fill
0.33 with 1.95 mL/s, 1364/102985 at 0.4 with 2.54 mL/s). Each grain absorbs up to V_abs0 at
once and then at k_abs; free water FILLs neighbours' pores, then is shared equally at rate u
(docs/model.md section 6; V_abs0 = 1 uL and k_abs = 0.001 uL/s are calibrated to the thesis'
statements on these runs, section 6.6, feasible 0.5-1 uL and 0.00025-0.001 uL/s; overridable).
Protocols: `continuous` (spraying 160 s, profiles at 40/80/120/160 s, Figs. 5.8, 5.11) and
`spray_mix` (80 s spraying then mixing to 480 s; profiles at 80/180/240/480 s for fill 0.33,
Fig. 5.9, and 80/150/300/480 s for 0.4, Fig. 5.12).
Reports: moisture profiles at four (0.33) or five (0.4) depths perpendicular to the bed surface
(metrics water_depthK_uL, plots/moisture_profiles.png, summary results.water.profiles), totals of
sprayed, absorbed and free water (plots/water_totals.png, Fig. 5.10), the water balance.
Post-processing as in heat_drum2d: `store_trajectory` / `trajectory` (the thesis ran water on
positions stored every 1 s).
"""
import math

from ssf_taichi.constants import THESIS_N_DRUM2D, THESIS_N_SPRAY_EXPERIMENT
from ssf_taichi.drums import drum_model, fill_count_2d
from ssf_taichi.errors import SSFInputError
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.modules.spray import SprayParams
from ssf_taichi.modules.water import ML, UL, ProfileParams, WaterModule, WaterParams
from ssf_taichi.scene import Param, Setup
from ssf_taichi.trajectory import TrajectoryRecorder, parse_floats, scene_simulation

NAME = "spray2d"
DESCRIPTION = "Water sprayed onto a mixed 2D drum (ch. 5): moisture profiles, absorbed/free water."
#: the thesis' sprayed drums (D = 0.3 m) by fill level (docs/model.md section 6.4, Table 6.1)
THESIS = {0.33: dict(n=THESIS_N_DRUM2D[(0.3, 0.33)], rate_mL_s=1.95, n_exp=THESIS_N_SPRAY_EXPERIMENT[0.33],
                     depths=4, mix_times=(80, 180, 240, 480)),
          0.4: dict(n=THESIS_N_DRUM2D[(0.3, 0.4)], rate_mL_s=2.54, n_exp=THESIS_N_SPRAY_EXPERIMENT[0.4],
                     depths=5, mix_times=(80, 150, 300, 480))}
PARAMS = [
    Param("fill", 0.33, "-", "fill level (thesis 0.33, 0.4)", lo=0.05, hi=0.6),
    Param("diameter", 0.3, "m", "drum diameter", lo=0.05, hi=3.0),
    Param("rpm", 1.0, "rpm", "rotation speed (thesis 1; 5 in Fig. 5.11)", lo=-20.0, hi=20.0),
    Param("protocol", "continuous", "-", "continuous: spray 160 s; spray_mix: spray 80 s, mix to 480 s",
          choices=("continuous", "spray_mix")),
    Param("spray_start", 0.0, "s", "start of spraying", lo=0.0, hi=1e5),
    Param("spray_time", 0.0, "s", "spraying time; 0 = 160 (continuous) / 80 (spray_mix)", lo=0.0, hi=1e5),
    Param("spray_rate", 0.0, "mL/s", "experimental spray rate; 0 = thesis (1.95 / 2.54)", lo=0.0, hi=1e3),
    Param("n_experiment", 0, "-", "grains in the experiment; 0 = thesis (86051 / 102985)", lo=0, hi=10 ** 9),
    Param("n_particles", 0, "-", "grains in the model; 0 = thesis (1137 / 1364)", lo=0, hi=200000),
    Param("wall_fraction", 0.2, "-", "share of the spray landing on wall-contact grains (Decision)", lo=0.0, hi=1.0),
    Param("V_abs0", 1.0, "uL", "absorption volume filled at once per grain (calibrated, docs/model.md "
          "section 6.6; feasible 0.5-1)", lo=0.0, hi=1e3),
    Param("k_abs", 0.001, "uL/s", "absorption rate beyond V_abs0 (calibrated; feasible 0.00025-0.001)",
          lo=0.0, hi=1e3),
    Param("u", 1.0, "1/s", "free-water transfer rate (thesis 1)", lo=1e-4, hi=100.0),
    Param("n_depths", 0, "-", "profile samples; 0 = 4 (fill 0.33) / 5 (0.4)", lo=0, hi=50),
    Param("profile_times", "", "s", "profile snapshot times; empty = the thesis' for the protocol"),
    Param("profile_half_width", 0.02, "m", "half width of the sampling band about the bed axis", lo=0.001, hi=1.0),
    Param("settle_time", 1.0, "s", "maximum settling time", lo=0.0, hi=20.0),
    Param("store_trajectory", 0.0, "s", "store positions every so many s (0 = off)", lo=0.0, hi=1e4),
    Param("trajectory", "", "-", "replay this trajectory file (.h5; .npz of older runs) instead of running the DEM"),
    Param("loop", False, "-", "repeat a replayed trajectory"),
    Param("loop_start", 0.0, "s", "a looped replay repeats the trajectory from this time on", lo=0.0, hi=1e6),
]

#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"diameter": 0.06, "fill": 0.3, "n_particles": 25, "settle_time": 0.1,
                      "spray_rate": 1.95, "n_experiment": THESIS_N_SPRAY_EXPERIMENT[0.33], "u": 5.0},
              "duration_s": 0.5}


def DEFAULT_RUN(p):
    return {"duration_s": 160.0 if p["protocol"] == "continuous" else 480.0}


def _thesis(eps):
    for k, v in THESIS.items():
        if abs(k - eps) < 1e-9:
            return v
    return None


def build(p, ctx):
    D, eps = p["diameter"], p["fill"]
    R = D / 2
    th = _thesis(eps) if abs(D - 0.3) < 1e-9 else None
    n = p["n_particles"] or (th["n"] if th else fill_count_2d(D, eps, WHEAT.d_p))
    rate_exp = p["spray_rate"] or (th["rate_mL_s"] if th else 0.0)
    n_exp = p["n_experiment"] or (th["n_exp"] if th else 0)
    if not rate_exp or not n_exp:
        raise SSFInputError("spray_rate (mL/s) and n_experiment must be given for a drum other than "
                            "the thesis' (D = 0.3 m, fill 0.33 or 0.4)")
    rate = rate_exp * ML * n / n_exp                       # m^3/s in the 2D model
    cont = p["protocol"] == "continuous"
    t_spray = p["spray_time"] or (160.0 if cont else 80.0)
    t_on = p["spray_start"]
    if p["profile_times"]:
        times = parse_floats(p["profile_times"], "profile_times")
    elif cont:
        times = tuple(t_on + t for t in (40.0, 80.0, 120.0, 160.0))
    else:
        times = tuple(float(t) for t in (th or THESIS[0.33])["mix_times"])
    depths = p["n_depths"] or (th["depths"] if th else (5 if eps >= 0.4 else 4))
    omega = p["rpm"] * 2 * math.pi / 60
    b, (lo, hi) = drum_model(2, WHEAT, D, n, omega, seed=ctx.seed, settle_time_s=p["settle_time"],
                             log=ctx.log, dt=ctx.dt)
    water = WaterParams(
        V_abs0_m3=p["V_abs0"] * UL, k_abs_m3_s=p["k_abs"] * UL, u_per_s=p["u"], nopass_walls=("mantle",),
        spray=SprayParams(rate_m3_s=rate, t_on_s=t_on, t_off_s=t_on + t_spray, nozzle=(0.0, 0.0),
                          wall_fraction=p["wall_fraction"], walls=("mantle",)),
        profile=ProfileParams(radius_m=R, n_depths=depths, half_width_m=p["profile_half_width"]),
        profile_times_s=times)
    b.add_module(WaterModule(water))
    if p["store_trajectory"]:
        b.add_module(TrajectoryRecorder(p["store_trajectory"]))
    b.info["title"] = f"spray2d fill={eps} rpm={p['rpm']} {p['protocol']}"
    model = b.finalize(lo, hi)
    return Setup(model=model, view=View(2, lo, hi, width_px=480), omega=omega or None,
                 simulation=scene_simulation(frozen=omega == 0, trajectory=p["trajectory"], loop=p["loop"],
                                             loop_start_s=p["loop_start"] or None),
                 color=("water", "total_uL", 0.0, 2.0 * p["V_abs0"] or 1.0),
                 parameters_si={"diameter_m": D, "fill": eps, "omega_rad_s": omega, "n_particles": n,
                                "spray_rate_m3_s": rate, "spray_rate_note":
                                f"{rate_exp} mL/s x {n}/{n_exp} (experiment scaled to the 2D count)",
                                "spray_window_s": [t_on, t_on + t_spray], "V_abs0_m3": water.V_abs0_m3,
                                "k_abs_m3_s": water.k_abs_m3_s, "u_per_s": water.u_per_s,
                                "wall_fraction": p["wall_fraction"], "profile_times_s": list(times),
                                "profile_depths": depths,
                                "dem": ("replayed trajectory " + p["trajectory"]) if p["trajectory"] else
                                       ("frozen (static bed)" if omega == 0 else "coupled")})
