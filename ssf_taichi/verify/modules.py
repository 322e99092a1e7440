"""Case family: the scalar-field modules (docs/model.md sections 5-6): heat exchange and water balance.

Both cases run on frozen beds (ssf_taichi.trajectory.FrozenSimulation: the grains do not move
and no DEM kernel runs), so the error measured is the module's own.

Heat (two grains in contact, adiabatic, thesis alpha(T) = 0.0113 + 9e-5 (T - 273.15 K) 1/s):
the pair's mean temperature is conserved, so alpha is constant and the exact solution is
dT(t) = dT0 exp(-2 alpha(T_mean) t); the explicit update gives dT0 (1 - 2 alpha dt_h)^n, a
first-order error -2 alpha^2 t dt_h. Knob: the heat step dt_h, and the DEM precision (f32/f64;
the module keeps T in float64 whatever it is). A numpy emulation shows what a float32
temperature field updated at the DEM step would do (docs/model.md section 5.2: increments of ~1e-6 K on
300 K are below half a float32 ulp and are lost).
Water (a hex patch of grains on a floor, sprayed from above for the whole run): water is
conserved exactly by construction, so the reference is the sprayed volume rate x t (analytic);
the error is |absorbed + free - rate t| / (rate t) at the end of a long run, against the water
step dt_w and the DEM precision.
Timings: wall seconds of the run after the first module update (which compiles the module's
kernels), so JIT is excluded; ti.sync() before the clock stops.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..material import WHEAT
from ..walls import Plane
from .common import CaseSkipped, case_result, fine_order, fmt, register
from .report import loglog_plot

T_MEAN = 303.15   # K
DT0 = 10.0        # K, initial temperature difference
DEM_DT = 2.085917722221276e-05  # s, the default DEM step (wheat, no rotation)


def _import(name):
    import importlib
    try:
        return importlib.import_module(f"ssf_taichi.modules.{name}")
    except ImportError as e:
        raise CaseSkipped(f"ssf_taichi.modules.{name} is not available ({e})") from None


def _frozen(x, modules, walls=(), pad=0.02, time_step_s=1e-3):
    from ..trajectory import frozen_bed
    return frozen_bed(x, modules, walls, pad=pad, time_step_s=time_step_s)


def _timed_run(sim, first_s: float, total_s: float) -> float:
    """Run `first_s` untimed (compiles the module kernels), then time the rest (s)."""
    import taichi as ti
    sim.run(first_s)
    ti.sync()
    t0 = time.perf_counter()
    sim.run(total_s - first_s)
    ti.sync()
    return time.perf_counter() - t0


# -- heat ----------------------------------------------------------------------------------

def heat_run(dt_h: float, t_end: float, precision: str, ctx) -> dict:
    heat_mod = _import("heat")
    ctx.init(precision)
    p = heat_mod.HeatParams(dt_h_s=dt_h)
    alpha = float(p.alpha(T_MEAN))
    heat = heat_mod.HeatModule(p, T0_K=[T_MEAN + DT0 / 2, T_MEAN - DT0 / 2])
    sim = _frozen([[0.0, 0.0], [0.999 * WHEAT.d_p, 0.0]], [heat], time_step_s=dt_h)
    wall = _timed_run(sim, dt_h, t_end)
    T = heat.temperatures()
    ratio = (T[0] - T[1]) / DT0
    exact = math.exp(-2 * alpha * t_end)
    n = heat.steps
    discrete = (1 - 2 * alpha * dt_h) ** n
    return dict(dt_h_s=dt_h, precision=precision, t_end_s=t_end, steps=n, alpha_per_s=alpha,
                wall_s=wall, ratio=ratio, exact=exact, rel_err=ratio / exact - 1,
                rel_err_vs_scheme=ratio / discrete - 1, predicted_rel_err=-2 * alpha ** 2 * t_end * dt_h,
                energy_rel_err=float(T.sum() / (2 * T_MEAN) - 1))


def emulate_heat(h: float, t_end: float, dtype, alpha: float) -> float:
    """Relative error of dT(t_end) when a T field of `dtype` is updated every h seconds."""
    T = np.array([T_MEAN + DT0 / 2, T_MEAN - DT0 / 2], dtype=dtype)
    a, hh = dtype(alpha), dtype(h)
    for _ in range(int(round(t_end / h))):
        flux = a * (T[1] - T[0]) * hh
        T[0] = T[0] + flux
        T[1] = T[1] - flux
    return float((float(T[0]) - float(T[1])) / DT0 / math.exp(-2 * alpha * t_end) - 1)


@register("heat", "Heat exchange of two grains: error against the heat step and precision", order=50)
def heat_case(ctx) -> dict:
    _import("heat")
    lv = ctx.level
    t_end = {"smoke": 20.0, "quick": 60.0, "full": 300.0}[lv]
    hs = {"smoke": (1.0, 0.1), "quick": (1.0, 0.3, 0.1, 0.03), "full": (2.0, 1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.01)}[lv]
    h32 = {"smoke": (0.1,), "quick": (1.0, 0.1), "full": (1.0, 0.1, 0.01)}[lv]
    runs = [heat_run(h, t_end, "f64", ctx) for h in hs] + [heat_run(h, t_end, "f32", ctx) for h in h32]
    ctx.init("f64")
    alpha = runs[0]["alpha_per_s"]
    # what float32 arithmetic in the temperature field itself would do (numpy emulation)
    emu_t = 1.0
    exact = math.exp(-2 * alpha * emu_t)
    emu = []
    for name, h in (("DEM step", DEM_DT), ("heat step 0.1 s", 0.1)):
        for dtype in (np.float32, np.float64):
            err = emulate_heat(h, emu_t, dtype, alpha)
            emu.append(dict(step=name, h_s=h, dtype=dtype.__name__, rel_err_change=err,
                            captured_change=(1 - (1 + err) * exact) / (1 - exact)))
    res = case_result(
        "Two-grain heat exchange: error against the heat step and precision",
        "dT(t) = dT0 exp(-2 alpha t) with alpha = alpha(T_mean) constant (the pair's mean "
        "temperature is conserved); the explicit scheme's own value dT0 (1 - 2 alpha dt_h)^n is "
        "given as a check of the module's arithmetic.",
        "heat step dt_h (s); DEM precision f32/f64 (the module's T field is float64 in both)")
    res["tables"].append(dict(
        title=f"Two grains, T0 = {T_MEAN - 273.15 + DT0 / 2:.1f} / {T_MEAN - 273.15 - DT0 / 2:.1f} degC, "
              f"alpha = {fmt(alpha, 4)} 1/s, t = {t_end:g} s (2 alpha t = {2 * alpha * t_end:.3g})",
        columns=["dt_h (s)", "DEM precision", "heat steps", "wall (s)", "rel. error of dT(t)",
                 "expected -2 alpha^2 t dt_h", "vs the explicit scheme", "sum T drift (rel)"],
        rows=[[fmt(r["dt_h_s"]), r["precision"], fmt(r["steps"]), fmt(r["wall_s"]), fmt(r["rel_err"]),
               fmt(r["predicted_rel_err"]), fmt(r["rel_err_vs_scheme"]), fmt(r["energy_rel_err"])] for r in runs]))
    res["tables"].append(dict(
        title=f"A temperature field in float32 (numpy emulation, same update, {emu_t:g} s)",
        columns=["update step", "h (s)", "arithmetic", "rel. error of dT", "share of the true change captured"],
        rows=[[e["step"], fmt(e["h_s"]), e["dtype"], fmt(e["rel_err_change"]), fmt(e["captured_change"])]
              for e in emu]))
    f64 = [r for r in runs if r["precision"] == "f64"]
    order = fine_order([r["dt_h_s"] for r in f64], [r["rel_err"] for r in f64])
    series = {p: ([r["wall_s"] for r in runs if r["precision"] == p],
                  [abs(r["rel_err"]) for r in runs if r["precision"] == p]) for p in ("f64", "f32")}
    series_h = {p + " DEM": ([r["dt_h_s"] for r in runs if r["precision"] == p],
                             [abs(r["rel_err"]) for r in runs if r["precision"] == p]) for p in ("f64", "f32")}
    pdir = ctx.plot_dir
    res["plots"] += [
        loglog_plot(pdir / "heat_error_vs_walltime.png", series, "wall time (s), JIT excluded",
                    "|relative error of dT(t)|", "Heat exchange: error against run time"),
        loglog_plot(pdir / "heat_error_vs_step.png", series_h, "heat step dt_h (s)",
                    "|relative error of dT(t)|", "Heat exchange: error against the heat step",
                    vlines={"thesis max 0.1 s": 0.1}),
    ]
    at01 = [r for r in f64 if abs(r["dt_h_s"] - 0.1) < 1e-12]
    res["headline_text"] = [dict(
        text=f"heat exchange (two grains, {t_end:g} s): observed order {fmt(order, 3)} in dt_h; relative "
             f"error {fmt(at01[0]['rel_err'], 2) if at01 else '-'} at dt_h = 0.1 s; float32 DEM gives the same "
             f"(T stays float64); a float32 T field updated at the DEM step captures "
             f"{fmt([e for e in emu if e['dtype'] == 'float32' and e['step'] == 'DEM step'][0]['captured_change'], 2)} "
             "of the true change", key=None, value=None)]
    res["headline"] = dict(order=order, rel_err_dt_h_0_1=at01[0]["rel_err"] if at01 else None)
    res["data"] = dict(runs=runs, emulation=emu, order=order)
    res["notes"] += [
        "The module integrates up to the requested time in whole heat steps; the DEM time "
        "resolution of the frozen bed is set to dt_h.",
        "Stability: dt_h * sum(alpha) < 1 is checked a priori by the module (6 contacts in 2D at "
        "the hottest temperature in play) and at run time.",
    ]
    return res


# -- water ---------------------------------------------------------------------------------

def _patch(nx, ny, s=0.999 * WHEAT.d_p):
    d = WHEAT.d_p
    return np.array([[i * s + (j % 2) * s / 2, d / 2 * 0.999 + j * s * math.sqrt(3) / 2]
                     for j in range(ny) for i in range(nx)])


def water_run(dt_w: float, t_end: float, precision: str, ctx, n_samples: int = 8) -> dict:
    water_mod = _import("water")
    spray_mod = _import("spray")
    ctx.init(precision)
    x = _patch(10, 6)
    rate = 1.5e-9  # m^3/s over 60 grains (the thesis' 2D spray rate per grain, roughly)
    sp = spray_mod.SprayParams(rate_m3_s=rate, nozzle=(float(x[:, 0].mean()), float(x[:, 1].max() + 0.05)))
    w = water_mod.WaterModule(water_mod.WaterParams(spray=sp, dt_w_s=dt_w))
    floor = Plane((0.0, 0.0), (0.0, 1.0), name="floor")
    sim = _frozen(x, [w], walls=[floor], pad=0.1, time_step_s=dt_w)
    import taichi as ti
    sim.run(dt_w)
    series, wall = [], 0.0
    marks = np.linspace(dt_w, t_end, n_samples + 1)
    for a, b in zip(marks[:-1], marks[1:]):
        ti.sync()
        t0 = time.perf_counter()
        sim.run(b - a)
        ti.sync()
        wall += time.perf_counter() - t0
        tot = w.totals()
        ref = rate * sim.t
        series.append(dict(t_s=sim.t, err_vs_rate=abs(tot["absorbed_m3"] + tot["free_m3"] - ref) / ref,
                           module_balance=tot["balance_rel_error"]))
    tot = w.totals()
    return dict(dt_w_s=dt_w, precision=precision, t_end_s=sim.t, steps=w.steps, wall_s=wall,
                sprayed_m3=tot["sprayed_m3"], deposited_m3=tot["deposited_m3"], absorbed_m3=tot["absorbed_m3"],
                free_m3=tot["free_m3"], err_vs_rate=series[-1]["err_vs_rate"],
                module_balance_rel_error=tot["balance_rel_error"], series=series,
                mean_uL_per_grain=(tot["absorbed_m3"] + tot["free_m3"]) / len(x) / 1e-9)


@register("water", "Water balance over a long sprayed run", order=60)
def water_case(ctx) -> dict:
    _import("water")
    _import("spray")
    lv = ctx.level
    t_end = {"smoke": 20.0, "quick": 120.0, "full": 480.0}[lv]
    ws = {"smoke": (1.0,), "quick": (1.0, 0.25), "full": (1.0, 0.5, 0.25, 0.1)}[lv]
    w32 = {"smoke": (), "quick": (1.0,), "full": (1.0, 0.1)}[lv]
    runs = [water_run(h, t_end, "f64", ctx) for h in ws] + [water_run(h, t_end, "f32", ctx) for h in w32]
    ctx.init("f64")
    res = case_result(
        "Water balance over a long sprayed run",
        "Sprayed volume rate x t (analytic; the spray runs for the whole run and every ray hits a "
        "grain); the module's own balance compares absorbed + free with the deposited volume.",
        "water step dt_w (s), DEM precision f32/f64 (the module's volumes are float64 in both), run length")
    res["tables"].append(dict(
        title=f"60 grains on a floor, spray 1.5e-9 m^3/s from above, {t_end:g} s",
        columns=["dt_w (s)", "DEM precision", "water steps", "wall (s)", "absorbed+free (uL/grain)",
                 "|abs+free - rate t| / (rate t)", "module balance_rel_error"],
        rows=[[fmt(r["dt_w_s"]), r["precision"], fmt(r["steps"]), fmt(r["wall_s"]), fmt(r["mean_uL_per_grain"]),
               fmt(r["err_vs_rate"]), fmt(r["module_balance_rel_error"])] for r in runs]))
    series = {f"dt_w {fmt(r['dt_w_s'])} s {r['precision']}": ([s["t_s"] for s in r["series"]],
                                                          [max(s["err_vs_rate"], 1e-17) for s in r["series"]])
              for r in runs}
    series_t = {p: ([r["wall_s"] for r in runs if r["precision"] == p],
                    [max(r["err_vs_rate"], 1e-17) for r in runs if r["precision"] == p]) for p in ("f64", "f32")}
    pdir = ctx.plot_dir
    res["plots"] += [
        loglog_plot(pdir / "water_balance_vs_time.png", series, "simulated time (s)",
                    "|absorbed + free - rate t| / (rate t)", "Water balance error during the run"),
        loglog_plot(pdir / "water_balance_vs_walltime.png", series_t, "wall time (s), JIT excluded",
                    "relative balance error at the end", "Water balance: error against run time"),
    ]
    worst = max(r["err_vs_rate"] for r in runs)
    res["headline_text"] = [dict(text=f"water balance after {t_end:g} s of spraying: relative error at most "
                                      f"{fmt(worst, 2)} (float64 volumes, also under float32 DEM)",
                                 key=None, value=worst)]
    res["headline"] = dict(worst_rel_error=worst)
    res["data"] = dict(runs=runs)
    res["notes"] += ["Errors of 1e-16..1e-14 are round-off: the scheme conserves water exactly.",
                     "1e-17 is plotted where the error is exactly 0."]
    return res
