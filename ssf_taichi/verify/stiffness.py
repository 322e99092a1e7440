"""Case family: how much a settled bed and a drum's mixing move with the contact stiffness.

System: scene drum2d, D = 0.15 m, fill 0.33 (the thesis' N = 277), 5 rpm, filled and settled
at rest, then turned for a fraction of a rotation. The stiffness is scaled by the scene
parameter stiffness_scale s: k_n x s, eta_n x sqrt(s) (the restitution stays the same), and the
default dt follows the contact time, dt ~ 1/sqrt(s), so run time grows as sqrt(s).
Measured: settled bed (before turning): top height (95th percentile of z + r above the drum
bottom), centroid height, mean and max grain-grain overlap / d, contacts per grain; while
turning: the entropy-of-mixing curve S(rotations) (the scene's cell size, docs/model.md section 3.2, on a
grid fixed to the drum).
Reference: there is none in closed form; the numbers are compared with the thesis stiffness
(s = 1) and, as a noise floor, with the same stiffness and another packing seed (the mixing
curve of a granular flow is chaotic, so two runs never agree sample by sample).
Knob: stiffness_scale (1, 4, 16; full: 64). Timing: wall seconds of the turning run (DEM
stepping, JIT excluded); settling is reported apart (it includes its own JIT compile).
"""
from __future__ import annotations

import time

import numpy as np

from ..analysis import entropy_of_mixing
from .common import case_result, contact_list, fmt, register
from .report import loglog_plot

D = 0.15
FILL = 0.33
RPM = 5.0


def _levels(level):
    return {"smoke": dict(scales=(1, 4), rotations=0.02, samples=4, seed_check=False),
            "quick": dict(scales=(1, 4, 16), rotations=0.1, samples=10, seed_check=True),
            "full": dict(scales=(1, 4, 16, 64), rotations=0.5, samples=25, seed_check=True)}[level]


def bed_metrics(model) -> dict:
    x, r = model.x, model.radius
    R = D / 2
    pairs, ov, walls = contact_list(model, x)
    n = max(len(x), 1)
    return dict(top_height_m=float(np.percentile(x[:, 1] + r, 95) + R),
                centroid_height_m=float(x[:, 1].mean() + R),
                mean_overlap_rel=float((ov / (2 * r[pairs[:, 0]])).mean()) if len(ov) else 0.0,
                max_overlap_rel=float((ov / (2 * r[pairs[:, 0]])).max()) if len(ov) else 0.0,
                mean_wall_overlap_rel=float(np.mean([w[2] / (2 * r[w[0]]) for w in walls])) if walls else 0.0,
                contacts_per_grain=float((2 * len(pairs) + len(walls)) / n))


def run_drum(ctx, scale: float, seed: int, rotations: float, samples: int, rpm: float = RPM) -> dict:
    """One settled drum2d bed (D, FILL) turned at `rpm` for `rotations`: the entropy curve at
    `samples` + 1 marks, wall time of the turning (JIT excluded), and the grains' mean
    displacement over it (m)."""
    import taichi as ti
    from ..engine import Simulation
    from ..scene import Context, load_scene, resolve_params
    scene = load_scene("drum2d")
    p = resolve_params(scene, {"diameter": D, "fill": FILL, "rpm": rpm, "stiffness_scale": scale})
    t0 = time.perf_counter()
    setup = scene.build(p, Context(seed=seed, arch=ctx.arch, log=lambda s: None))
    settle_s = time.perf_counter() - t0
    model = setup.model
    bed = bed_metrics(model)
    sim = Simulation(model)
    cell = setup.analysis["entropy"]["cell_size"]
    n_total = int(round(rotations * 2 * np.pi / abs(setup.omega) / sim.dt))
    marks = np.linspace(0, n_total, samples + 1).round().astype(int)
    sim.warmup()
    sim.check()
    rot, S, wall = [], [], 0.0
    x0 = sim.state()["x"]
    for k, m in enumerate(marks):
        if k:
            ti.sync()
            t1 = time.perf_counter()
            sim.advance(int(m - marks[k - 1]), check=True)
            ti.sync()
            wall += time.perf_counter() - t1
        st = sim.state()
        rot.append(sim.t * abs(setup.omega) / (2 * np.pi))
        # cells fixed to the drum's box (not to the grains' extent, which shifts every sample)
        S.append(float(entropy_of_mixing(st["x"], st["tag"], cell, origin=(-D / 2, -D / 2))))
    disp = float(np.linalg.norm(st["x"] - x0, axis=1).mean())
    return dict(model=model, scale=scale, seed=seed, rpm=rpm, dt_s=sim.dt, steps=sim.step_count, wall_s=wall,
                settle_s=settle_s, mean_displacement_m=disp,
                n=sim.n, k_n=model.material.k_n, eta_n=model.material.eta_n, bed=bed,
                rotations=rot, entropy=S, cell_size_m=cell)


@register("stiffness", "Bed stiffness: settled bed and drum mixing at k_n x1, x4, x16", order=30)
def stiffness_case(ctx) -> dict:
    ctx.init("f64")
    cfg = _levels(ctx.level)
    runs = []
    for s in cfg["scales"]:
        runs.append(run_drum(ctx, s, 0, cfg["rotations"], cfg["samples"]))
        ctx.log(f"  stiffness: x{s} done ({runs[-1]['steps']} steps, {runs[-1]['wall_s']:.1f} s)")
    noise = run_drum(ctx, 1, 1, cfg["rotations"], cfg["samples"]) if cfg["seed_check"] else None
    base = runs[0]

    def moved(r):
        b, rb = r["bed"], base["bed"]
        return dict(top_height_rel=(b["top_height_m"] - rb["top_height_m"]) / rb["top_height_m"],
                    centroid_height_rel=(b["centroid_height_m"] - rb["centroid_height_m"]) / rb["centroid_height_m"],
                    mean_overlap_rel_change=(b["mean_overlap_rel"] - rb["mean_overlap_rel"]) / rb["mean_overlap_rel"],
                    entropy_max_abs_diff=float(np.max(np.abs(np.subtract(r["entropy"], base["entropy"])))),
                    final_entropy_diff=r["entropy"][-1] - base["entropy"][-1])

    for r in runs[1:] + ([noise] if noise else []):
        r["moved"] = moved(r)
    res = case_result(
        "Bed stiffness: settled bed and drum mixing against k_n",
        "No closed form: compared with the thesis stiffness k_n = 125 N/m (x1), and with x1 at "
        "another packing seed as the noise floor of a chaotic granular flow.",
        "stiffness_scale s (k_n x s, eta_n x sqrt(s), default dt ~ 1/sqrt(s))")
    rows = []
    for r in runs + ([noise] if noise else []):
        b = r["bed"]
        mv = r.get("moved", {})
        rows.append([f"x{r['scale']:g}" + (" seed 1" if r["seed"] else ""), fmt(r["k_n"]), fmt(r["dt_s"]),
                     fmt(r["steps"]), fmt(r["wall_s"]), fmt(r["settle_s"]), fmt(b["top_height_m"], 4),
                     fmt(b["centroid_height_m"], 4), fmt(b["mean_overlap_rel"]), fmt(b["max_overlap_rel"]),
                     fmt(b["contacts_per_grain"]), fmt(r["entropy"][-1]),
                     fmt(mv.get("top_height_rel")), fmt(mv.get("mean_overlap_rel_change")),
                     fmt(mv.get("entropy_max_abs_diff"))])
    res["tables"].append(dict(
        title=f"drum2d D = {D} m, fill {FILL}, N = {base['n']}, {RPM:g} rpm, {cfg['rotations']} rotation "
              f"(overlaps relative to d; changes relative to x1 seed 0)",
        columns=["stiffness", "k_n (N/m)", "dt (s)", "steps", "wall (s)", "settle (s, incl. JIT)",
                 "bed top (m)", "centroid (m)", "mean overlap", "max overlap", "contacts/grain",
                 "S final", "d top (rel)", "d mean overlap (rel)", "max |d S|"],
        rows=rows))
    others = runs[1:]
    series = {
        "|d bed top| / top": ([r["wall_s"] for r in others], [abs(r["moved"]["top_height_rel"]) for r in others]),
        "|d centroid| / centroid": ([r["wall_s"] for r in others], [abs(r["moved"]["centroid_height_rel"]) for r in others]),
        "max |d S| over the curve": ([r["wall_s"] for r in others], [r["moved"]["entropy_max_abs_diff"] for r in others]),
    }
    hl = {"seed noise of max |d S|": noise["moved"]["entropy_max_abs_diff"]} if noise else None
    pdir = ctx.plot_dir
    res["plots"].append(loglog_plot(
        pdir / "stiffness_change_vs_walltime.png", series, "wall time of the turning run (s), JIT excluded",
        "change against k_n x1", "Bed stiffness: what moves, against run time", hlines=hl))
    curves = {f"x{r['scale']:g}": (r["rotations"], r["entropy"]) for r in runs}
    if noise:
        curves["x1 seed 1"] = (noise["rotations"], noise["entropy"])
    res["plots"].append(loglog_plot(pdir / "stiffness_entropy_curves.png", curves, "rotations",
                                    "entropy of mixing S", "Mixing curves at each stiffness",
                                    logx=False, logy=False))
    ov = {f"x{r['scale']:g}": r["bed"]["mean_overlap_rel"] for r in runs}
    res["headline_text"] = [dict(
        text=f"bed stiffness (drum2d D {D} m, {base['n']} grains): mean overlap "
             + ", ".join(f"{k} {fmt(v, 2)} d" for k, v in ov.items())
             + f"; bed top moves {fmt(max(abs(r['moved']['top_height_rel']) for r in others), 2)} (rel.) and "
               f"the mixing curve by max |dS| = {fmt(max(r['moved']['entropy_max_abs_diff'] for r in others), 2)}"
             + (f" (seed-to-seed noise {fmt(noise['moved']['entropy_max_abs_diff'], 2)})" if noise else "")
             + f" over {cfg['rotations']} rotation, for x{runs[-1]['scale']:g} the run time",
        key=None, value=None)]
    res["headline_text"][0]["text"] += (f" (x{runs[-1]['wall_s'] / max(base['wall_s'], 1e-12):.1f} "
                                        f"that of x1)")
    res["headline"] = {f"x{r['scale']:g}": dict(mean_overlap_rel=r["bed"]["mean_overlap_rel"],
                                                 top_height_m=r["bed"]["top_height_m"],
                                                 wall_s=r["wall_s"], **r.get("moved", {})) for r in runs}
    res["data"] = dict(runs=runs, seed_noise=noise, config=cfg, D=D, fill=FILL, rpm=RPM)
    res["notes"] += [
        "The mean overlap scales as 1/k_n (weight / k_n): the bed of the thesis stiffness is "
        "visibly softer than a real wheat bed, but its height changes by a fraction of a grain.",
        "The mixing-curve differences between stiffnesses should be read against the seed "
        "noise row: a difference below it means stiffness is not resolvable at this run length.",
        "Settling reuses the on-disk bed cache (ssf_taichi.settle) when it has the bed.",
    ]
    # explicit tangential limit in a real bed: the settled x1 bed's lambda_max with rotation on
    lam = bed_lambda(base["model"])
    res["data"]["bed_lambda"] = lam
    res["tables"].append(dict(
        title="Viscous tangential operator of the settled x1 bed (as in ssf_taichi/verify/friction.py)",
        columns=["rotation", "lambda_max (1/s)", "default dt (s)", "lambda_max x default dt", "stable if <"],
        rows=[[("on" if k == "rotation_on" else "off"), fmt(v["lambda_max"], 4), fmt(v["dt_default_s"]),
               fmt(v["lambda_dt_default"]), "2"] for k, v in lam.items()]))
    res["headline_text"].append(dict(
        text="settled drum bed: the explicit friction limit at the default dt is lambda_max dt = "
             + ", ".join(f"{fmt(v['lambda_dt_default'], 3)} (rotation {'on' if k == 'rotation_on' else 'off'})"
                         for k, v in lam.items()) + " (stable below 2)", key=None, value=None))
    ctx.extras["stiffness_bed_lambda"] = lam
    for r in runs + ([noise] if noise else []):
        r.pop("model", None)
    return res


def bed_lambda(model) -> dict:
    """lambda_max of the bed's viscous tangential operator, rotation off and on, and the
    lambda dt it gives at the default dt of each."""
    from dataclasses import replace
    from ..material import time_step_limits
    from .friction import lambda_max
    out = {}
    for rot in (False, True):
        m = replace(model, material=model.material.with_(rotation=rot))
        lam = lambda_max(m)
        dt = time_step_limits(m.material)["dt_default"]
        out["rotation_on" if rot else "rotation_off"] = dict(lambda_max=lam, dt_default_s=dt,
                                                             lambda_dt_default=lam * dt)
    return out
