"""Error of post-processing (scalar fields rerun on stored trajectories) against the coupled run.

Usage:  python benchmarks/postprocess_error.py [--seconds 60] [--rpm 1] [--record 0.5]

One case: drum2d (D = 0.3 m, fill 0.33, 1137 grains) at `rpm`, with heat (wall stepped from 20 to
40 degC at t = 0, alpha(T) law, dt_h = 0.1 s) and water (spray as in spray2d, dt_w = 1 s) coupled to
the DEM, and positions stored every `record` s. Then both modules are rerun, with the same
parameters, on the stored frames subsampled to 0.5, 1, 2 and 5 s (zero-order hold of the contact
set between frames, as the thesis did at 1 s), and compared with the coupled result at the end:
  heat:  RMS over grains of T_replay - T_coupled, relative to the mean temperature rise, and the
         error of the bed mean rise;
  water: RMS over grains of the total added water, relative to its mean, and the absorbed/free
         totals.
Prints one line per frame interval.
"""
from __future__ import annotations

import argparse
import math

import numpy as np


def build(rpm, record):
    from ssf_taichi.constants import THESIS_N_DRUM2D, THESIS_N_SPRAY_EXPERIMENT
    from ssf_taichi.drums import drum_model
    from ssf_taichi.material import WHEAT
    from ssf_taichi.modules.heat import HeatModule, HeatParams
    from ssf_taichi.modules.history import StepT
    from ssf_taichi.modules.spray import SprayParams
    from ssf_taichi.modules.water import ProfileParams, WaterModule, WaterParams
    from ssf_taichi.trajectory import TrajectoryRecorder
    n = THESIS_N_DRUM2D[(0.3, 0.33)]                       # 1137 grains (docs/model.md section 2.5)
    b, (lo, hi) = drum_model(2, WHEAT, 0.3, n, rpm * 2 * math.pi / 60, log=lambda s: None)
    hp = HeatParams(wall=StepT(293.15, 313.15, 0.0), T_init_K=293.15, walls=("mantle",))
    rate = 1.95e-6 * n / THESIS_N_SPRAY_EXPERIMENT[0.33]   # spray2d's rate (docs/model.md section 6.4)
    wp = WaterParams(spray=SprayParams(rate_m3_s=rate, walls=("mantle",)),
                     nopass_walls=("mantle",), profile=ProfileParams(radius_m=0.15))
    mods = [HeatModule(hp), WaterModule(wp), TrajectoryRecorder(record)]
    for m in mods:
        b.add_module(m)
    return b.finalize(lo, hi), hp, wp


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rpm", type=float, default=1.0)
    ap.add_argument("--record", type=float, default=0.5)
    ap.add_argument("--save", default="", help="folder to keep the trajectory in")
    a = ap.parse_args()
    from ssf_taichi import runtime
    runtime.init("cpu", "f64")
    from ssf_taichi.engine import Simulation
    from ssf_taichi.modules.heat import HeatModule
    from ssf_taichi.modules.water import WaterModule
    from ssf_taichi.trajectory import Trajectory, replay
    model, hp, wp = build(a.rpm, a.record)
    sim = Simulation(model)
    sim.run(a.seconds)
    heat, water, rec = model.modules
    T_c = heat.temperatures()
    V_c = sum(water.volumes())
    traj = rec.trajectory()
    if a.save:
        traj.save(f"{a.save}/trajectory.npz")
    rise = T_c.mean() - hp.T_init_K
    print(f"coupled {a.seconds} s at {a.rpm} rpm: bed mean rise {rise:.4f} K, water {V_c.sum() * 1e6:.4f} mL "
          f"(abs {water.totals()['absorbed_m3'] * 1e6:.4f}, free {water.totals()['free_m3'] * 1e6:.4f}), "
          f"{len(traj.times_s)} frames every {traj.interval_s:g} s")
    for every in (0.5, 1.0, 2.0, 5.0):
        k = max(1, int(round(every / traj.interval_s)))
        sub = Trajectory(traj.times_s[::k], traj.x[::k], traj.radius)
        h2, w2 = HeatModule(hp), WaterModule(wp)
        replay(model, sub, [h2, w2], duration_s=a.seconds)
        T_r = h2.temperatures()
        V_r = sum(w2.volumes())
        t_rms = float(np.sqrt(((T_r - T_c) ** 2).mean()) / rise)
        t_mean = float((T_r.mean() - T_c.mean()) / rise)
        v_rms = float(np.sqrt(((V_r - V_c) ** 2).mean()) / V_c.mean())
        ta, tr = water.totals(), w2.totals()
        print(f"frames every {every:g} s: heat RMS {100 * t_rms:.2f} % of the mean rise, bed mean rise "
              f"{100 * t_mean:+.3f} %; water RMS {100 * v_rms:.2f} % of the mean, absorbed "
              f"{100 * (tr['absorbed_m3'] / ta['absorbed_m3'] - 1):+.3f} %, free "
              f"{100 * (tr['free_m3'] / ta['free_m3'] - 1) if ta['free_m3'] else 0.0:+.3f} %")


if __name__ == "__main__":
    main()
