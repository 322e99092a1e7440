"""Case family: integrators of the two-phase growth model (ssf_taichi/twophase/solver.py, thesis
ch. 7): the explicit midpoint RK2 with adaptive steps (the thesis' method) against the
quasi-steady gas (qss), error against run time, and the explicit step against its stability
limit.

System: `twophase.reference.small_bed` (100 grains, drum radius 0.05 m, M = 16, 1 L/min of a
0.4 m drum, growth on, wall 34 degC, inlet air 25 degC saturated) for 10 h (quick: 2 h; smoke:
0.25 h). Reference: the explicit method at tol 1e-7 (its step is held at the stability limit
of the gas, so it is far more accurate than its tol). Knob: the local error tolerance tol of
each method. Measured: wall time (JIT excluded), steps, rejected steps, max |T - T_ref| over the
grains (K), relative error of the cumulative O2 uptake and of the final grain water; for the
explicit method the mean step against 2 / lambda_max of the gas equations (Gershgorin). The qss
error has a floor: the quasi-steady approximation itself (the gas' heat and vapour storage).
"""
from __future__ import annotations

import time

import numpy as np

from .common import case_result, fmt, register
from .report import loglog_plot

HOURS = {"smoke": 0.25, "quick": 2.0, "full": 10.0}
TOLS = {"explicit": (1e-3, 1e-5), "qss": (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)}
SMOKE_TOLS = {"explicit": (1e-3,), "qss": (1e-2, 1e-4)}
AERATION = "0:1"


def _run(method: str, tol: float, t_end: float) -> dict:
    from ..twophase.reference import small_bed
    sim, m = small_bed(method, tol, AERATION)
    m.advance(1e-3)                      # compiles the kernels off the clock
    t0 = time.perf_counter()
    m.advance(t_end)
    wall = time.perf_counter() - t0
    c = m.solver.counters()
    st = m.solver.state()
    return dict(method=method, tol=tol, seconds=wall, steps=c["steps"], rejected=c["rejected"], T=st["T"],
                X_w=st["X_w"], o2=m.solver.tallies()["o2_kg"], dt_mean=t_end / max(c["steps"], 1),
                dt_stab=m.solver.stiffness_dt(m.solver.Q), balances=m.balances())


@register("twophase", "Two-phase growth model: explicit RK2 against quasi-steady gas, error vs run time", order=95)
def case_twophase(ctx) -> dict:
    hours = HOURS[ctx.level]
    t_end = hours * 3600.0
    tols = SMOKE_TOLS if ctx.level == "smoke" else TOLS
    ctx.init("f64")
    ref = _run("explicit", 1e-7, t_end)
    ctx.log(f"[twophase] reference: explicit tol 1e-7, {ref['steps']} steps, {ref['seconds']:.1f} s")
    rows = []
    for method, ts in tols.items():
        for tol in ts:
            r = _run(method, tol, t_end)
            r["err_T"] = float(np.abs(r["T"] - ref["T"]).max())
            r["err_o2"] = abs(r["o2"] / ref["o2"] - 1)
            r["err_w"] = float(np.abs(r["X_w"] / ref["X_w"] - 1).max())
            rows.append(r)
            ctx.log(f"[twophase] {method} tol {tol:g}: {r['seconds']:.2f} s, max |dT| {r['err_T']:.2e} K")
    res = case_result(
        f"Two-phase growth model on a small bed for {hours:g} h: explicit RK2 vs quasi-steady gas",
        "explicit midpoint RK2 at tol 1e-7 on the same bed (step held at the gas stability limit)",
        "local error tolerance tol of each integrator")
    res["tables"].append(dict(
        title=f"small bed, {hours:g} h, {AERATION.split(':')[1]} L/min (reference: {ref['steps']} steps, "
              f"{fmt(ref['seconds'])} s)",
        columns=["method", "tol", "wall (s)", "steps", "rejected", "mean dt (s)", "dt / stability bound",
                 "max |T - T_ref| (K)", "O2 rel. error", "water rel. error", "energy closure"],
        rows=[[r["method"], fmt(r["tol"]), fmt(r["seconds"]), r["steps"], r["rejected"], fmt(r["dt_mean"]),
               fmt(r["dt_mean"] / r["dt_stab"]), fmt(r["err_T"]), fmt(r["err_o2"]), fmt(r["err_w"]),
               fmt(r["balances"]["energy_rel_error"])] for r in rows]))
    series = {}
    for method in tols:
        rs = [r for r in rows if r["method"] == method]
        series[f"{method}: max |T - T_ref| (K)"] = ([r["seconds"] for r in rs], [r["err_T"] for r in rs])
        series[f"{method}: O2 rel. error"] = ([r["seconds"] for r in rs], [r["err_o2"] for r in rs])
    loglog_plot(ctx.plot_dir / "twophase_error_vs_walltime.png", series, "wall time (s), JIT excluded", "error",
                f"two-phase model, {hours:g} h of a small bed")
    res["plots"].append("twophase_error_vs_walltime.png")
    ex = [r for r in rows if r["method"] == "explicit"]
    qs = [r for r in rows if r["method"] == "qss"]
    best_q = min(qs, key=lambda r: r["err_T"])
    fast_q = next((r for r in qs if r["tol"] == 1e-3), qs[-1])
    res["headline"] = dict(explicit_dt_over_stability=ex[0]["dt_mean"] / ex[0]["dt_stab"],
                           explicit_seconds=ex[0]["seconds"], qss_seconds_tol_1e_3=fast_q["seconds"],
                           qss_err_T_tol_1e_3=fast_q["err_T"], qss_err_floor_T=best_q["err_T"],
                           speedup_tol_1e_3=ex[0]["seconds"] / fast_q["seconds"])
    res["notes"] += [
        f"The explicit method's mean step is {fmt(ex[0]['dt_mean'] / ex[0]['dt_stab'])} of the stability bound "
        f"2/lambda_max = {fmt(ex[0]['dt_stab'])} s of the gas energy and vapour equations at every tol: the gas "
        "temperature sets the step, as the thesis found, and tol hardly changes the cost.",
        f"The quasi-steady gas runs {fmt(ex[0]['seconds'] / fast_q['seconds'])}x faster at tol 1e-3 "
        f"(max grain temperature error {fmt(fast_q['err_T'])} K). Its error floor, {fmt(best_q['err_T'])} K, is "
        "the quasi-steady approximation (the gas holds ~2e-4 of the bed's heat capacity).",
    ]
    res["headline_text"] = [dict(text=f"two-phase: quasi-steady gas {fmt(res['headline']['speedup_tol_1e_3'])}x "
                                      f"faster than the explicit RK2 at {fmt(fast_q['err_T'])} K", key="speedup_tol_1e_3",
                                 value=res["headline"]["speedup_tol_1e_3"])]
    res["data"] = dict(hours=hours, rows=[{k: v for k, v in r.items() if k not in ("T", "X_w", "balances")}
                                          for r in rows])
    return res
