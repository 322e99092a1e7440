"""Case family: binary collisions against the linear spring-dashpot solution (docs/model.md section 1.2).

Systems: one 2D simulation without gravity holds M independent head-on grain pairs
(m_eff = m/2) and M grains flying into a Plane wall (m_eff = m), all at normal approach speed
V0, so pair and wall share each dt (swept as t_n_pair/N; a wall contact lasts 1.26x longer,
so it gets 1.26 N steps) and one JIT compilation. Contact k starts a
fraction (k + 1/2)/M of a step after a step boundary (initial gap V0 dt (3 + phase)), so each
run samples the contact phase uniformly: the realised restitution of a single collision depends
on that phase at first order (the dashpot force jumps on at first touch and, unclamped, off at
separation), so errors are reported as the mean over phases and the worst phase.

Reference (analytic, underdamped oscillator delta'' + 2 beta delta' + w0^2 delta = 0,
beta = eta/(2 m_eff), w0^2 = k/m_eff, w = sqrt(w0^2 - beta^2), delta(t) = V0/w e^-bt sin wt):
  unclamped: t_n = pi/w, e = exp(-beta t_n), peak overlap at t* = atan2(w, beta)/w,
             delta_max = V0/w exp(-beta t*) sin(w t*);
  clamped (F = max(k delta + eta delta', 0)): the same motion until the force reaches zero at
             w t_c = atan2(eta w, -(k - eta beta)); afterwards no force acts, so
             e = -delta'(t_c)/V0 and the overlap closes at t_c + delta(t_c)/(-delta'(t_c)).
             (Closed form derived here; also checked against a t_n/2000 run.)
Knob: dt from t_n/10 to t_n/400; both velocity estimates (Material.velocity_estimate).
Timings: best-of-R wall seconds of the whole batch of M collisions at that dt, JIT excluded.
"""
from __future__ import annotations

import math

import numpy as np

from ..material import WHEAT, time_step_limits
from ..model import ModelBuilder
from ..walls import Plane
from .common import case_result, cost_to_halve, fine_order, fmt, register, restore, \
    snapshot, timed_advance
from .report import loglog_plot

V0 = 0.2  # m/s, normal approach speed
N_QUICK = (10, 20, 40, 100, 200, 400)
N_FULL = (10, 14, 20, 28, 40, 57, 80, 100, 141, 200, 283, 400)
N_REF = 2000  # steps per contact of the fine-dt cross-check of the clamped closed form


def analytic(k: float, eta: float, m_eff: float, v0: float = V0, clamped: bool = False) -> dict:
    """Restitution e, contact duration t_n (s) and peak overlap delta_max (m)."""
    beta = eta / (2 * m_eff)
    w = math.sqrt(k / m_eff - beta ** 2)
    A = v0 / w
    t_pk = math.atan2(w, beta) / w
    d_max = A * math.exp(-beta * t_pk) * math.sin(w * t_pk)
    if not clamped:
        t_n = math.pi / w
        return dict(e=math.exp(-beta * t_n), t_n=t_n, delta_max=d_max)
    t_c = math.atan2(eta * w, -(k - eta * beta)) / w
    d_c = A * math.exp(-beta * t_c) * math.sin(w * t_c)
    dd_c = A * math.exp(-beta * t_c) * (w * math.cos(w * t_c) - beta * math.sin(w * t_c))
    return dict(e=-dd_c / v0, t_n=t_c + d_c / (-dd_c), delta_max=d_max, t_force_zero=t_c)


def _model(mat, dt: float, M: int):
    """M grain pairs in a row at height 4 d (grains 0..M-1 left, M..2M-1 right) and M grains
    above a floor Plane at z = 0 (grains 2M..3M-1); all approach at V0, no gravity."""
    d, r = mat.d_p, mat.radius
    b = ModelBuilder(2, mat, gravity=0.0)
    phases = (np.arange(M) + 0.5) / M
    gaps = V0 * dt * (3 + phases)
    c = 4 * d * np.arange(M)
    z = np.full(M, 4 * d)
    b.add_grains(np.stack([c - 0.5 * (d + gaps), z], 1), v=np.tile([0.5 * V0, 0.0], (M, 1)))
    b.add_grains(np.stack([c + 0.5 * (d + gaps), z], 1), v=np.tile([-0.5 * V0, 0.0], (M, 1)))
    b.add_grains(np.stack([c + 2 * d, r + gaps], 1), v=np.tile([0.0, -V0], (M, 1)))
    b.add_wall(Plane((0.0, 0.0), (0.0, 1.0), name="floor"))
    return b.finalize((-2 * d, -2 * d), (4 * d * M, 6 * d))


def _overlaps(x, M, mat):
    """(2, M): pair overlaps, wall overlaps (m)."""
    return np.stack([mat.d_p - np.linalg.norm(x[M:2 * M] - x[:M], axis=1), mat.radius - x[2 * M:3 * M, 1]])


def _normal_speeds(v, M):
    """(2, M) separating normal speeds (> 0) after the contacts: pairs, wall grains."""
    return np.stack([v[M:2 * M, 0] - v[:M, 0], v[2 * M:3 * M, 1]])


def _crossings(delta: np.ndarray, dt: float) -> float:
    """Contact duration (s) from overlaps delta[k] at t = (k+1) dt (interpolated zero crossings)."""
    pos = np.flatnonzero(delta > 0)
    a, b = pos[0], pos[-1]
    t_in = (a + 1) * dt - dt * delta[a] / (delta[a] - delta[a - 1])
    t_out = (b + 1) * dt + dt * delta[b] / (delta[b] - delta[b + 1])
    return t_out - t_in


def _peak(delta: np.ndarray) -> float:
    """Peak of the sampled overlap, refined by the parabola through the three top samples."""
    k = int(np.argmax(delta))
    if 0 < k < len(delta) - 1:
        y0, y1, y2 = delta[k - 1], delta[k], delta[k + 1]
        den = y2 - 2 * y1 + y0
        if den < 0:
            return float(y1 - (y2 - y0) ** 2 / (8 * den))
    return float(delta[k])


def run_collisions(mat, dt: float, M: int, repeats: int = 1) -> dict:
    """One simulation holding M pair and M wall collisions at step dt. Returns per kind
    ('pair', 'wall') the realised e, t_n, delta_max (arrays (M,)) and the reference, plus
    the batch wall time (s, JIT excluded, best of `repeats`)."""
    from ..engine import Simulation
    refs = {k: analytic(mat.k_n, mat.eta_n, m_eff, clamped=mat.clamp_normal)
            for k, m_eff in (("pair", mat.mass / 2), ("wall", mat.mass))}
    sim = Simulation(_model(mat, dt, M), dt=dt, unsafe=True)
    n_steps = int(1.25 * max(r["t_n"] for r in refs.values()) / dt) + 8
    start = snapshot(sim)
    wall = timed_advance(sim, n_steps, repeats)
    e = _normal_speeds(sim.v.to_numpy(), M) / V0
    restore(sim, start)
    rec = np.empty((n_steps, 2, M))
    for s in range(n_steps):           # untimed pass, one step at a time, for t_n and delta_max
        sim.advance(1, check=False)
        rec[s] = _overlaps(sim.x.to_numpy(), M, mat)
    out = dict(wall_s=wall, steps=n_steps)
    for q, kind in enumerate(("pair", "wall")):
        out[kind] = dict(e=e[q], ref=refs[kind],
                         t_n=np.array([_crossings(rec[:, q, k], dt) for k in range(M)]),
                         delta_max=np.array([_peak(rec[:, q, k]) for k in range(M)]))
    return out


def _rel(a, ref):
    r = (np.asarray(a) - ref) / ref
    return float(r.mean()), float(r[np.argmax(np.abs(r))])


def sweep(ctx) -> dict:
    """All collision runs (cached in ctx.extras so the integrator case reuses them)."""
    if "collisions" in ctx.extras:
        return ctx.extras["collisions"]
    ctx.init("f64")
    lim = time_step_limits(WHEAT)
    dt_default = lim["dt_default"]
    t_n0 = lim["t_n_pair"]
    level = ctx.level
    M = {"smoke": 32, "quick": 64, "full": 128}[level]
    Ns = {"smoke": (25, 50, 100, 200), "quick": N_QUICK, "full": N_FULL}[level]
    variants = {"smoke": [(False, "predicted")],
                "quick": [(False, "lagged"), (False, "predicted"), (True, "predicted")],
                "full": [(False, "lagged"), (False, "predicted"), (True, "predicted"), (True, "lagged")]}[level]
    runs = []
    for clamp, est in variants:
        mat = WHEAT.with_(clamp_normal=clamp, velocity_estimate=est)
        Nv = Ns
        if level == "quick" and (clamp or est == "lagged"):   # fewer points where the order is plain
            Nv = (20, 100, 400) if clamp else (10, 40, 100, 400)
        dts = [t_n0 / N for N in Nv]
        if not any(abs(dt / dt_default - 1) < 1e-9 for dt in dts):
            dts.append(dt_default)
        for dt in sorted(dts, reverse=True):
            r = run_collisions(mat, dt, M, ctx.repeats)
            for kind in ("pair", "wall"):
                k = r[kind]
                ref = k["ref"]
                row = dict(kind=kind, clamped=clamp, estimate=est, dt_s=dt,
                           steps_per_contact=ref["t_n"] / dt, steps_per_pair_contact=t_n0 / dt,
                           default_dt=abs(dt / dt_default - 1) < 1e-9, wall_s=r["wall_s"], steps=r["steps"],
                           e_ref=ref["e"], t_n_ref=ref["t_n"], delta_max_ref=ref["delta_max"],
                           e_mean=float(k["e"].mean()), e_min=float(k["e"].min()), e_max=float(k["e"].max()))
                row["err_e_mean"], row["err_e_worst"] = _rel(k["e"], ref["e"])
                # midpoint-rule bound of a step in e(phase): (max - min) / (2 M), relative
                row["err_e_mean_unc"] = float((k["e"].max() - k["e"].min()) / ref["e"] / (2 * M))
                row["err_t_n_mean"], row["err_t_n_worst"] = _rel(k["t_n"], ref["t_n"])
                row["err_delta_mean"], row["err_delta_worst"] = _rel(k["delta_max"], ref["delta_max"])
                runs.append(row)
        ctx.log(f"  collisions: clamped={clamp} {est}: {len(dts)} dt values done")
    checks = []
    if level == "full":  # fine-dt cross-check of the clamped closed form
        mat = WHEAT.with_(clamp_normal=True, velocity_estimate="predicted")
        r = run_collisions(mat, t_n0 / N_REF, 4, 1)
        for kind in ("pair", "wall"):
            k = r[kind]
            checks.append(dict(kind=kind, dt_s=t_n0 / N_REF, e_fine=float(k["e"].mean()),
                               e_closed_form=k["ref"]["e"], t_n_fine=float(k["t_n"].mean()),
                               t_n_closed_form=k["ref"]["t_n"], rel_diff_e=float(k["e"].mean() / k["ref"]["e"] - 1)))
    out = dict(runs=runs, clamped_check=checks, M=M, V0=V0, limits=lim)
    ctx.extras["collisions"] = out
    return out


def _select(runs, **kw):
    return [r for r in runs if all(r[k] == v for k, v in kw.items())]


def _label(kind, clamp, est):
    return f"{kind} {'clamped' if clamp else 'unclamped'} {est}"


@register("collision", "Pair and wall collisions: restitution, contact time, peak overlap", order=10)
def collision_case(ctx) -> dict:
    data = sweep(ctx)
    runs = data["runs"]
    variants = sorted({(r["kind"], r["clamped"], r["estimate"]) for r in runs},
                      key=lambda v: (v[0], v[1], v[2]))
    res = case_result(
        "Pair and wall collisions against the linear spring-dashpot solution",
        "Analytic underdamped oscillator (module docstring of ssf_taichi/verify/collisions.py): "
        "unclamped e = exp(-beta t_n), t_n = pi/w, delta_max = V0/w exp(-beta t*) sin(w t*) with "
        "t* = atan2(w, beta)/w; clamped: closed form from the time the force k delta + eta delta' "
        "reaches zero (derived here; the full report cross-checks it against a t_n/2000 run).",
        "dt (steps per contact t_n/dt), velocity estimate, clamped/unclamped normal force")
    orders = {}
    for kind, clamp, est in variants:
        sel = sorted(_select(runs, kind=kind, clamped=clamp, estimate=est), key=lambda r: -r["dt_s"])
        h = [r["dt_s"] for r in sel]
        o = {q: fine_order(h, [r[q] for r in sel]) for q in
             ("err_e_worst", "err_t_n_mean", "err_delta_mean")}
        # the phase mean is fitted only where it stands above its phase-sampling uncertainty
        above = [r for r in sel if abs(r["err_e_mean"]) > 2 * r["err_e_mean_unc"]]
        o["err_e_mean"] = fine_order([r["dt_s"] for r in above], [r["err_e_mean"] for r in above])
        orders[_label(kind, clamp, est)] = o
        res["tables"].append(dict(
            title=f"{_label(kind, clamp, est)} (M = {data['M']} contact phases, V0 = {V0} m/s; "
                  f"reference e = {fmt(sel[0]['e_ref'], 5)}, t_n = {fmt(sel[0]['t_n_ref'], 5)} s, "
                  f"delta_max = {fmt(sel[0]['delta_max_ref'], 4)} m)",
            columns=["t_n/dt", "dt (s)", "wall (s)", "e mean", "e err mean", "+-", "e err worst",
                     "t_n err mean", "t_n err worst", "delta_max err mean", "default dt"],
            rows=[[fmt(r["steps_per_contact"]), fmt(r["dt_s"]), fmt(r["wall_s"]), fmt(r["e_mean"], 5),
                   fmt(r["err_e_mean"]), fmt(r["err_e_mean_unc"], 2), fmt(r["err_e_worst"]), fmt(r["err_t_n_mean"]),
                   fmt(r["err_t_n_worst"]), fmt(r["err_delta_mean"]), fmt(r["default_dt"])] for r in sel]))
    res["tables"].append(dict(
        title="Observed order of convergence (least squares over the 4 finest dt; for the phase "
              "mean, over the finest dt where it exceeds twice its phase-sampling uncertainty '+-')",
        columns=["variant", "e (mean over phases)", "e (worst phase)", "t_n (mean)", "delta_max (mean)"],
        rows=[[k, fmt(v["err_e_mean"]), fmt(v["err_e_worst"]), fmt(v["err_t_n_mean"]),
               fmt(v["err_delta_mean"])] for k, v in orders.items()]))
    if data["clamped_check"]:
        res["tables"].append(dict(
            title="Clamped normal force: closed form against a fine-dt run (t_n/2000, predicted)",
            columns=["kind", "e closed form", "e fine dt", "rel. diff", "t_n closed form (s)",
                     "t_n fine dt (s)"],
            rows=[[c["kind"], fmt(c["e_closed_form"], 6), fmt(c["e_fine"], 6), fmt(c["rel_diff_e"]),
                   fmt(c["t_n_closed_form"], 6), fmt(c["t_n_fine"], 6)] for c in data["clamped_check"]]))
    # plots: error against wall time (work-precision) and against dt
    series_t, series_h, series_tn = {}, {}, {}
    for kind, clamp, est in variants:
        sel = sorted(_select(runs, kind=kind, clamped=clamp, estimate=est), key=lambda r: -r["dt_s"])
        lab = _label(kind, clamp, est)
        series_t[lab] = ([r["wall_s"] for r in sel], [abs(r["err_e_mean"]) for r in sel])
        series_h[lab] = ([r["steps_per_contact"] for r in sel], [abs(r["err_e_mean"]) for r in sel])
        series_tn[lab + " t_n"] = ([r["wall_s"] for r in sel], [abs(r["err_t_n_mean"]) for r in sel])
        series_tn[lab + " delta_max"] = ([r["wall_s"] for r in sel], [abs(r["err_delta_mean"]) for r in sel])
        worst = [abs(r["err_e_worst"]) for r in sel]
        series_t[lab + " (worst phase)"] = ([r["wall_s"] for r in sel], worst)
    pdir = ctx.plot_dir
    res["plots"] += [
        loglog_plot(pdir / "collision_restitution_vs_walltime.png", series_t,
                    "wall time of the batch of collisions (s), JIT excluded",
                    "|relative error of e|", "Restitution: error against run time", dashed_suffix="(worst phase)"),
        loglog_plot(pdir / "collision_restitution_vs_dt.png", series_h, "steps per contact t_n/dt",
                    "|relative error of e| (mean over phases)", "Restitution: error against dt"),
        loglog_plot(pdir / "collision_contact_time_overlap_vs_walltime.png", series_tn,
                    "wall time (s), JIT excluded", "|relative error|",
                    "Contact time and peak overlap: error against run time"),
    ]
    # headline at the default dt
    head, text = {}, []
    for kind in ("pair", "wall"):
        for clamp, est in ((False, "predicted"), (False, "lagged"), (True, "predicted"), (True, "lagged")):
            d = _select(runs, kind=kind, clamped=clamp, estimate=est, default_dt=True)
            if d:
                key = f"{kind}_{'clamped' if clamp else 'unclamped'}_{est}"
                head[f"e_default_dt_{key}"] = d[0]["e_mean"]
                head[f"e_err_mean_default_dt_{key}"] = d[0]["err_e_mean"]
                head[f"e_err_worst_default_dt_{key}"] = d[0]["err_e_worst"]
    head["dt_default_s"] = data["limits"]["dt_default"]
    for lab, o in orders.items():
        head[f"order_e_mean_{lab.replace(' ', '_')}"] = o["err_e_mean"]
    for kind in ("pair", "wall"):
        d = _select(runs, kind=kind, clamped=False, estimate="predicted", default_dt=True)
        o = orders.get(_label(kind, False, "predicted"), {}).get("err_e_mean")
        if d:
            text.append(dict(
                text=f"{kind} restitution at the default dt {fmt(d[0]['dt_s'], 3)} s (predicted, unclamped): "
                     f"e = {fmt(d[0]['e_mean'], 4)} vs analytic {fmt(d[0]['e_ref'], 4)}, relative error "
                     f"{fmt(d[0]['err_e_mean'], 2)} mean over contact phases, {fmt(d[0]['err_e_worst'], 2)} "
                     f"worst phase; observed order {fmt(o, 2)}, so halving the mean error costs "
                     f"x{fmt(cost_to_halve(o), 3)} run time",
                key=f"e_err_mean_default_dt_{kind}_unclamped_predicted", value=d[0]["err_e_mean"]))
        dl = _select(runs, kind=kind, clamped=False, estimate="lagged", default_dt=True)
        ol = orders.get(_label(kind, False, "lagged"), {}).get("err_e_mean")
        if dl:
            text.append(dict(
                text=f"{kind} restitution at the default dt with the lagged (thesis) estimate: relative "
                     f"error {fmt(dl[0]['err_e_mean'], 2)} mean, order {fmt(ol, 2)} (halving costs "
                     f"x{fmt(cost_to_halve(ol), 3)})",
                key=f"e_err_mean_default_dt_{kind}_unclamped_lagged", value=dl[0]["err_e_mean"]))
        dc = _select(runs, kind=kind, clamped=True, estimate="predicted", default_dt=True)
        if dc:
            text.append(dict(
                text=f"{kind} clamped normal force: e = {fmt(dc[0]['e_ref'], 4)} (closed form), "
                     f"{fmt(dc[0]['e_mean'], 4)} at the default dt",
                key=f"e_default_dt_{kind}_clamped_predicted", value=dc[0]["e_mean"]))
    res["headline"] = head
    res["headline_text"] = text
    res["data"] = dict(runs=runs, orders=orders, clamped_check=data["clamped_check"], M=data["M"], V0=V0)
    res["notes"] += [
        "Restitution is measured from the normal relative velocity after separation, the contact "
        "time from the linearly interpolated zero crossings of the overlap, the peak overlap from "
        "the parabola through the three highest samples (so sampling adds no first-order error).",
        "Contact phase: a single collision's restitution depends at first order on where inside a "
        "step the contact starts and ends (the dashpot force -eta v_n switches on at first touch "
        "and, unclamped, off at separation), by up to about beta dt relative. The mean over "
        "uniformly spread phases cancels that term; 'worst phase' keeps it. '+-' bounds what the "
        "finite number M of phases leaves of it in the mean: (e_max - e_min) / e / (2 M).",
        "With dt = t_n/N exactly, an unclamped pair contact lasts an almost whole number of steps, "
        "so its start and end phase errors nearly cancel (small worst-phase spread at some N); "
        "this is an artefact of the sweep, not a property of beds, where contacts are oblique.",
        f"dt is swept as t_n_pair/N; a wall contact (t_n_wall = {fmt(data['limits']['t_n_wall'], 4)} s) "
        f"then takes 1.26 N steps: at the default dt {fmt(data['limits']['dt_default'], 4)} s (= t_n_pair/100) "
        f"{fmt(data['limits']['t_n_wall'] / data['limits']['dt_default'])} steps. Tables give "
        "steps per contact of their own kind.",
        "The wall time is that of the whole batch (M pair and M wall collisions in one "
        "simulation), best of the repeats, JIT excluded.",
    ]
    return res
