"""Case family: the gas-phase Darcy pressure solver (ssf_taichi/twophase/darcy.py, thesis ch. 7
Eqs. 1-3): Jacobi (Taichi kernel) against AMG-preconditioned CG, true error against work.

System: the drum-like domain `darcy.drum_kind(M)` (disk of radius M/2 - 1 cells, bed below the
horizontal line at 1/3 fill, HEADSPACE above it at P = 0, one INLET cell at P = 1 at the bed
centroid) for M = 16 .. 256. Reference: the direct SuperLU solution of the same discrete system
(round-off exact). Knob: the stop tolerance tol = 1e-2 .. 1e-10 of `solve_pressure` (true
relative residual AND error estimate <= tol). Measured: iterations, wall time (JIT excluded),
work (cell-update equivalents), the true max error |P - P_direct| / P_inlet and the solver's own
error estimate. Jacobi records every tolerance along one run (`darcy.jacobi_checkpoints`; time
since its start); AMG solves once per tolerance. Growth with M: least-squares exponent of the
time (and work) to reach tol = 1e-8 against M over the three largest grids (Jacobi ~ M^4: M^2
cells x M^2 sweeps; AMG ~ M^2). Jacobi is capped at `JACOBI_CAP` sweeps per level (reported).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .common import case_result, fmt, register
from .report import loglog_plot

TOLS = (1e-2, 1e-4, 1e-6, 1e-8, 1e-10)
M_LEVEL = {"smoke": (16, 32), "quick": (16, 32, 64, 128), "full": (16, 32, 64, 128, 256)}
JACOBI_CAP = {"smoke": 200_000, "quick": 400_000, "full": 1_000_000}
FIT_TOL = 1e-8


def _fit(Ms, ys):
    """Least-squares exponent of y against M (None with fewer than 2 positive points)."""
    pts = [(m, y) for m, y in zip(Ms, ys) if y is not None and y > 0]
    if len(pts) < 2:
        return None
    return float(np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0])


def run_grid(M: int, level: str, repeats: int) -> dict:
    from ..twophase import darcy as D
    kind = D.drum_kind(M)
    ref = D.solve_pressure(kind, "direct")
    n_bed = ref.n_bed
    rows = []
    jrep = repeats if M <= 64 else 1
    best, capped = None, None
    for _ in range(max(1, jrep)):       # deterministic sweeps: the repeats differ in time only
        rec, cap = D.jacobi_checkpoints(kind, TOLS, max_iter=JACOBI_CAP[level])
        if best is None or (rec and best and rec[-1]["seconds"] < best[-1]["seconds"]):
            best, capped = rec, cap
    for r in best:
        err = float(np.abs(r["P"] - ref.P).max())
        rows.append(dict(method="jacobi", tol=r["tol"], iterations=r["iterations"], seconds=r["seconds"],
                         work=float(r["iterations"] * n_bed), residual=r["residual"],
                         error_estimate=r["error_estimate"], true_error=err,
                         last_increment=r["last_increment"]))
    D.solve_pressure(kind, "amg", tol=TOLS[0])     # first-call costs (imports, page faults) off the clock
    for tol in TOLS:
        secs = math.inf
        for _ in range(max(1, repeats)):
            s = D.solve_pressure(kind, "amg", tol=tol)
            secs = min(secs, s.seconds)
        rows.append(dict(method="amg", tol=tol, iterations=s.iterations, seconds=secs, work=s.work,
                         residual=s.residual, error_estimate=s.error_estimate,
                         true_error=float(np.abs(s.P - ref.P).max()), last_increment=None))
    return dict(M=M, n_bed=n_bed, direct_seconds=ref.seconds, direct_residual=ref.residual,
                jacobi_capped=capped, rows=rows)


@register("darcy", "Darcy pressure: Jacobi against AMG, true error vs work, M = 16-256", order=80)
def darcy_case(ctx) -> dict:
    ctx.init()
    Ms = M_LEVEL[ctx.level]
    grids = []
    for M in Ms:
        t0 = time.perf_counter()
        grids.append(run_grid(M, ctx.level, ctx.repeats))
        ctx.log(f"[darcy] M = {M}: {time.perf_counter() - t0:.1f} s")
    title = "Darcy pressure: Jacobi against AMG, true error vs work, M = 16-256"
    res = case_result(
        title,
        "Direct sparse LU (SuperLU) solution of the same 5-point system (Eq. 1: sum over non-OUTSIDE "
        "neighbours of (P_i - P_j) = 0) on the drum-like domain (disk, bed below the 1/3-fill line, "
        "INLET cell at the bed centroid, P_inlet = 1)",
        "stop tolerance tol (true relative residual and error estimate <= tol), grid size M")
    for g in grids:
        res["tables"].append(dict(
            title=f"M = {g['M']} ({g['n_bed']} BED cells; direct {fmt(g['direct_seconds'])} s)"
                  + (f"; Jacobi CAPPED: {g['jacobi_capped']}" if g["jacobi_capped"] else ""),
            columns=["method", "tol", "iterations", "wall (s)", "work (cell updates)", "residual",
                     "error estimate", "true max error", "estimate / true", "last increment"],
            rows=[[r["method"], fmt(r["tol"]), fmt(r["iterations"]), fmt(r["seconds"]), fmt(r["work"]),
                   fmt(r["residual"]), fmt(r["error_estimate"]), fmt(r["true_error"]),
                   fmt(r["error_estimate"] / r["true_error"]) if r["true_error"] > 0 else "-",
                   fmt(r["last_increment"])] for r in g["rows"]]))

    def at(g, method, tol=FIT_TOL):
        for r in g["rows"]:
            if r["method"] == method and r["tol"] == tol:
                return r
        return None

    fit_M = [g["M"] for g in grids[-3:]]
    growth = {}
    for method in ("jacobi", "amg"):
        rs = [at(g, method) for g in grids]
        growth[method] = dict(
            time_exponent=_fit(fit_M, [r["seconds"] if r else None for r in rs[-3:]]),
            work_exponent=_fit(fit_M, [r["work"] if r else None for r in rs[-3:]]),
            iterations=[r["iterations"] if r else None for r in rs],
            seconds=[r["seconds"] if r else None for r in rs])
    res["tables"].append(dict(
        title=f"Growth with M at tol = {FIT_TOL:g} (exponents: least squares over M = {fit_M})",
        columns=["method"] + [f"M = {g['M']} iterations / wall (s)" for g in grids] + ["time ~ M^a", "work ~ M^a"],
        rows=[[m] + [f"{fmt(i)} / {fmt(s)}" for i, s in zip(growth[m]["iterations"], growth[m]["seconds"])]
              + [fmt(growth[m]["time_exponent"]), fmt(growth[m]["work_exponent"])] for m in ("jacobi", "amg")]))

    pdir = ctx.plot_dir
    s_time, s_work = {}, {}
    for g in grids:
        for method, suffix in (("jacobi", ""), ("amg", " (AMG)")):
            rs = [r for r in g["rows"] if r["method"] == method]
            label = f"M = {g['M']}{suffix}"
            s_time[label] = ([r["seconds"] for r in rs], [max(r["true_error"], 1e-17) for r in rs])
            s_work[label] = ([r["work"] for r in rs], [max(r["true_error"], 1e-17) for r in rs])
    res["plots"] += [
        loglog_plot(pdir / "darcy_error_vs_walltime.png", s_time, "wall time (s), JIT excluded",
                    "true max error / P_inlet", "Darcy pressure: Jacobi (solid) vs AMG-CG (dashed)",
                    dashed_suffix="(AMG)"),
        loglog_plot(pdir / "darcy_error_vs_work.png", s_work, "work (cell-update equivalents)",
                    "true max error / P_inlet", "Darcy pressure: error against work", dashed_suffix="(AMG)"),
    ]
    honest = [r["error_estimate"] / r["true_error"] for g in grids for r in g["rows"] if r["true_error"] > 0]
    within = all(r["true_error"] <= 10 * r["tol"] for g in grids for r in g["rows"])
    big = grids[-1]
    jb, ab = at(big, "jacobi"), at(big, "amg")
    res["headline"] = dict(jacobi_time_exponent=growth["jacobi"]["time_exponent"],
                           amg_time_exponent=growth["amg"]["time_exponent"],
                           jacobi_work_exponent=growth["jacobi"]["work_exponent"],
                           amg_work_exponent=growth["amg"]["work_exponent"],
                           estimate_over_true_min=float(min(honest)) if honest else None,
                           true_error_within_10_tol=within,
                           jacobi_capped=[g["M"] for g in grids if g["jacobi_capped"]])
    txt = (f"Darcy pressure at M = {big['M']}, tol {FIT_TOL:g}: ")
    if jb and ab:
        txt += (f"Jacobi {fmt(jb['iterations'])} sweeps {fmt(jb['seconds'])} s, AMG-CG {ab['iterations']} "
                f"iterations {fmt(ab['seconds'])} s; ")
    txt += (f"time ~ M^{fmt(growth['jacobi']['time_exponent'], 2)} (Jacobi) vs "
            f"M^{fmt(growth['amg']['time_exponent'], 2)} (AMG)")
    res["headline_text"] = [dict(text=txt, key="jacobi_time_exponent", value=growth["jacobi"]["time_exponent"])]
    res["data"] = dict(grids=grids, growth=growth, tols=list(TOLS), fit_M=fit_M,
                       jacobi_cap=JACOBI_CAP[ctx.level])
    res["notes"] += [
        "Jacobi's error estimate is ||last increment|| rho/(1 - rho) with rho measured from the decay "
        "of the increments; the increment itself (last column) understates the true error by about "
        "1/(1 - rho) ~ M^2. AMG's estimate is the rigorous bound residual x max(A^-1 1).",
        "Jacobi times are along one run (time at which each tolerance was first met; best of the "
        "repeats for M <= 64, one run above); AMG times are separate solves (hierarchy set-up and the "
        "A^-1 bound included), best of the repeats.",
        f"Jacobi capped at {JACOBI_CAP[ctx.level]} sweeps at this level"
        + (f"; capped for M = {[g['M'] for g in grids if g['jacobi_capped']]}" if any(g["jacobi_capped"] for g in grids)
           else "; no grid reached the cap") + ".",
        "Exponents come from the three largest grids; small grids are dominated by per-call overhead.",
    ]
    return res
