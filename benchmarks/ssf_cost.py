"""Where the time of a two-phase run goes (thesis ch. 7 model, ssf_taichi/twophase) and how it
grows with the gas grid M and the number of grains N.

Beds: the ssf_drum scene's settled beds (premix_rotations 0, cached; D 0.3 m: N 1137; 0.6 m and
1.0 m: the scene's drum2d counts), frozen, with a TwoPhaseModule built from the scene's own
parameters (dataclasses.replace for M, gas=None, the method). Aeration: the thesis schedule
0:6,30:15 L/min scaled by (D / 0.3)^2, drum length 4/3 D (0.4 m at 0.3 m).
Cases:
  - D 0.3 m at M = 16, 32, 64, 128, method qss: pressure solve time (AMG as built by the
    module; direct and jacobi by darcy.solve_pressure on module.grid.kind), and the integration
    of `--hours` (default 45) h, timed after a JIT warm-up of the first `sample_s` (600 s);
  - the same bed with gas=None (grains only: conduction, wall, growth, evaporation into nothing):
    the difference of the per-step cost to the gas cases is the gas sweep (quasi-steady upwind
    sweep and the grain-gas exchange);
  - D 0.6 and 1.0 m at the auto M (32 D / 0.3), with and without gas;
  - method explicit on the 0.3 m bed at M 32: 60 s of simulated time at 6 L/min and at 15 L/min
    (after a 1 s warm-up), extrapolated to 45 h as 30 h at 6 plus 15 h at 15 L/min.
Columns: steps are accepted steps (rejected ones are counted separately and cost the same);
'wall s / 1000 steps' is the integration time (module.advance, which includes the read-out at
every sample) per 1000 accepted steps. Fitted exponents: log-log least squares of the cost per
step vs N (D series, gas and grains-only) and of the gas part (gas minus grains-only) vs the
number of gas cells (M series at N 1137, and the D series).

    python benchmarks/ssf_cost.py                      # ~10 min on 2 cores
    python benchmarks/ssf_cost.py --hours 5 --out outputs/ssf_cost
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
import traceback
from pathlib import Path

import numpy as np


def scene_bed(D: float, log=lambda *a: None):
    """(x, params, R) of the ssf_drum bed of diameter D (settled, premix 0), scene parameters."""
    from ssf_taichi.scene import Context, load_scene, resolve_params
    scene = load_scene("ssf_drum")
    s = (D / 0.3) ** 2
    params = resolve_params(scene, {"diameter": D, "length": 4.0 / 3.0 * D, "premix_rotations": 0.0,
                                    "aeration": f"0:{6 * s:.6g},30:{15 * s:.6g}"})
    setup = scene.build(params, Context(log=log))
    mod = [m for m in setup.model.modules if m.name == "ssf"][0]
    p = mod.p
    if getattr(p, "maps_every_h", 0.0):   # no maps movie frames (extra stops and read-outs)
        p = dataclasses.replace(p, maps_every_h=0.0)
    return np.asarray(setup.model.x, float)[:setup.model.n_grains], p, D / 2


def make(x, p, R):
    """Frozen bed with a TwoPhaseModule. No mantle wall object: the module finds its wall contacts
    from drum_radius_m, and the wall-overlap check of frozen_bed (0.1 d) refuses a few rim grains
    of the settled 0.6 and 1.0 m beds that the scene accepts. If the auto inlet (the bed centroid)
    falls into a cell without a grain (fine grids, M 128 at 0.3 m), the inlet is moved to the
    grain nearest to the centroid (returned note)."""
    from ssf_taichi.errors import SSFInputError
    from ssf_taichi.trajectory import frozen_bed
    from ssf_taichi.twophase.module import TwoPhaseModule
    m = TwoPhaseModule(p, T_opt_K=p.T_init_K)
    try:
        return frozen_bed(x, [m], time_step_s=p.sample_s), m, None
    except SSFInputError as e:
        if p.gas is None or p.gas.inlet_xz_m is not None or "inlet position" not in str(e):
            raise
        c = x.mean(0)
        xi = x[int(np.argmin(np.hypot(*(x - c).T)))]
        p = dataclasses.replace(p, gas=dataclasses.replace(p.gas, inlet_xz_m=(float(xi[0]), float(xi[1]))))
        m = TwoPhaseModule(p, T_opt_K=p.T_init_K)
        return (frozen_bed(x, [m], time_step_s=p.sample_s), m,
                f"auto inlet not in a bed cell; inlet at the grain nearest the centroid ({xi[0]:.4f}, {xi[1]:.4f}) m")


def integrate(m, t_warm: float, t_end: float, chunk: float):
    """Advance to t_warm (JIT), then time t_warm -> t_end in chunks. Returns a dict."""
    m.advance(t_warm)
    c0 = m.solver.counters()
    w0, t, err = time.perf_counter(), t_warm, None
    try:
        while t < t_end - 1e-9:
            t = min(t + chunk, t_end)
            m.advance(t)
    except Exception as e:   # e.g. grains-only bed leaving the Antoine range: keep what ran
        err = f"{type(e).__name__}: {str(e).splitlines()[0][:160]}"
    wall = time.perf_counter() - w0
    c1 = m.solver.counters()
    t_done = m.solver.t
    steps = c1["steps"] - c0["steps"]
    hours = (t_done - t_warm) / 3600.0
    return dict(wall_s=wall, steps=steps, rejected=c1["rejected"] - c0["rejected"], sim_h=hours,
                t_end_h=t_done / 3600.0, error=err,
                s_per_1000_steps=1000 * wall / steps if steps else math.nan,
                steps_per_h=steps / hours if hours > 0 else math.nan,
                s_per_h=wall / hours if hours > 0 else math.nan)


def pressure_times(m, solvers=("direct", "jacobi")):
    from ssf_taichi.twophase.darcy import solve_pressure
    out = {"amg": m.pressure.seconds}
    for meth in solvers:
        try:
            out[meth] = solve_pressure(m.grid.kind, method=meth, tol=m.p.gas.solver_tol).seconds
        except Exception as e:
            out[meth] = None
            out[meth + "_error"] = str(e).splitlines()[0][:160]
    return out


def fit(xs, ys):
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = np.isfinite(xs) & np.isfinite(ys) & (xs > 0) & (ys > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", help="folder for cost.json and cost.md (optional)")
    ap.add_argument("--hours", type=float, default=45.0, help="simulated hours of the qss cases")
    ap.add_argument("--Ms", default="16,32,64,128", help="gas grids of the 0.3 m bed")
    ap.add_argument("--diameters", default="0.3,0.6,1.0")
    ap.add_argument("--explicit-s", type=float, default=60.0, help="simulated seconds of the explicit cases")
    ap.add_argument("--no-jacobi", action="store_true", help="skip the Taichi Jacobi pressure solve")
    a = ap.parse_args(argv)
    from ssf_taichi import runtime
    runtime.init("cpu", "f64", seed=0)
    rows = []
    t_end = a.hours * 3600.0
    solvers = ("direct",) if a.no_jacobi else ("direct", "jacobi")

    def case(name, x, p, R, D, pressure=True):
        row = dict(case=name, D_m=D, N=len(x), M=p.gas.M if p.gas is not None else None, method=p.method)
        t0 = time.perf_counter()
        try:
            sim, m, note = make(x, p, R)
            if note:
                row["note"] = note
            row["build_s"] = m.build_s
            row["gas_cells"] = m.grid.n_cells if m.grid is not None else 0
            if m.grid is not None:
                row["bed_cells"] = int(m.grid.describe()["bed_cells"])
                row["grains_per_cell"] = float(m.grid.counts.mean())
                if pressure:
                    row["pressure_s"] = pressure_times(m, solvers)
            if p.method == "qss":
                row.update(integrate(m, p.sample_s, t_end, p.sample_s))
                row["est_45h_s"] = row["s_per_h"] * 45.0
            else:
                row.update(integrate(m, 1.0, 1.0 + a.explicit_s, 10.0))
            row["stability_dt_s"] = (m.solver.stiffness_dt(m.aeration_slab(m.solver.t))
                                     if p.gas is not None else None)
        except Exception as e:
            row["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
            traceback.print_exc()
        row["case_wall_s"] = time.perf_counter() - t0
        rows.append(row)
        print(f"  {name}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in row.items() if k not in ("case", "pressure_s")), flush=True)
        return row

    Ds = [float(v) for v in a.diameters.split(",")]
    beds = {}
    for D in Ds:
        t0 = time.perf_counter()
        beds[D] = scene_bed(D)
        print(f"bed D {D} m: N {len(beds[D][0])} ({time.perf_counter() - t0:.1f} s incl. settle/cache)", flush=True)

    x3, p3, R3 = beds[0.3] if 0.3 in beds else scene_bed(0.3)
    for M in [int(v) for v in a.Ms.split(",")]:
        case(f"D0.3 M{M} qss", x3, dataclasses.replace(p3, gas=dataclasses.replace(p3.gas, M=M)), R3, 0.3)
    case("D0.3 no gas", x3, dataclasses.replace(p3, gas=None), R3, 0.3)
    for D in Ds:
        if D == 0.3:
            continue
        x, p, R = beds[D]
        case(f"D{D:g} M{p.gas.M} qss", x, p, R, D)
        case(f"D{D:g} no gas", x, dataclasses.replace(p, gas=None), R, D)
    # explicit: 60 s at 6 and at 15 L/min (0.3 m, auto M)
    from ssf_taichi.twophase.params import Aeration
    ex = {}
    for q in (6, 15):
        pe = dataclasses.replace(p3, method="explicit",
                                 gas=dataclasses.replace(p3.gas, aeration=Aeration.parse(f"0:{q}")))
        ex[q] = case(f"D0.3 M{p3.gas.M} explicit {q} L/min", x3, pe, R3, 0.3, pressure=False)
    if all(r.get("s_per_h") == r.get("s_per_h") and r.get("s_per_h") for r in ex.values()):
        est = 30 * ex[6]["s_per_h"] + 15 * ex[15]["s_per_h"]
        for r in ex.values():
            r["est_45h_s"] = est

    # fits
    ok = [r for r in rows if "error" not in r or r.get("steps")]
    by = {r["case"]: r for r in ok}
    qM = [r for r in ok if r["case"].startswith("D0.3 M") and r["method"] == "qss"]
    base3 = by.get("D0.3 no gas", {}).get("s_per_1000_steps", math.nan)
    qD = [r for r in ok if r["method"] == "qss" and r.get("M") is not None
          and (r["D_m"] != 0.3 or r["M"] == p3.gas.M)]
    noD = [r for r in ok if r["case"].endswith("no gas")]
    gasD = []
    for r in qD:
        g = by.get(f"D{r['D_m']:g} no gas")
        if g:
            gasD.append((r["gas_cells"], r["s_per_1000_steps"] - g["s_per_1000_steps"]))
    fits = dict(
        total_vs_N=fit([r["N"] for r in qD], [r["s_per_1000_steps"] for r in qD]),
        grains_only_vs_N=fit([r["N"] for r in noD], [r["s_per_1000_steps"] for r in noD]),
        total_vs_gas_cells_Mseries=fit([r["gas_cells"] for r in qM], [r["s_per_1000_steps"] for r in qM]),
        gas_part_vs_gas_cells_Mseries=fit([r["gas_cells"] for r in qM], [r["s_per_1000_steps"] - base3 for r in qM]),
        gas_part_vs_gas_cells_Dseries=fit([g for g, _ in gasD], [c for _, c in gasD]),
        steps_per_h_vs_gas_cells_Mseries=fit([r["gas_cells"] for r in qM], [r["steps_per_h"] for r in qM]),
    )

    def f(v, fmt="{:.3g}"):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)

    lines = ["| case | N | M | gas cells | pressure AMG / direct / jacobi (s) | steps per sim. h | rejected | "
             "wall s / 1000 steps | wall s / sim. h | 45 h estimate (s) | note |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ps = r.get("pressure_s")
        pstr = " / ".join(f(ps.get(k)) for k in ("amg", "direct", "jacobi")) if ps else "-"
        note = " ".join(v for v in (r.get("error"), r.get("note")) if v)
        if r["method"] == "explicit":
            note = (note + f" {a.explicit_s:g} s simulated; 45 h = 30 h at 6 + 15 h at 15 L/min").strip()
        elif r.get("sim_h"):
            note = (note + f" measured {r['sim_h']:.3g} h").strip()
        lines.append(f"| {r['case']} | {r['N']} | {f(r.get('M'), '{}')} | {f(r.get('gas_cells'), '{}')} | {pstr} | "
                     f"{f(r.get('steps_per_h'), '{:.0f}')} | {f(r.get('rejected'), '{}')} | "
                     f"{f(r.get('s_per_1000_steps'))} | {f(r.get('s_per_h'))} | {f(r.get('est_45h_s'), '{:.4g}')} | {note} |")
    lines += ["", "Fitted exponents (cost per step ~ x^k):", ""]
    lines += [f"- {k}: {f(v, '{:.2f}')}" for k, v in fits.items()]
    if base3 == base3:
        lines += ["", "Split of the 0.3 m per-step cost (grains-only / gas sweep, s per 1000 steps):", ""]
        for r in qM:
            lines.append(f"- M {r['M']}: grains {base3:.3g}, gas {r['s_per_1000_steps'] - base3:.3g} "
                         f"({100 * (r['s_per_1000_steps'] - base3) / r['s_per_1000_steps']:.0f} %)")
    text = "\n".join(lines)
    print("\n" + text)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "cost.md").write_text(text + "\n")
        (out / "cost.json").write_text(json.dumps(dict(rows=rows, fits=fits, hours=a.hours), indent=1, default=str))
        print(f"\nwritten {out / 'cost.md'}, {out / 'cost.json'}")


if __name__ == "__main__":
    main()
