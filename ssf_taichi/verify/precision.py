"""Case family: the DEM state in float32 against float64 (`--precision f32|f64`).

Three systems, each run in both precisions (a fresh Taichi runtime per precision):
  free flight  grains without gravity or contacts at a distance X from the origin (X = 0.075 m,
               the small drum's radius, and 0.5 m, the D 1.0 m drum's), moving at speeds v from
               1e-4 to 0.1 m/s for n steps of the default dt. Reference: exact, x(t) = x0 + v t.
               In float32 a position near X is a multiple of its spacing u = ulp(X) (7.5e-9 m at
               0.075 m, 6.0e-8 m at 0.5 m), so a step's displacement v dt is rounded to a
               multiple of u: the realised speed is round(v dt / u) u / dt, and a grain slower
               than v_frozen = u / (2 dt) does not move at all (0.18 mm/s at 0.075 m, 1.4 mm/s at
               0.5 m at dt = 2.09e-5 s). The scalar fields (heat, water) are float64 in both.
  collisions   the pair and wall collisions of the `collision` case at the default dt
               (restitution against the analytic value).
  drum         drum2d D 0.15 m, fill 0.33 (N = 277), settled, turned at 5 rpm and at the
               thesis' 0.5 rpm: the entropy-of-mixing curve, the grains' mean displacement and
               the wall time; compared with float64 and, as the noise floor of a chaotic flow,
               with float64 at another packing seed.
Knob: precision (f32, f64); for free flight also the speed v. Timing: wall seconds of each
drum's turning run (JIT excluded), so the cost of each precision sits next to its error; the
speed of float32 on a 36 000-grain bed is `benchmarks/peer_lammps.py --precision f32`.
"""
from __future__ import annotations

import time

import numpy as np

from ..material import WHEAT, time_step_limits
from .common import case_result, fmt, register
from .report import loglog_plot

DISTANCES = (0.075, 0.5)     # m, where the flying grains are (small and large drum radius)


def _levels(level):
    """Sweep per level: speeds (m/s), free-flight steps, collision phases M, and drums as
    (rpm, rotations, samples)."""
    return {"smoke": dict(speeds=(1e-4, 1e-3, 1e-2), steps=200, M=16, drums=((5.0, 0.005, 2),)),
            "quick": dict(speeds=(1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1), steps=2000, M=64,
                          drums=((5.0, 0.1, 10), (0.5, 0.05, 10))),
            "full": dict(speeds=(1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.1), steps=5000,
                         M=128, drums=((5.0, 0.5, 25), (0.5, 0.25, 25)))}[level]


def v_frozen(distance: float, dt: float) -> float:
    """Speed (m/s) below which a float32 position at `distance` (m) does not move in a step dt (s)."""
    from ..runtime import f32_frozen_speed
    return f32_frozen_speed(distance, dt)


def free_flight(speeds, steps: int, dt: float) -> list[dict]:
    """Grains at each DISTANCES x speed (m/s), flying along +x without gravity: realised speed
    over `steps` steps of dt (s) against the exact one (in the precision Taichi was initialised
    with)."""
    from ..engine import Simulation
    from ..model import ModelBuilder
    d = WHEAT.d_p
    speeds = np.asarray(speeds, float)
    k = len(speeds)
    rows = []
    for X in DISTANCES:
        b = ModelBuilder(2, WHEAT, gravity=0.0)
        y = 3 * d * np.arange(k)
        b.add_grains(np.stack([np.full(k, X), y], 1), v=np.stack([speeds, np.zeros(k)], 1))
        span = float(speeds.max()) * steps * dt + 4 * d
        model = b.finalize((X - 4 * d, -2 * d), (X + span, y[-1] + 2 * d))
        sim = Simulation(model, dt=dt)
        sim.warmup()                     # a parallel kernel's warm-up takes a step: count from here
        x0, s0 = sim.grain_array(sim.x)[:, 0].astype(np.float64), sim.step_count
        sim.advance(steps, check=False)
        x1 = sim.grain_array(sim.x)[:, 0].astype(np.float64)
        v_real = (x1 - x0) / ((sim.step_count - s0) * dt)
        for j, v in enumerate(speeds):
            rows.append(dict(distance_m=X, v_m_s=float(v), v_realised_m_s=float(v_real[j]),
                             rel_err=float(v_real[j] / v - 1), steps=steps, dt_s=dt))
    return rows


def _collisions(M: int, dt: float) -> dict:
    from .collisions import run_collisions
    r = run_collisions(WHEAT, dt, M, 1)
    return {kind: dict(e_mean=float(r[kind]["e"].mean()), e_ref=r[kind]["ref"]["e"],
                       rel_err=float(r[kind]["e"].mean() / r[kind]["ref"]["e"] - 1)) for kind in ("pair", "wall")}


def _drums(ctx, cfg, seed: int, label: str) -> list[dict]:
    """The level's drum runs (stiffness.run_drum at the thesis stiffness) at packing `seed`,
    each tagged with `label` (its precision, or 'f64 seed 1')."""
    from .stiffness import run_drum
    out = []
    for rpm, rot, samples in cfg["drums"]:
        r = run_drum(ctx, 1, seed, rot, samples, rpm=rpm)
        r.pop("model", None)
        out.append(dict(r, precision=label))
    return out


def flight_bound_holds(rows, dt: float) -> bool:
    """Each float32 grain faster than v_frozen is off by at most v_frozen / v = u / (2 v dt)
    (plus the float32 rounding of v itself)."""
    return all(abs(r["rel_err"]) <= v_frozen(r["distance_m"], dt) / r["v_m_s"] * (1 + 1e-6) + 1e-6
               for r in rows if r["v_m_s"] > v_frozen(r["distance_m"], dt))


@register("precision", "DEM precision: float32 against float64 (free flight, collisions, drum)", order=35)
def precision_case(ctx) -> dict:
    cfg = _levels(ctx.level)
    dt = time_step_limits(WHEAT)["dt_default"]
    flight, coll, drums = {}, {}, []
    for p in ("f64", "f32"):
        ctx.init(p)
        t0 = time.perf_counter()
        flight[p] = free_flight(cfg["speeds"], cfg["steps"], dt)
        coll[p] = _collisions(cfg["M"], dt)
        drums += _drums(ctx, cfg, 0, p)
        ctx.log(f"  precision: {p} done ({time.perf_counter() - t0:.1f} s)")
    if cfg["drums"]:
        ctx.init("f64")
        drums += _drums(ctx, cfg, 1, "f64 seed 1")
    res = case_result(
        "DEM precision: float32 against float64",
        "Free flight: exact (x0 + v t); in float32 a step's displacement rounds to a multiple of "
        "u = ulp(|x|), so grains slower than u / (2 dt) do not move. Collisions: the analytic "
        "restitution (case 'collision'). Drum: float64, and float64 at another packing seed as "
        "the noise floor of a chaotic flow.",
        "precision f32 / f64; free flight: the grain speed v")
    # free flight
    rows, series = [], {}
    for X in DISTANCES:
        vf = v_frozen(X, dt)
        for p in ("f64", "f32"):
            rr = [r for r in flight[p] if r["distance_m"] == X]
            series[f"{p}, |x| = {X:g} m"] = ([r["v_m_s"] for r in rr], [max(abs(r["rel_err"]), 1e-16) for r in rr])
            for r in rr:
                rows.append([p, fmt(X), fmt(r["v_m_s"]), fmt(r["v_realised_m_s"], 4), fmt(r["rel_err"]),
                             fmt(vf) if p == "f32" else "-"])
    res["tables"].append(dict(
        title=f"Free flight, {cfg['steps']} steps of dt = {dt:.4g} s (no gravity, no contact)",
        columns=["precision", "|x| (m)", "v (m/s)", "realised v (m/s)", "rel. error", "f32 v_frozen (m/s)"],
        rows=rows))
    res["plots"].append(loglog_plot(
        ctx.plot_dir / "precision_free_flight.png", series, "grain speed v (m/s)",
        "|realised / exact speed - 1|", "Free flight: float32 rounds a step's displacement to ulp(|x|)",
        vlines={f"f32 v_frozen at {X:g} m": v_frozen(X, dt) for X in DISTANCES}))
    # collisions
    res["tables"].append(dict(
        title=f"Collisions at the default dt, {cfg['M']} contact phases (mean restitution against the analytic)",
        columns=["precision", "pair e", "pair rel. error", "wall e", "wall rel. error"],
        rows=[[p, fmt(coll[p]["pair"]["e_mean"], 5), fmt(coll[p]["pair"]["rel_err"]),
               fmt(coll[p]["wall"]["e_mean"], 5), fmt(coll[p]["wall"]["rel_err"])] for p in ("f64", "f32")]))
    # drums
    drum_head = {}
    if drums:
        rows = []
        for rpm, rot, _ in cfg["drums"]:
            by = {r["precision"]: r for r in drums if r["rpm"] == rpm}
            base = by["f64"]
            for p, r in by.items():
                dS = float(np.max(np.abs(np.subtract(r["entropy"], base["entropy"])))) if p != "f64" else 0.0
                ddisp = r["mean_displacement_m"] / base["mean_displacement_m"] - 1 if p != "f64" else 0.0
                rows.append([f"{rpm:g}", p, fmt(rot), fmt(r["steps"]), fmt(r["wall_s"]),
                             fmt(r["steps"] * r["n"] / max(r["wall_s"], 1e-12)), fmt(r["entropy"][-1]),
                             fmt(dS), fmt(r["mean_displacement_m"]), fmt(ddisp)])
                r["max_abs_dS_vs_f64"], r["displacement_rel_vs_f64"] = dS, ddisp
            drum_head[f"{rpm:g}rpm"] = dict(
                f32_max_abs_dS=by["f32"]["max_abs_dS_vs_f64"], seed_max_abs_dS=by["f64 seed 1"]["max_abs_dS_vs_f64"],
                f32_displacement_rel=by["f32"]["displacement_rel_vs_f64"],
                seed_displacement_rel=by["f64 seed 1"]["displacement_rel_vs_f64"],
                f32_speedup=base["wall_s"] / max(by["f32"]["wall_s"], 1e-12))
        res["tables"].append(dict(
            title=f"drum2d D 0.15 m, fill 0.33, N = {drums[0]['n']}: float32 and a second seed against float64 seed 0",
            columns=["rpm", "run", "rotations", "steps", "wall (s)", "grain-steps/s", "S final",
                     "max |d S| vs f64", "mean displacement (m)", "d displacement (rel)"],
            rows=rows))
        curves = {f"{r['rpm']:g} rpm {r['precision']}": (r["rotations"], r["entropy"]) for r in drums}
        res["plots"].append(loglog_plot(ctx.plot_dir / "precision_entropy_curves.png", curves, "rotations",
                                        "entropy of mixing S", "Mixing curves in float32 and float64",
                                        logx=False, logy=False))
    # worst error of the grains that move (v >= 2 v_frozen): below that float32 freezes them
    moving = {p: [r for r in flight[p] if r["v_m_s"] >= 2 * v_frozen(r["distance_m"], dt)] for p in flight}
    worst = {X: max([abs(r["rel_err"]) for r in moving["f32"] if r["distance_m"] == X], default=None)
             for X in DISTANCES}
    res["headline"] = dict(
        v_frozen_f32={f"{X:g}m": v_frozen(X, dt) for X in DISTANCES},
        flight_worst_rel_err={p: max(abs(r["rel_err"]) for r in moving[p]) for p in ("f64", "f32")},
        flight_bound_holds=flight_bound_holds(flight["f32"], dt),
        restitution_rel_diff_f32_vs_f64={k: coll["f32"][k]["e_mean"] / coll["f64"][k]["e_mean"] - 1
                                         for k in ("pair", "wall")},
        drums=drum_head)
    text = ("float32 DEM state: a grain slower than "
            + ", ".join(f"{fmt(v_frozen(X, dt) * 1e3, 2)} mm/s at |x| = {X:g} m" for X in DISTANCES)
            + " does not move in a step (worst speed error of the faster grains, v >= 2 v_frozen, "
            + ", ".join(f"{fmt(worst[X], 2)} at {X:g} m" for X in DISTANCES)
            + f", up to {fmt(max(cfg['speeds']))} m/s; float64 "
            + f"{fmt(res['headline']['flight_worst_rel_err']['f64'], 2)}); pair restitution moves by "
            + fmt(res["headline"]["restitution_rel_diff_f32_vs_f64"]["pair"], 2))
    if drum_head:
        text += "; drum N = 277: " + "; ".join(
            f"{k} max |dS| {fmt(v['f32_max_abs_dS'], 2)} (seed noise {fmt(v['seed_max_abs_dS'], 2)}), "
            f"f32 run time x{fmt(1 / v['f32_speedup'], 2)} of f64" for k, v in drum_head.items())
    res["headline_text"] = [dict(text=text, key=None, value=None)]
    res["data"] = dict(free_flight=flight, collisions=coll, drums=drums, config=dict(cfg), dt_s=dt,
                       distances_m=list(DISTANCES))
    res["notes"] += [
        "float32 rounds a slow grain's motion, the more the farther it is from the origin: at the "
        "thesis' 0.5 rpm the drum wall moves 3.9 mm/s at 0.075 m (22 v_frozen there) and 26 mm/s "
        "at 0.5 m (18 v_frozen), and the bed under the flowing layer moves more slowly than the "
        "wall. The short drum runs here (D 0.15 m, near the origin) stay within the seed noise; "
        "the error is the free-flight table's wherever grains are slow and far out, so the "
        "default stays float64 (compare the drum's run times for what float32 saves).",
        "A run in float32 says so at its start, with v_frozen at the edge of its domain.",
        "The float32 drum is filled and settled in float32 (the settled-bed cache is kept per "
        "precision), so its row compares the whole float32 run, settling included; the mean "
        "displacement is mostly the bed turning with the drum.",
    ]
    return res
