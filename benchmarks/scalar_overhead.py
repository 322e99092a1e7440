"""Run-time overhead of the heat and water modules over the bare DEM.

Usage:  python benchmarks/scalar_overhead.py [--arch cpu] [--seconds-2d 2] [--n3d 36000]

Cases:
  drum2d  D = 0.3 m, fill 0.33, 1137 grains, 1 rpm: the bare model and the same model with
          HeatModule (dt_h = 0.1 s, wall step) + WaterModule (dt_w = 1 s, spraying) advance the
          same simulated time after a warm-up that compiled every kernel; best of two runs each.
  bed3d   36 000 grains on a cubic lattice in a box (floor and four side planes), 3D: a direct run
          of seconds of simulated time is too long on a laptop CPU, so the cost of one DEM step,
          one heat update and one water update (each with the grid refresh the engine does before
          a module update) is measured and the overhead follows as
              (c_heat / dt_h + c_water / dt_w) / (c_step / dt).
          The same per-call estimate is printed for drum2d as a cross-check of the direct figure.
Target: below 20 %. Timings depend on the machine and its load: compare on one machine.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np


def modules_2d(R, n):
    from ssf_taichi.modules.heat import HeatModule, HeatParams
    from ssf_taichi.modules.history import StepT
    from ssf_taichi.modules.spray import SprayParams
    from ssf_taichi.modules.water import ProfileParams, WaterModule, WaterParams
    heat = HeatModule(HeatParams(wall=StepT(293.15, 313.15, 0.0), T_init_K=293.15, walls=("mantle",)))
    water = WaterModule(WaterParams(spray=SprayParams(rate_m3_s=1.95e-6 * n / 86051, walls=("mantle",)),
                                    nopass_walls=("mantle",), profile=ProfileParams(radius_m=R)))
    return [heat, water]


def modules_3d():
    from ssf_taichi.modules.heat import HeatModule, HeatParams
    from ssf_taichi.modules.history import ConstantT
    from ssf_taichi.modules.water import WaterModule, WaterParams
    return [HeatModule(HeatParams(wall=ConstantT(313.15), T_init_K=293.15)), WaterModule(WaterParams())]


def per_call(sim, reps=5):
    """Seconds per DEM step and per module update (grid refresh included)."""
    import taichi as ti
    out = {}
    sim.advance(20, check=False)
    ti.sync()
    t0 = time.perf_counter()
    sim.integrator.steps(100)
    ti.sync()
    out["step"] = (time.perf_counter() - t0) / 100
    for m in sim.model.modules:
        if m.name == "water" and m.p.spray is not None:
            m.p = _with_spray_on(m.p)
        m.update(sim, m.t_int + m.interval_s, m.interval_s)   # compile
        t0 = time.perf_counter()
        for _ in range(reps):
            sim.refresh()
            m.update(sim, m.t_int + m.interval_s, m.interval_s)
        ti.sync()
        out[m.name] = (time.perf_counter() - t0) / reps
    return out


def _with_spray_on(p):
    import dataclasses
    return dataclasses.replace(p, spray=dataclasses.replace(p.spray, t_on_s=0.0, t_off_s=math.inf))


def overhead(c, dt, mods):
    per_s_dem = c["step"] / dt
    per_s_mod = sum(c[m.name] / m.interval_s for m in mods)
    return per_s_mod / per_s_dem


def drum2d(seconds):
    from ssf_taichi.drums import drum_model
    from ssf_taichi.engine import Simulation
    from ssf_taichi.material import WHEAT
    omega = 2 * math.pi / 60
    times = {}
    for label, with_mods in (("bare", False), ("heat+water", True)):
        b, (lo, hi) = drum_model(2, WHEAT, 0.3, 1137, omega, log=lambda s: None)
        mods = modules_2d(0.15, 1137) if with_mods else []
        for m in mods:
            b.add_module(m)
        sim = Simulation(b.finalize(lo, hi))
        sim.warmup()
        sim.advance(int(round(1.05 / sim.dt)))          # compile the modules too (first updates)
        best = math.inf
        for _ in range(2):
            t0 = time.perf_counter()
            sim.advance(int(round(seconds / sim.dt)))
            best = min(best, time.perf_counter() - t0)
        times[label] = best
        if with_mods:
            c = per_call(sim)
            est = overhead(c, sim.dt, mods)
    direct = times["heat+water"] / times["bare"] - 1
    print(f"drum2d 1137 grains, {seconds} s simulated: bare {times['bare']:.2f} s, heat+water "
          f"{times['heat+water']:.2f} s -> overhead {100 * direct:.2f} % (direct); per-call estimate "
          f"{100 * est:.2f} % (step {1e3 * c['step']:.3f} ms, heat update {1e3 * c['heat']:.2f} ms, "
          f"water update {1e3 * c['water']:.2f} ms)")
    return direct, est


def bed3d(n):
    from ssf_taichi.engine import Simulation
    from ssf_taichi.fill import lattice_in_box
    from ssf_taichi.material import WHEAT
    from ssf_taichi.model import ModelBuilder
    from ssf_taichi.walls import Plane
    d = WHEAT.d_p
    side = 0.2
    layers = math.ceil(n / (int(side / (1.04 * d)) ** 2)) + 1
    lo, hi = (0.0, 0.0, 0.0), (side, side, layers * 1.04 * d + 0.02)
    x = lattice_in_box(lo, hi, n, d)
    b = ModelBuilder(3, WHEAT)
    b.add_grains(x)
    for p, nrm, name in (((0, 0, 0), (0, 0, 1), "floor"), ((0, 0, 0), (1, 0, 0), "x0"),
                         ((side, 0, 0), (-1, 0, 0), "x1"), ((0, 0, 0), (0, 1, 0), "y0"),
                         ((0, side, 0), (0, -1, 0), "y1")):
        b.add_wall(Plane(p, nrm, name=name))
    mods = modules_3d()
    for m in mods:
        b.add_module(m)
    sim = Simulation(b.finalize(lo, hi, check_overlap=False))
    sim.warmup()
    sim.advance(int(round(0.05 / sim.dt)), check=False)   # let the lattice drop into contact
    c = per_call(sim)
    est = overhead(c, sim.dt, mods)
    print(f"bed3d {n} grains: DEM step {1e3 * c['step']:.2f} ms (dt {sim.dt:.3g} s), heat update "
          f"{1e3 * c['heat']:.2f} ms every {mods[0].interval_s} s, water update {1e3 * c['water']:.2f} ms "
          f"every {mods[1].interval_s} s -> overhead {100 * est:.3f} % (per-call estimate); "
          f"{mods[0].cs.n_pairs[None]} contacts")
    return est


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--seconds-2d", type=float, default=2.0)
    ap.add_argument("--n3d", type=int, default=36000)
    ap.add_argument("--skip-2d", action="store_true")
    a = ap.parse_args()
    from ssf_taichi import runtime
    runtime.init(a.arch, "f64")
    import taichi as ti
    print(f"arch {a.arch}, precision f64, taichi {ti.__version__}")
    if not a.skip_2d:
        drum2d(a.seconds_2d)
    if a.n3d:
        bed3d(a.n3d)


if __name__ == "__main__":
    main()
