"""ssf_drum: a whole fermentation in the unmixed drum, two-phase model with growth (thesis
ch. 7, Figs. 7.4-7.8; docs/model.md section 8).

The bed is the drum2d bed (D 0.3 m, fill 0.33, N 1137 wheat grains) settled and then mixed for
`premix_rotations` at 1 rpm (cached), or the grains of `particles` (a CSV/NPZ particle file in
the drum frame); it is frozen during growth, as in the thesis. An M x M gas grid covers the
cross-section (M = 0: 32 cells across 0.3 m, 3-5 grains per cell, scaled with D); air enters
through a pipe in the middle of the bed (`inlet` = 'auto': the bed's centroid, or 'x,z' in m)
at the `aeration` schedule of the whole drum of length `length` (thesis: 6 L/min raised to 15
L/min at 30 h), 25 degC and saturated; the wall is held at `T_wall` (the 34 degC cabinet).
The gas flows by Darcy's law (pressure solved once, flows scaled with the aeration), exchanges
heat and vapour with the grains in its cell; the grains conduct heat through contacts and the
wall, grow (Ratkowsky, logistic), consume O2, produce heat and water, and evaporate.
`optimum=true` holds every grain at T_bed (the thesis' optimum-temperature run).
Reports: metrics ssf_* (O2 uptake of the drum in mol/h, bed and sensor temperatures, outlet air,
moisture, biomass); plots o2_uptake.png (Fig. 7.4), temperatures.png (Fig. 7.5), outlet.png,
maps.png at `snapshot_hours` (Fig. 7.6) and the same maps every `maps_every` hours as
maps/frames and maps/movie.mp4; frames (movie.mp4) coloured by grain temperature; summary
results.ssf (O2 uptake at 40 and 48 h and its ratio to the optimum, biomass yield at 45 h,
energy/water/oxygen balance closures). Studies (Figs. 7.4-7.8): `benchmarks/ssf_studies.py`.
"""
import math
from functools import partial

import numpy as np

from ssf_taichi.drums import drum_model, particle_count_2d
from ssf_taichi.errors import SSFInputError
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.modules.history import ZERO_C_K
from ssf_taichi.scene import Param, Setup
from ssf_taichi.settle import premix
from ssf_taichi.trajectory import FrozenSimulation, parse_floats
from ssf_taichi.twophase.module import TwoPhaseModule
from ssf_taichi.twophase.params import Aeration, GasParams, GrowthParams, TwoPhaseParams

NAME = "ssf_drum"
DESCRIPTION = "Fermentation in the unmixed drum: Darcy gas flow, heat and water exchange, growth (ch. 7)."
PARAMS = [
    Param("diameter", 0.3, "m", "drum diameter (thesis 0.3; scale-up 0.6, 1.0)", lo=0.05, hi=3.0),
    Param("length", 0.4, "m", "drum length L (the slab stands for L / d_p slabs)", lo=0.01, hi=20.0),
    Param("fill", 0.33, "-", "fill level", lo=0.05, hi=0.9),
    Param("n_particles", 0, "-", "number of grains; 0 = drum2d's count (1137 at 0.3 m, 0.33)", lo=0, hi=200000),
    Param("particles", "", "-", "particle file (CSV/NPZ, drum frame) instead of the premixed drum2d bed"),
    Param("premix_rotations", 0.5, "rot", "mixing at 1 rpm before the bed is frozen", lo=0.0, hi=10.0),
    Param("settle_time", 1.0, "s", "maximum settling time of the fill", lo=0.0, hi=20.0),
    Param("M", 0, "-", "gas grid cells across the diameter; 0 = 32 x D / 0.3 m", lo=0, hi=1024),
    Param("aeration", "0:6,30:15", "h:L/min", "aeration schedule of the drum, HOURS:L_PER_MIN,..."),
    Param("inlet", "auto", "m", "aeration pipe position 'x,z' (m), or auto = the bed centroid"),
    Param("inlet_cells", 1, "-", "the pipe covers k x k cells", choices=(1, 2, 3)),
    Param("T_wall", 34.0, "degC", "wall (cabinet) temperature", lo=0.0, hi=59.0),
    Param("T_bed", 34.0, "degC", "initial grain temperature", lo=0.0, hi=59.0),
    Param("T_in", 25.0, "degC", "inlet air temperature (saturated at the humidifier)", lo=0.0, hi=59.0),
    Param("rh_in", 1.0, "-", "inlet air relative humidity", lo=0.0, hi=1.0),
    Param("k_scaling", "local", "-", "mass transfer k from the local superficial velocity, the bed mean, "
          "or none (k_ref)", choices=("local", "mean", "none")),
    Param("method", "qss", "-", "integrator: quasi-steady gas, or the thesis' explicit RK2 on everything",
          choices=("qss", "explicit")),
    Param("tol", 1e-3, "-", "local error per step (K, and relative for water, substrate, biomass)", lo=1e-9, hi=0.5),
    Param("dt_max", 120.0, "s", "largest step", lo=1e-3, hi=3600.0),
    Param("solver", "direct", "-", "pressure solver (direct: exact and repeatable; amg for very fine grids)", choices=("direct", "amg", "jacobi")),
    Param("growth", True, "-", "fungal growth (off: heat and water exchange only)"),
    Param("optimum", False, "-", "hold every grain at T_bed (the thesis' optimum-temperature run)"),
    Param("sample", 600.0, "s", "interval of the module's series (and of the frozen bed's steps)", lo=1.0, hi=36000.0),
    Param("snapshot_hours", "20,30,40,45", "h", "hours at which maps are stored (Fig. 7.6)"),
    Param("maps_every", 1.0, "h", "interval of the maps movie (maps/movie.mp4); 0 = none", lo=0.0, hi=1000.0),
    Param("sensor_depths", "0.02,0.04,0.06", "m", "temperature sensors below the bed surface on the vertical x = 0"),
]
DEFAULT_RUN = {"duration_s": 48 * 3600.0}   # the thesis mixed the bed after about 48 h
#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"diameter": 0.1, "n_particles": 120, "settle_time": 0.2, "premix_rotations": 0.0,
                      "M": 16, "sample": 300.0, "snapshot_hours": "0.5", "sensor_depths": "0.01",
                      "maps_every": 0.5},
              "duration_s": 3600.0}


def build(p, ctx):
    D, eps = p["diameter"], p["fill"]
    R = D / 2
    n = p["n_particles"] or particle_count_2d(D, eps, WHEAT.d_p)
    aeration = Aeration.parse(p["aeration"])
    M = p["M"] or max(8, int(round(32 * D / 0.3)))
    kw = dict(seed=ctx.seed, log=ctx.log, dt=ctx.dt, unsafe=ctx.unsafe)
    if p["particles"]:
        b, (lo, hi) = drum_model(2, WHEAT, D, n, 0.0, init_file=p["particles"], **kw)
    else:
        b, (lo, hi) = drum_model(2, WHEAT, D, n, 0.0, settle_time_s=p["settle_time"], **kw)
        if p["premix_rotations"] > 0:
            omega = 2 * math.pi / 60
            mixer, _ = drum_model(2, WHEAT, D, n, omega, initial=dict(x=b.finalize(lo, hi).x), **kw)
            mixed = premix(mixer.finalize(lo, hi), p["premix_rotations"] * 60.0, dt=ctx.dt, log=ctx.log,
                           unsafe=ctx.unsafe)
            b, _ = drum_model(2, WHEAT, D, n, 0.0, initial=dict(x=mixed["x"]), **kw)
    x = b.finalize(lo, hi).x
    inlet = None
    if p["inlet"].strip().lower() != "auto":
        inlet = tuple(parse_floats(p["inlet"], "inlet"))
        if len(inlet) != 2:
            raise SSFInputError(f"scene parameter inlet = {p['inlet']!r}; allowed: 'auto' or 'x,z' in m")
    near = np.abs(x[:, 0]) < WHEAT.d_p
    z_top = (x[near, 1].max() if near.any() else x[:, 1].max()) + WHEAT.radius
    sensors = tuple((f"T{k + 1}", (0.0, z_top - dz)) for k, dz in enumerate(parse_floats(p["sensor_depths"], "sensor_depths")))
    hours = tuple(parse_floats(p["snapshot_hours"], "snapshot_hours")) if p["snapshot_hours"].strip() else ()
    gas = GasParams(M=M, aeration=aeration, T_in_K=p["T_in"] + ZERO_C_K, rh_in=p["rh_in"], inlet_xz_m=inlet,
                    inlet_cells=p["inlet_cells"], k_scaling=p["k_scaling"], solver=p["solver"],
                    drum_length_m=p["length"])
    params = TwoPhaseParams(drum_radius_m=R, T_init_K=p["T_bed"] + ZERO_C_K, T_wall_K=p["T_wall"] + ZERO_C_K,
                            gas=gas, growth=GrowthParams() if p["growth"] else None, method=p["method"],
                            tol=p["tol"], dt_max_s=p["dt_max"], sample_s=p["sample"], isothermal=p["optimum"],
                            snapshot_hours=hours, maps_every_h=p["maps_every"], sensors=sensors)
    module = TwoPhaseModule(params, T_opt_K=p["T_bed"] + ZERO_C_K)
    b.add_module(module)
    b.info["title"] = f"ssf_drum D={D} m, {p['aeration']} h:L/min"
    model = b.finalize(lo, hi)
    T0 = p["T_bed"]
    return Setup(model=model, view=View(2, lo, hi, width_px=480), omega=None,
                 simulation=partial(FrozenSimulation, time_step_s=p["sample"]),
                 color=("ssf", "T_C", min(T0, p["T_in"]) - 1.0, max(T0, p["T_wall"]) + 10.0),
                 parameters_si={"diameter_m": D, "length_m": p["length"], "fill": eps, "n_particles": model.n_grains,
                                "M": M, "aeration": aeration.describe(), "T_wall_K": params.T_wall_K,
                                "T_in_K": gas.T_in_K, "sensors_m": {k: list(v) for k, v in sensors},
                                "bed": p["particles"] or f"drum2d settled, premixed {p['premix_rotations']} rot at 1 rpm"})
