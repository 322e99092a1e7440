"""Case family: breaking of a hyphal bond pulled at constant speed (docs/model.md section 7.1).

System: one 2D simulation without gravity holds M independent bonded pairs (rows 3 d apart),
each pair separating at relative speed U (grains at -U/2 and +U/2) with strength F_t and gap
g_b (sd 0: every bond equal). Pair k starts at surface gap y0_k = U dt (k + 1/2) / M, so the
runs sample the phase of the breaking within a step uniformly.
Reference (analytic, the bond is a linear spring k_b = F_t / g_b on the reduced mass m/2 while
0 < y <= g_b; w^2 = k_b / m_eff): y(t) = A sin(w t + phi), A = sqrt(y0^2 + (U/w)^2),
phi = atan2(y0 w, U); the bond breaks when y passes g_b: t_b = (asin(g_b / A) - phi) / w, and
the pair then flies apart at v_out = A w cos(w t_b + phi).
Measured: the recorded breaking time (the start of the first step whose gap exceeds g_b) and
the separation speed after breaking. Knob: dt from t_b/5 to t_b/400. The breaking time is
detected on the step grid, so its error is first order (at most one step); the speed error
comes from the force acting up to that step.
"""
from __future__ import annotations

import math
import time

import numpy as np
import taichi as ti

from ..material import WHEAT
from ..model import ModelBuilder
from .common import case_result, fine_order, fmt, observed_order, register, restore, snapshot
from .report import loglog_plot

U = 1.0          # m/s, separation speed
F_T = 0.0189     # N, the thesis' middle strength
GAP = 1e-3       # m
N_SMOKE = (10, 40, 100)
N_QUICK = (5, 10, 20, 40, 100, 200, 400)
N_FULL = (5, 7, 10, 14, 20, 28, 40, 57, 80, 100, 141, 200, 283, 400)


def analytic(y0: float, mat=WHEAT, u: float = U, ft: float = F_T, gap: float = GAP) -> tuple[float, float]:
    """(breaking time s, separation speed after it m/s) for a pair starting at gap y0 (m)."""
    w = math.sqrt(ft / gap / (mat.mass / 2))
    A = math.hypot(y0, u / w)
    phi = math.atan2(y0 * w, u)
    t_b = (math.asin(gap / A) - phi) / w
    return t_b, A * w * math.cos(w * t_b + phi)


def run_pairs(dt: float, M: int, repeats: int = 1) -> dict:
    from ..engine import Simulation
    from ..modules.bonds import BondModule, BondParams
    mat = WHEAT
    d = mat.d_p
    y0 = U * dt * (np.arange(M) + 0.5) / M
    b = ModelBuilder(2, mat, gravity=0.0)
    z = 3 * d * np.arange(M)
    b.add_grains(np.stack([-0.5 * (d + y0), z], 1), v=np.tile([-0.5 * U, 0.0], (M, 1)))
    b.add_grains(np.stack([0.5 * (d + y0), z], 1), v=np.tile([0.5 * U, 0.0], (M, 1)))
    mod = BondModule(BondParams(F_T, 0.0, GAP))
    b.add_module(mod)
    sim = Simulation(b.finalize((-0.02, -d), (0.02, 3 * d * M)), dt=dt, unsafe=True)
    ref = [analytic(y) for y in y0]
    t_ref = np.array([r[0] for r in ref])
    n_steps = int(1.5 * t_ref.max() / dt) + 4
    start = snapshot(sim)
    b0 = mod.bonds()
    sim.warmup()
    wall = math.inf
    for _ in range(max(1, repeats)):   # each repeat from the start state, bonds intact again
        restore(sim, start)
        mod.term.write(b0["i"], b0["j"], b0["strength"])
        ti.sync()
        t0 = time.perf_counter()
        sim.advance(n_steps, check=False)
        ti.sync()
        wall = min(wall, time.perf_counter() - t0)
    bonds = mod.bonds()
    order = np.argsort(bonds["i"])
    t_break = bonds["t_break"][order]
    v = sim.state()["v"]
    speed = v[M:, 0] - v[:M, 0]
    restore(sim, start)
    err_t = (t_break - t_ref) / t_ref
    err_v = (speed - np.array([r[1] for r in ref])) / U
    return dict(dt_s=dt, M=M, steps=n_steps, wall_s=wall, all_broken=bool(np.all(t_break >= 0)),
                t_ref_mean_s=float(t_ref.mean()), err_t_mean=float(np.mean(err_t)),
                err_t_max=float(np.max(np.abs(err_t))), err_v_mean=float(np.mean(err_v)),
                err_v_max=float(np.max(np.abs(err_v))))


@register("bonds", "Bond breaking: a pair pulled apart at constant speed", order=70)
def bonds_case(ctx) -> dict:
    ctx.init()
    t_b0, _ = analytic(0.0)
    Ns = {"smoke": N_SMOKE, "quick": N_QUICK, "full": N_FULL}[ctx.level]
    M = 8 if ctx.level == "smoke" else 32
    runs = [run_pairs(t_b0 / N, M, ctx.repeats) for N in Ns]
    dts = [r["dt_s"] for r in runs]
    order_t = observed_order(dts, [r["err_t_mean"] for r in runs])
    order_v = observed_order(dts, [r["err_v_mean"] for r in runs])
    res = case_result(
        "Bond breaking: a pair pulled apart at constant speed",
        "Linear bond spring k_b = F_t/g_b on m_eff = m/2: y = A sin(w t + phi); breaking when y passes "
        f"g_b (F_t {F_T * 1e3:g} mN, g_b {GAP * 1e3:g} mm, U {U:g} m/s; t_b = {fmt(t_b0)} s at y0 = 0)",
        "DEM step dt = t_b/N")
    res["tables"].append(dict(
        title=f"{M} pairs per run, breaking phase sampled uniformly within a step",
        columns=["N = t_b/dt", "dt (s)", "wall (s)", "mean rel. error t_break", "max |rel. error| t_break",
                 "mean error v_out / U", "max |error| v_out / U"],
        rows=[[fmt(t_b0 / r["dt_s"], 3), fmt(r["dt_s"]), fmt(r["wall_s"]), fmt(r["err_t_mean"]), fmt(r["err_t_max"]),
               fmt(r["err_v_mean"]), fmt(r["err_v_max"])] for r in runs]))
    pdir = ctx.plot_dir
    res["plots"] += [
        loglog_plot(pdir / "bonds_break_time_vs_dt.png",
                    {"max |rel. error| t_break": (dts, [max(r["err_t_max"], 1e-17) for r in runs]),
                     "|mean rel. error| t_break": (dts, [max(abs(r["err_t_mean"]), 1e-17) for r in runs]),
                     "max |error| v_out/U": (dts, [max(r["err_v_max"], 1e-17) for r in runs])},
                    "dt (s)", "error", "Bond breaking time and exit speed against dt"),
        loglog_plot(pdir / "bonds_break_time_vs_walltime.png",
                    {"max |rel. error| t_break": ([r["wall_s"] for r in runs], [max(r["err_t_max"], 1e-17) for r in runs])},
                    "wall time (s), JIT excluded", "error", "Bond breaking: error against run time"),
    ]
    k100 = min(range(len(runs)), key=lambda k: abs(t_b0 / runs[k]["dt_s"] - 100))
    r100 = runs[k100]
    res["headline"] = dict(err_t_max_at_tb_over_100=r100["err_t_max"], order_t=fine_order(dts, [r["err_t_max"] for r in runs]),
                           all_broken=all(r["all_broken"] for r in runs))
    res["headline_text"] = [dict(text=f"breaking time at dt = t_b/{fmt(t_b0 / r100['dt_s'], 3)}: max relative error "
                                      f"{fmt(r100['err_t_max'], 2)} (first order: detected on the step grid)",
                                 key=None, value=r100["err_t_max"])]
    res["data"] = dict(runs=runs, order_t=order_t, order_v=order_v, t_b0_s=t_b0)
    res["notes"] += ["The default DEM step of the drum scenes (2.09e-5 s) is t_b/54 for this pair; at the "
                     "thesis strengths a bond breaks within one step of the analytic time."]
    return res
