"""Case family: stability of the explicit viscous tangential friction (docs/model.md sections 1.4 and 1.6).

System: a 2D row of four touching grains on a floor, pressed between two side walls (contact
overlap 1e-3 d), under gravity, so every grain has two or three contacts and, at rest, no
tangential load. Rotation on: the grains start spinning at random 5-20 rad/s; rotation off:
they start with random velocities up to 1 cm/s. Friction first brakes the slip in its Coulomb
branch, then the viscous branch (gamma |v_t| < mu |F_n|) takes over and the slip must die out.
What is left after 0.1 s is only the slow spring-friction creep (rate ~ k_n/gamma_pw), so the
residual slip max_c |v_t| falls monotonically towards zero. Past the explicit limit the
viscous branch overshoots every step, grows until the Coulomb cap holds it and chatters at
~ mu |F_n| / gamma for ever, silently (no guard trips).

Reference (linear stability of the explicit viscous term, exact for this configuration):
lambda_max = largest eigenvalue of M^-1 G, G = sum_c gamma_c B_c^T B_c, where B_c maps the
grains' velocities and spins to the slip at contact c (Eq. 3.5); the single-contact values of
material.tangential_rate are its one-contact special case. Lagged damping velocity (forward
Euler on the slip): stable for lambda dt < 2; this is what 'lagged' and the default 'predicted'
(normal dashpot predicted, tangential law lagged) do. 'predicted_all' also feeds the predicted
v* = v + a dt/2 to the tangential law: the recursion u' = u - h u*, u*' = u' - h u*/2
(h = lambda dt) has the root z = -1 at h = 1, so it is stable only for lambda dt < 1.
Knob: dt as a multiple of 2/lambda_max, plus the default dt (runs past the limit use
unsafe=True). Timing: wall seconds of the 0.1 s run (guards on), JIT excluded.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..errors import SimulationError
from ..material import WHEAT, choose_dt, time_step_limits
from ..model import ModelBuilder
from ..walls import Plane
from .common import case_result, contact_list, fmt, register
from .report import loglog_plot

N_GRAINS = 4
T_END = 0.1          # s
N_SAMPLES = 10
SPIN = (5.0, 20.0)   # rad/s, range of the initial spin magnitudes
V_KICK = 1e-2        # m/s, initial random velocities without rotation
DECAY = 0.2          # stable: the residual at T_END is below DECAY x the first sample


def cluster_model(mat, seed: int = 1):
    d, r = mat.d_p, mat.radius
    ov = 1e-3 * d
    s = d - ov
    x = np.array([[(-(N_GRAINS - 1) / 2 + k) * s, r - 1e-4 * d] for k in range(N_GRAINS)])
    half = (N_GRAINS - 1) / 2 * s + r - ov
    rng = np.random.default_rng(seed)
    b = ModelBuilder(2, mat)
    b.add_wall(Plane((0.0, 0.0), (0.0, 1.0), name="floor"))
    b.add_wall(Plane((-half, 0.0), (1.0, 0.0), name="left"))
    b.add_wall(Plane((half, 0.0), (-1.0, 0.0), name="right"))
    if mat.rotation:
        w = rng.uniform(*SPIN, N_GRAINS) * rng.choice([-1.0, 1.0], N_GRAINS)
        b.add_grains(x, w=w)
    else:
        b.add_grains(x, v=rng.uniform(-1, 1, (N_GRAINS, 2)) * V_KICK)
    return b.finalize((-half - d, -d), (half + d, 3 * d))


def _contacts(model, x):
    """[(i, j or None, n, gamma)] for the touching pairs and grain-wall contacts at x."""
    mat = model.material
    pairs, _ov, walls = contact_list(model, x)
    out = []
    for i, j in pairs:
        dx = x[i] - x[j]
        out.append((int(i), int(j), dx / np.linalg.norm(dx), mat.gamma_pp))
    for i, _k, _ov, n in walls:
        out.append((i, None, n, mat.gamma_pw))
    return out


def contact_slips(model, x, v, w) -> np.ndarray:
    """|v_t| (m/s) at every contact: (v_i - v_j).t - r_i w_i - r_j w_j, t = (-n_z, n_x)."""
    r = model.radius
    w = np.zeros(len(x)) if w is None else np.asarray(w).reshape(-1)
    out = []
    for i, j, n, _g in _contacts(model, x):
        t = np.array([-n[1], n[0]])
        s = v[i] @ t - r[i] * w[i]
        if j is not None:
            s -= v[j] @ t + r[j] * w[j]
        out.append(abs(s))
    return np.asarray(out)


def lambda_max(model) -> float:
    """Largest eigenvalue (1/s) of the explicit viscous tangential operator M^-1 G."""
    rot = model.material.rotation
    n = model.n_grains
    q = 3 if rot else 2
    G = np.zeros((q * n, q * n))
    r = model.radius
    for i, j, nv, gamma in _contacts(model, model.x):
        t = np.array([-nv[1], nv[0]])
        B = np.zeros(q * n)
        B[q * i:q * i + 2] = t
        if rot:
            B[q * i + 2] = -r[i]
        if j is not None:
            B[q * j:q * j + 2] = -t
            if rot:
                B[q * j + 2] = -r[j]
        G += gamma * np.outer(B, B)
    minv = np.repeat(1.0 / model.mass, q)
    if rot:
        minv[2::3] = 1.0 / (0.4 * model.mass * r ** 2)
    s = np.sqrt(minv)
    return float(np.linalg.eigvalsh(s[:, None] * G * s[None, :]).max())


def run_cluster(mat, dt: float) -> dict:
    """Residual slip series (N_SAMPLES samples over T_END) and the stepping wall time."""
    import taichi as ti
    from ..engine import Simulation
    model = cluster_model(mat)
    sim = Simulation(model, dt=dt, unsafe=True)
    st = sim.state()
    s0 = float(contact_slips(model, st["x"], st["v"], st.get("w")).max())
    sim.warmup()
    sim.check()
    n = max(1, int(round(T_END / N_SAMPLES / dt)))
    series, wall, error = [], 0.0, None
    for _ in range(N_SAMPLES):
        try:
            ti.sync()
            t0 = time.perf_counter()
            sim.advance(n, check=True)
            ti.sync()
            wall += time.perf_counter() - t0
        except SimulationError as e:
            error = str(e)
            break
        st = sim.state()
        series.append(float(contact_slips(model, st["x"], st["v"], st.get("w")).max(initial=0.0)))
    diag = sim.diagnostics() if error is None else {}
    return dict(initial=s0, series=series, wall_s=wall, error=error, steps=sim.step_count,
                viscous_share=(diag.get("viscous_contacts", 0) / diag["tangential_contacts"]
                               if diag.get("tangential_contacts") else None))


def run_bed(ctx, est: str, factor: float, duration: float = 0.1, samples: int = 5,
            integ: str = "explicit") -> dict:
    """The settled drum2d bed (D 0.15 m, x1) at rest with rotation on, at factor x default dt:
    the viscous share of tangential contacts (chatter pushes contacts into the Coulomb branch)."""
    import taichi as ti
    from ..engine import Simulation
    from ..scene import Context, load_scene, resolve_params
    scene = load_scene("drum2d")
    p = resolve_params(scene, {"diameter": 0.15, "fill": 0.33, "rpm": 0.0, "rotation": True})
    setup = scene.build(p, Context(arch=ctx.arch, log=lambda s: None))
    model = setup.model
    if (est, integ) != (model.material.velocity_estimate, model.material.tangential_integrator):
        from dataclasses import replace
        model = replace(model, material=model.material.with_(velocity_estimate=est,
                                                               tangential_integrator=integ))
    dt = factor * time_step_limits(model.material)["dt_default"]
    sim = Simulation(model, dt=dt)
    sim.warmup()
    sim.check()
    shares, wall = [], 0.0
    n = int(round(duration / samples / dt))
    for _ in range(samples):
        ti.sync()
        t0 = time.perf_counter()
        sim.advance(n, check=True)
        ti.sync()
        wall += time.perf_counter() - t0
        d = sim.diagnostics()
        shares.append(d["viscous_contacts"] / max(d["tangential_contacts"], 1))
    st = sim.state()
    return dict(estimate=est, integrator=integ, factor=factor, dt_s=dt, lambda_dt=factor * time_step_limits(model.material)["dt_default"]
                * lambda_max(model), viscous_share=shares, viscous_share_late=float(np.mean(shares[-3:])),
                slip_max=float(contact_slips(model, st["x"], st["v"], st.get("w")).max()), wall_s=wall, n=sim.n)


def _factors(level, est, integ="explicit"):
    """dt values as multiples of 2/lambda_max (1 = the lagged limit, 0.5 the predicted_all one);
    the default dt is always added. Quick keeps the points that bracket each limit. The
    exponential integrator is run far past the explicit limit (lambda dt up to 20)."""
    if integ == "exponential":
        return {"full": (0.5, 1.15, 2.0, 5.0, 10.0), "quick": (1.15, 5.0)}.get(level, (5.0,))
    if level == "full":
        return (0.25, 0.4, 0.45, 0.55, 0.7, 0.8, 0.9, 1.05, 1.15, 1.3, 1.6)
    if level == "quick":
        return (0.7,) if est == "predicted_all" else (1.15,)
    return (1.15,)


def _variants(level):
    """(rotation, velocity_estimate, tangential_integrator). 'predicted' (default) uses the
    lagged velocity in the tangential law; 'predicted_all' also predicts it. 'explicit' is the
    thesis' friction term, 'exponential' (default) its exact-decay integration."""
    E, X = "explicit", "exponential"
    return {"smoke": [(True, "predicted", E), (True, "predicted", X)],
            "quick": [(True, "predicted", E), (True, "predicted_all", E), (False, "predicted", E),
                      (True, "predicted", X), (False, "predicted", X)],  # + default dt
            "full": [(True, "predicted", E), (True, "predicted_all", E), (True, "lagged", E),
                     (False, "predicted", E), (False, "predicted_all", E), (False, "lagged", E),
                     (True, "predicted", X), (True, "lagged", X), (False, "predicted", X)]}[level]


def _key(r) -> str:
    return f"rotation={'on' if r['rotation'] else 'off'} {r['estimate']} {r['integrator']}"


def sweep(ctx) -> dict:
    if "friction" in ctx.extras:
        return ctx.extras["friction"]
    ctx.init("f64")
    rows = []
    for rot, est, integ in _variants(ctx.level):
        mat = WHEAT.with_(rotation=rot, velocity_estimate=est, tangential_integrator=integ)
        lim = time_step_limits(mat)
        lam = lambda_max(cluster_model(mat))
        dts = [f * 2.0 / lam for f in _factors(ctx.level, est, integ)] + [lim["dt_default"]]
        for dt in sorted(set(dts)):
            r = run_cluster(mat, dt)
            ser = r["series"]
            stable = (r["error"] is None and len(ser) == N_SAMPLES and ser[-1] < DECAY * ser[0])
            mono = bool(len(ser) > 1 and all(b <= a * 1.05 for a, b in zip(ser, ser[1:])))
            try:
                choose_dt(mat, dt)
                accepted = True
            except Exception:
                accepted = False
            rows.append(dict(rotation=rot, estimate=est, integrator=integ, dt_s=dt, lambda_max=lam, lambda_dt=lam * dt,
                             dt_over_default=dt / lim["dt_default"], default_dt=dt == lim["dt_default"],
                             accepted_without_unsafe=accepted, residual_initial=r["initial"],
                             residual_first=ser[0] if ser else None, residual_final=ser[-1] if ser else None,
                             series=ser, stable=stable, monotone=mono, guard_error=r["error"],
                             wall_s=r["wall_s"], steps=r["steps"], viscous_share=r["viscous_share"],
                             dt_tangential_single_s=min(lim["dt_tangential_pair"], lim["dt_tangential_wall"]),
                             dt_limit_s=lim["dt_limit"], dt_default_s=lim["dt_default"]))
        ctx.log(f"  friction: rotation={rot} {est} {integ}: {len(dts)} dt values done")
    bed = []
    if ctx.level == "full":  # ~10 s of JIT per bed run: the quick report keeps the eigen analysis only
        for est, f, integ in (("predicted", 1.0, "explicit"), ("predicted", 0.8, "explicit"),
                              ("predicted", 0.6, "explicit"), ("predicted_all", 1.0, "explicit"),
                              ("predicted_all", 0.5, "explicit"), ("predicted", 1.0, "exponential")):
            bed.append(run_bed(ctx, est, f, integ=integ))
        ctx.log("  friction: settled bed with rotation done")
    out = dict(rows=rows, bed=bed)
    ctx.extras["friction"] = out
    return out


def thresholds(rows) -> dict:
    """Per (rotation, estimate): largest stable and smallest unstable lambda dt."""
    out = {}
    for key in sorted({(r["rotation"], r["estimate"], r["integrator"]) for r in rows}):
        sel = [r for r in rows if (r["rotation"], r["estimate"], r["integrator"]) == key]
        st = [r["lambda_dt"] for r in sel if r["stable"]]
        un = [r["lambda_dt"] for r in sel if not r["stable"]]
        d = [r for r in sel if r["default_dt"]][0]
        theory = math.inf if key[2] == "exponential" else (1.0 if key[1] == "predicted_all" else 2.0)
        out[_key(sel[0])] = dict(
            rotation=key[0], estimate=key[1], integrator=key[2],
            largest_stable_lambda_dt=max(st) if st else None,
            smallest_unstable_lambda_dt=min(un) if un else None,
            theory_lambda_dt=theory, lambda_max=sel[0]["lambda_max"],
            default_lambda_dt=d["lambda_dt"], default_stable=d["stable"], dt_default_s=d["dt_s"],
            dt_limit_s=d["dt_limit_s"], limit_lambda_dt=d["lambda_max"] * d["dt_limit_s"])
    return out


@register("friction", "Tangential friction stability of a touching spinning cluster", order=20)
def friction_case(ctx) -> dict:
    rows = sweep(ctx)["rows"]
    th = thresholds(rows)
    res = case_result(
        "Tangential friction stability: residual slip of a touching cluster after 0.1 s",
        "Explicit viscous tangential term (docs/model.md sections 1.4 and 1.6): stable for lambda dt < 2 with the lagged "
        "velocity ('lagged' and the default 'predicted'), lambda dt < 1 with the predicted one "
        "('predicted_all'); lambda = lambda_max of the cluster's "
        "viscous operator M^-1 G (see ssf_taichi/verify/friction.py). The single-contact "
        "material.tangential_rate gives 2 gamma/m (pair) and gamma/m (wall) without rotation, "
        "7 gamma/m and 3.5 gamma/m with rotation.",
        "dt as a multiple of 2/lambda_max and the default dt; rotation on/off; velocity estimate")
    for key, t in th.items():
        sel = sorted([r for r in rows if _key(r) == key], key=lambda r: r["dt_s"])
        res["tables"].append(dict(
            title=f"{key}: lambda_max = {fmt(t['lambda_max'], 4)} 1/s (2/lambda_max = "
                  f"{fmt(2 / t['lambda_max'], 3)} s); default dt {fmt(t['dt_default_s'], 3)} s, "
                  f"accepted up to {fmt(t['dt_limit_s'], 3)} s",
            columns=["dt (s)", "lambda dt", "dt/default", "accepted w/o --unsafe", "slip t=0 (m/s)",
                     "slip 0.01 s", "slip 0.1 s", "decays", "monotone", "guard", "wall (s)"],
            rows=[[fmt(r["dt_s"]), fmt(r["lambda_dt"]), fmt(r["dt_over_default"]),
                   fmt(r["accepted_without_unsafe"]), fmt(r["residual_initial"]), fmt(r["residual_first"]),
                   fmt(r["residual_final"]), fmt(r["stable"]), fmt(r["monotone"]),
                   r["guard_error"] or "none tripped", fmt(r["wall_s"])] for r in sel]))
    res["tables"].append(dict(
        title="Stability limits: measured (bracket of lambda dt) against theory",
        columns=["variant", "largest stable lambda dt", "smallest unstable lambda dt", "theory",
                 "default dt: lambda dt", "default stable", "dt_limit: lambda dt"],
        rows=[[k, fmt(t["largest_stable_lambda_dt"]), fmt(t["smallest_unstable_lambda_dt"]),
               f"< {t['theory_lambda_dt']:g}" if math.isfinite(t['theory_lambda_dt']) else "any (exponential)", fmt(t["default_lambda_dt"]), fmt(t["default_stable"]),
               fmt(t["limit_lambda_dt"])] for k, t in th.items()]))
    bed = sweep(ctx).get("bed") or []
    if bed:
        res["tables"].append(dict(
            title=f"Settled drum2d bed (D 0.15 m, {bed[0]['n']} grains) at rest with rotation on, 0.1 s: "
                  "viscous share of the tangential contacts (chatter drives contacts into the Coulomb branch)",
            columns=["estimate / friction", "dt / default", "dt (s)", "lambda_max dt", "viscous share (samples)",
                     "late mean", "max slip (m/s)", "wall (s)"],
            rows=[[f"{b['estimate']} / {b['integrator']}", fmt(b["factor"]), fmt(b["dt_s"]), fmt(b["lambda_dt"]),
                   " ".join(fmt(v, 2) for v in b["viscous_share"]), fmt(b["viscous_share_late"]),
                   fmt(b["slip_max"]), fmt(b["wall_s"])] for b in bed]))
    series_h, series_t = {}, {}
    for key in th:
        sel = sorted([r for r in rows if _key(r) == key], key=lambda r: r["dt_s"])
        series_h[key] = ([r["lambda_dt"] for r in sel], [r["residual_final"] for r in sel])
        series_t[key] = ([r["wall_s"] for r in sel], [r["residual_final"] for r in sel])
    pdir = ctx.plot_dir
    res["plots"] += [
        loglog_plot(pdir / "friction_residual_vs_lambda_dt.png", series_h, "lambda_max dt",
                    "residual slip after 0.1 s (m/s)", "Tangential friction: residual slip against dt",
                    vlines={"predicted_all limit 1": 1.0, "lagged and predicted limit 2": 2.0}),
        loglog_plot(pdir / "friction_residual_vs_walltime.png", series_t, "wall time of the 0.1 s run (s)",
                    "residual slip after 0.1 s (m/s)", "Tangential friction: residual against run time"),
    ]
    text = []
    for key, t in th.items():
        text.append(dict(
            text=f"tangential friction, {key}: stable up to lambda dt = {fmt(t['largest_stable_lambda_dt'], 3)}, "
                 f"chatters from {fmt(t['smallest_unstable_lambda_dt'], 3)} (theory "
                 f"{t['theory_lambda_dt']:g}); "
                 f"the default dt {fmt(t['dt_default_s'], 3)} s sits at lambda dt = {fmt(t['default_lambda_dt'], 3)}: "
                 f"{'stable' if t['default_stable'] else 'UNSTABLE (silent chatter)'}",
            key=None, value=None))
    for key in th:
        bad = [r for r in rows if r["accepted_without_unsafe"] and not r["stable"]
               and _key(r) == key]
        if not bad:
            continue
        r = min(bad, key=lambda r: r["dt_s"])
        text.append(dict(
            text=f"GUARD GAP: dt = {fmt(r['dt_s'], 3)} s (rotation {'on' if r['rotation'] else 'off'}, "
                 f"{r['estimate']}) is accepted without --unsafe (limit {fmt(r['dt_limit_s'], 3)} s) but "
                 f"chatters in the cluster (lambda_max dt = {fmt(r['lambda_dt'], 3)}): the limit uses the "
                 "single-contact rate", key=None, value=None))
    if bed:
        b1 = [b for b in bed if b["estimate"] == "predicted" and b["factor"] == 1.0 and b["integrator"] == "explicit"]
        b8 = [b for b in bed if b["estimate"] == "predicted" and b["factor"] == 0.8 and b["integrator"] == "explicit"]
        if b1 and b8:
            text.append(dict(
                text=f"settled drum bed with rotation at the default dt: lambda_max dt = {fmt(b1[0]['lambda_dt'], 3)}, "
                     f"viscous share {fmt(b1[0]['viscous_share_late'], 2)} against {fmt(b8[0]['viscous_share_late'], 2)} "
                     "at 0.8 x default dt", key=None, value=None))
    res["headline_text"] = text
    res["headline"] = {k: dict(largest_stable_lambda_dt=t["largest_stable_lambda_dt"],
                               smallest_unstable_lambda_dt=t["smallest_unstable_lambda_dt"],
                               default_stable=t["default_stable"]) for k, t in th.items()}
    res["data"] = dict(rows=rows, thresholds=th, bed=bed)
    res["notes"] += [
        "Residual = max over contacts of |v_t| (contact-point slip including spin). 'decays': the "
        f"residual at 0.1 s is below {DECAY} x its value at 0.01 s; 'monotone': no sample rises "
        "more than 5 % above the previous one.",
        "Past the limit nothing trips: the slip is capped by the Coulomb branch and no guard "
        "(NaN, energy, overlap) sees it. The engine's only trace is the viscous share of "
        "tangential contacts in the diagnostics.",
        "The cluster's lambda_max exceeds the single-contact rate of material.tangential_rate "
        "because a grain's contacts add up (floor + two neighbours); the code's dt_limit and "
        "default dt use the single-contact rate, so in a bed the real margin is smaller than "
        "SAFETY_TANGENTIAL suggests.",
    ]
    return res


def roll_run(integ: str, dt: float, v0: float = 0.1, mu: float = 0.5) -> dict:
    """A 3D grain set sliding without spin on a floor (rotation on): Coulomb friction mu m g
    brakes the slip until it rolls; rigid-body theory: rolling from t* = 2 v0 / (7 mu g) at
    v = 5/7 v0 (solid sphere). Returns the final speed and the time the slip fell below 1 %."""
    import taichi as ti
    from ..engine import Simulation
    from ..model import GRAVITY
    mat = WHEAT.with_(rotation=True, mu_pw=mu, tangential_integrator=integ)
    deq = mat.mass * GRAVITY / mat.k_n
    b = ModelBuilder(3, mat)
    b.add_grains([[0.0, 0.0, mat.radius - deq]], v=[[v0, 0.0, 0.0]])
    b.add_wall(Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), name="floor"))
    sim = Simulation(b.finalize((-0.01, -0.01, -0.01), (0.2, 0.01, 0.01)), dt=dt, unsafe=True)
    t_star = 2 * v0 / (7 * mu * GRAVITY)
    n = max(1, int(round(0.05 * t_star / dt)))
    t_roll, slips = None, []
    sim.warmup()
    t0 = time.perf_counter()
    while sim.t < 3 * t_star:
        sim.advance(n, check=False)
        st = sim.state()
        slip = abs(st["v"][0, 0] - st["w"][0, 1] * mat.radius)  # v_x - w_y r: contact-point slip
        slips.append(slip)
        if t_roll is None and slip < 0.01 * v0:
            t_roll = sim.t
    ti.sync()
    wall = time.perf_counter() - t0
    v_end = float(sim.state()["v"][0, 0])
    return dict(integrator=integ, dt_s=dt, v_end=v_end, v_end_theory=5 / 7 * v0,
                v_end_rel_error=v_end / (5 / 7 * v0) - 1, t_roll_s=t_roll, t_roll_theory_s=t_star,
                slip_end=slips[-1], slip_max_late=float(max(slips[len(slips) // 2:])), wall_s=wall)


@register("rolling", "Sliding-to-rolling transition of a grain on a floor, per friction integrator",
          order=21)
def rolling_case(ctx) -> dict:
    """Rigid-body reference: rolling from t* = 2 v0 / (7 mu g) at 5/7 v0; Coulomb branch
    while sliding, viscous (stick) branch once rolling. Explicit friction at its accepted dt
    with rotation, and beyond it; exponential at the explicit dt, the default dt and 2x it."""
    ctx.init("f64")
    lim_x = time_step_limits(WHEAT.with_(rotation=True, tangential_integrator="explicit"))
    lim_e = time_step_limits(WHEAT.with_(rotation=True, tangential_integrator="exponential"))
    cases = [("explicit", lim_x["dt_default"]), ("explicit", lim_e["dt_default"]),
             ("exponential", lim_x["dt_default"]), ("exponential", lim_e["dt_default"])]
    if ctx.level == "full":
        cases.append(("exponential", 2 * lim_e["dt_default"]))
    rows = [roll_run(i, dt) for i, dt in cases]
    res = case_result("Sliding to rolling (3D grain on a floor, rotation on, v0 0.1 m/s, mu 0.5)",
                      "rigid-body theory: rolling from t* = 2 v0/(7 mu g) at 5/7 v0",
                      "friction integrator and dt")
    res["tables"].append(dict(
        title="final speed and rolling onset against theory",
        columns=["friction", "dt (s)", "v end / (5/7 v0) - 1", "t roll (s)", "t* (s)",
                 "late max slip (m/s)", "wall (s)"],
        rows=[[r["integrator"], fmt(r["dt_s"]), fmt(r["v_end_rel_error"]), fmt(r["t_roll_s"]),
               fmt(r["t_roll_theory_s"]), fmt(r["slip_max_late"]), fmt(r["wall_s"])] for r in rows]))
    e_def = [r for r in rows if r["integrator"] == "exponential" and r["dt_s"] == lim_e["dt_default"]][0]
    res["headline_text"] = [dict(
        text=f"rolling (exponential friction at the default dt {fmt(e_def['dt_s'], 3)} s): final speed "
             f"{fmt(100 * e_def['v_end_rel_error'], 2)} % from 5/7 v0, rolling onset "
             f"{fmt(e_def['t_roll_s'], 3)} s vs {fmt(e_def['t_roll_theory_s'], 3)} s, late slip "
             f"{fmt(e_def['slip_max_late'], 2)} m/s", key=None, value=None)]
    res["headline"] = dict(v_end_rel_error_default=e_def["v_end_rel_error"],
                           late_slip_default=e_def["slip_max_late"])
    res["data"] = dict(rows=rows)
    return res
