"""The studies of thesis chapter 7 with the ssf_drum scene (two-phase growth model, frozen bed).

Studies (--only NAME[,NAME]; all by default):
  validation  D 0.3 m (premixed 0.5 rot, the scene default), aeration 0:6,30:15 L/min, 60 h
              (Fig. 7.4 left, 7.5): O2 uptake at 40 and 48 h against the thesis (about 0.14 mol/h
              near 40 h; 77 % of the optimum-temperature uptake at 48 h; 97 % of optimal growth
              near 40 h), bed mean/max and sensor temperatures at 40, 48, 54, 60 h and the first
              hour the mean, the max or a sensor exceeds 40 degC (thesis: above 40 degC in the
              last hours).
  schedules   the same bed, 60 h: (a) optimum=true (every grain held at 34 degC), (b) 0:6,30:15,
              (c) constant 0:6 (Fig. 7.4 right); the ratios b/a and c/a of the O2 uptake at 40 and
              48 h.
  scaleup     D 0.3, 0.6, 1.0 m at a constant 6, 24, 66.7 L/min (aeration ~ D^2), 100 h (Fig. 7.7);
              length 4/3 D (L/D of the 0.4 m x 0.3 m drum), settled bed (premix_rotations 0: the
              premix of the 1.0 m bed is unaffordable), N from the scene (drum2d count ~ D^2), M auto
              (32 D / 0.3). Uptake per kg of initial dry matter (IDM) of the drum (N x L/d_p grains
              x C_s0), so that the sizes compare; the optimum curve is the same per kg for every size.
  yield       biomass yield at 45 h vs drum radius 0.15, 0.3, 0.5 m for base aeration 3, 6, 15 L/min
              at r = 0.15 m scaled by (r / 0.15)^2 (Fig. 7.8); 45 h, settled bed, L = 4/3 D as above.
Every run is one run_scene call (outputs under OUT/runs/<study>_<case>/: metrics.csv every 600 s,
summary.json, the scene's plots); a failed run is recorded with its error and the others go on.
Wall times: summary total_time_s (everything, settle included when not cached), setup_time_s and
the module's integrate_wall_s. Writes OUT/results.md, OUT/results.json, OUT/ssf_*.png and copies
the figures to docs/figures/ (not with --quick, not with --no-docs).

    python benchmarks/ssf_studies.py                       # all studies, ~10-20 min on 2 cores
    python benchmarks/ssf_studies.py --only validation,schedules --resume
    python benchmarks/ssf_studies.py --quick --out outputs/ssf_studies_quick   # durations / 10
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ("validation", "schedules", "scaleup", "yield")
THESIS = dict(o2_40h_mol_h=0.14, ratio_48h=0.77, growth_ratio_40h=0.97, T_hot_C=40.0)
SCALE_D = ((0.3, 6.0), (0.6, 24.0), (1.0, 66.7))
YIELD_R = (0.15, 0.3, 0.5)
YIELD_BASE = (3.0, 6.0, 15.0)


# -- helpers ---------------------------------------------------------------------------------
def load_metrics(run_dir: Path) -> dict:
    """metrics.csv -> dict of float arrays (ssf_* columns and time_s)."""
    p = run_dir / "metrics.csv"
    if not p.exists():
        return {}
    with open(p) as f:
        rows = list(csv.DictReader(f))
    out = {}
    for k in rows[0] if rows else []:
        vals = []
        for r in rows:
            try:
                vals.append(float(r[k]))
            except (TypeError, ValueError):
                vals.append(math.nan)
        out[k] = np.array(vals)
    if "ssf_time_h" in out:   # one row per module sample; drop duplicates of the same time
        _, idx = np.unique(out["ssf_time_h"], return_index=True)
        out = {k: v[idx] for k, v in out.items()}
    return out


def at(m: dict, key: str, hour: float):
    t, y = m.get("ssf_time_h"), m.get(key)
    if t is None or y is None or len(t) == 0 or not (t[0] - 1e-9 <= hour <= t[-1] + 1e-9):
        return None
    return float(np.interp(hour, t, y))


def first_above(m: dict, key: str, level: float):
    """First hour (linear interpolation) at which column `key` exceeds `level`; None if never."""
    t, y = m.get("ssf_time_h"), m.get(key)
    if t is None or y is None:
        return None
    above = np.flatnonzero(y > level)
    if len(above) == 0:
        return None
    k = int(above[0])
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (level - y[k - 1]) * (t[k] - t[k - 1]) / (y[k] - y[k - 1]))


def optimum_biomass(hours) -> np.ndarray:
    """Biomass yield (kg/kg IDM) of the closed-form optimum run (every grain at 34 degC)."""
    from ssf_taichi.modules.history import ZERO_C_K
    from ssf_taichi.twophase.params import GrowthParams, TwoPhaseParams
    g, p = GrowthParams(), TwoPhaseParams()
    mu = float(g.mu_max(34.0 + ZERO_C_K))
    return g.logistic(np.asarray(hours, float) * 3600.0, mu) / p.C_s0_kg


def sensor_keys(m: dict) -> list:
    return sorted(k for k in m if k.startswith("ssf_T_T") and k.endswith("_C"))


def fmt(v, f="{:.3g}"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f.format(v)


def scene_params() -> set:
    from ssf_taichi.scene import load_scene
    return {p.name for p in load_scene("ssf_drum").PARAMS}


class Runner:
    def __init__(self, out: Path, resume: bool, quick: bool):
        self.out, self.resume, self.quick = out, resume, quick
        self.records = {}

    def run(self, key: str, overrides: dict, hours: float) -> dict:
        from ssf_taichi.run import run_scene
        hours = hours / 10.0 if self.quick else hours
        if "maps_every" in scene_params() and "maps_every" not in overrides:
            overrides = {**overrides, "maps_every": 0.0}   # no maps movie (cost, disk)
        d = self.out / "runs" / key
        rec = dict(key=key, overrides=overrides, duration_h=hours, dir=str(d))
        summ_p = d / "summary.json"
        s = None
        if self.resume and summ_p.exists():
            try:
                s0 = json.loads(summ_p.read_text())
                if s0.get("status") == "completed" and abs(s0.get("duration_s", -1) - hours * 3600) < 1:
                    s, rec["resumed"] = s0, True
            except (OSError, ValueError):
                s = None
        if s is None:
            print(f"[{time.strftime('%H:%M:%S')}] run {key}: {overrides}, {hours:g} h", flush=True)
            t0 = time.perf_counter()
            try:
                s = run_scene("ssf_drum", overrides=overrides, duration_s=hours * 3600.0, out_dir=d, frames=0,
                              movie="none", progress=False, metrics_every_s=600.0, log=lambda *a: None,
                              overwrite=True)   # an unfinished earlier attempt is replaced
            except Exception as e:   # recorded; the other runs go on
                rec["status"] = "failed"
                rec["error"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"[:400]
                rec["wall_s"] = time.perf_counter() - t0
                traceback.print_exc()
                print(f"    FAILED after {rec['wall_s']:.1f} s: {rec['error']}", flush=True)
                self.records[key] = rec
                return rec
        ssf = (s.get("results") or {}).get("ssf", {})
        rec.update(status=s.get("status"), total_time_s=s.get("total_time_s"), setup_time_s=s.get("setup_time_s"),
                   integrate_wall_s=ssf.get("integrate_wall_s"), n_particles=s.get("particles"),
                   M=(s.get("parameters_si") or {}).get("M"), slab_to_drum=ssf.get("slab_to_drum"),
                   steps=ssf.get("steps"), rejected_steps=ssf.get("rejected_steps"),
                   o2_mol_h_at=ssf.get("o2_mol_h_at"), o2_optimum_mol_h_at=ssf.get("o2_optimum_mol_h_at"),
                   o2_ratio_to_optimum_at=ssf.get("o2_ratio_to_optimum_at"),
                   yield_45h=ssf.get("biomass_yield_kg_per_kg_idm_at_45h"),
                   balances={k: v for k, v in (ssf.get("balances") or {}).items() if k.endswith("rel_error")},
                   grid=ssf.get("grid"), pressure_s=(ssf.get("pressure") or {}).get("seconds"))
        if s.get("status") != "completed":
            rec["error"] = str(s.get("error"))[:400]
        m = load_metrics(d)
        rec["_m"] = m
        if rec["yield_45h"] is None:
            rec["yield_45h"] = at(m, "ssf_biomass_kg_kg", 45.0)
        print(f"    {key}: {rec['status']}, total {fmt(rec['total_time_s'])} s, integrate "
              f"{fmt(rec['integrate_wall_s'])} s, N {rec['n_particles']}, M {rec['M']}", flush=True)
        self.records[key] = rec
        return rec


def wall_cols(r: dict) -> str:
    return f"{fmt(r.get('total_time_s'), '{:.1f}')} / {fmt(r.get('integrate_wall_s'), '{:.1f}')}"


def status_note(r: dict) -> str:
    if r.get("status") == "completed":
        return "resumed" if r.get("resumed") else ""
    return f"FAILED: {r.get('error')}"


# -- plotting --------------------------------------------------------------------------------
def plt_mod():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save(fig, path: Path, figs: list):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt_mod().close(fig)
    figs.append(path)


# -- studies ---------------------------------------------------------------------------------
def study_validation(R: Runner, figs: list) -> dict:
    r = R.run("validation", {"aeration": "0:6,30:15"}, 60.0)
    res = dict(runs=["validation"])
    m = r.get("_m") or {}
    if not m:
        res["error"] = r.get("error")
        return res
    hours = (40.0, 48.0, 54.0, 60.0)
    sens = sensor_keys(m)
    res["o2_mol_h"] = {f"{h:g}h": at(m, "ssf_o2_mol_h", h) for h in (40.0, 48.0)}
    res["o2_ratio_to_optimum"] = {f"{h:g}h": (at(m, "ssf_o2_mol_h", h) / at(m, "ssf_o2_optimum_mol_h", h)
                                              if at(m, "ssf_o2_mol_h", h) is not None else None) for h in (40.0, 48.0)}
    bo = optimum_biomass([40.0])[0]
    b40 = at(m, "ssf_biomass_kg_kg", 40.0)
    res["biomass_40h"] = b40
    res["biomass_optimum_40h"] = float(bo)
    res["growth_ratio_40h"] = b40 / bo if b40 is not None else None
    res["T_C"] = {f"{h:g}h": {k: at(m, k, h) for k in ["ssf_T_mean_C", "ssf_T_max_C"] + sens} for h in hours}
    res["first_hour_above_40C"] = {k: first_above(m, k, 40.0) for k in ["ssf_T_mean_C", "ssf_T_max_C"] + sens}
    res["summary_o2_mol_h_at"] = r.get("o2_mol_h_at")
    res["summary_ratio_at"] = r.get("o2_ratio_to_optimum_at")
    res["yield_45h"] = r.get("yield_45h")
    res["balances"] = r.get("balances")
    plt = plt_mod()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    t = m["ssf_time_h"]
    ax[0].plot(t, m["ssf_o2_mol_h"], label="model, 0:6,30:15 L/min")
    ax[0].plot(t, m["ssf_o2_optimum_mol_h"], "--", label="optimum (34 degC everywhere)")
    ax[0].plot([40.0], [THESIS["o2_40h_mol_h"]], "ks", label="thesis: ~0.14 mol/h near 40 h")
    ax[0].set(xlabel="time (h)", ylabel="O2 uptake of the drum (mol/h)", title="D 0.3 m: O2 uptake (Fig. 7.4)")
    ax[0].legend(fontsize=8)
    ax[1].plot(t, m["ssf_T_mean_C"], label="bed mean")
    ax[1].plot(t, m["ssf_T_max_C"], label="bed max")
    for k in sens:
        ax[1].plot(t, m[k], lw=1, label=k[6:-2])
    ax[1].axhline(40.0, color="k", ls=":", lw=1)
    ax[1].set(xlabel="time (h)", ylabel="temperature (degC)", title="bed temperatures (Fig. 7.5)")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    save(fig, R.out / "ssf_validation.png", figs)
    return res


def study_schedules(R: Runner, figs: list) -> dict:
    cases = {"a": ("optimum (grains held at 34 degC), 0:6,30:15", {"aeration": "0:6,30:15", "optimum": True}),
             "b": ("0:6,30:15 L/min", {"aeration": "0:6,30:15"}),
             "c": ("constant 6 L/min", {"aeration": "0:6"})}
    recs = {k: R.run(f"schedules_{k}", ov, 60.0) for k, (_, ov) in cases.items()}
    res = dict(runs=[f"schedules_{k}" for k in cases], labels={k: v[0] for k, v in cases.items()})
    o2 = {k: {f"{h:g}h": at(r.get("_m") or {}, "ssf_o2_mol_h", h) for h in (40.0, 48.0)} for k, r in recs.items()}
    res["o2_mol_h"] = o2
    for k in ("b", "c"):
        res[f"{k}/a"] = {h: (o2[k][h] / o2["a"][h] if o2[k][h] is not None and o2["a"][h] else None)
                         for h in ("40h", "48h")}
    res["a/closed_form_optimum"] = {f"{h:g}h": (at(recs["a"].get("_m") or {}, "ssf_o2_mol_h", h)
                                                / at(recs["a"].get("_m") or {}, "ssf_o2_optimum_mol_h", h)
                                                if at(recs["a"].get("_m") or {}, "ssf_o2_mol_h", h) else None)
                                    for h in (40.0, 48.0)}
    res["yield_45h"] = {k: r.get("yield_45h") for k, r in recs.items()}
    res["T_max_C_48h"] = {k: at(r.get("_m") or {}, "ssf_T_max_C", 48.0) for k, r in recs.items()}
    plt = plt_mod()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for k, r in recs.items():
        m = r.get("_m") or {}
        if m:
            ax.plot(m["ssf_time_h"], m["ssf_o2_mol_h"], label=f"({k}) {cases[k][0]}")
    mb = recs["b"].get("_m") or {}
    if mb:
        ax.plot(mb["ssf_time_h"], mb["ssf_o2_optimum_mol_h"], "k:", lw=1, label="closed-form optimum")
    ax.set(xlabel="time (h)", ylabel="O2 uptake of the drum (mol/h)", title="aeration schedules, D 0.3 m (Fig. 7.4 right)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, R.out / "ssf_schedules.png", figs)
    return res


def idm_kg(r: dict) -> float | None:
    from ssf_taichi.twophase.params import TwoPhaseParams
    if not r.get("n_particles") or not r.get("slab_to_drum"):
        return None
    return r["n_particles"] * r["slab_to_drum"] * TwoPhaseParams().C_s0_kg


def study_scaleup(R: Runner, figs: list) -> dict:
    res = dict(runs=[], cases={})
    recs = {}
    for D, q in SCALE_D:
        key = f"scaleup_D{D:g}"
        recs[D] = r = R.run(key, {"diameter": D, "length": 4.0 / 3.0 * D, "aeration": f"0:{q:g}",
                                   "premix_rotations": 0.0, "n_particles": 0, "M": 0}, 100.0)
        res["runs"].append(key)
        m, kg = r.get("_m") or {}, idm_kg(r)
        c = dict(D_m=D, L_m=4.0 / 3.0 * D, aeration_L_min=q, N=r.get("n_particles"), M=r.get("M"), idm_kg=kg,
                 aeration_L_min_per_kg=q / kg if kg else None, status=r.get("status"), error=r.get("error"))
        if m and kg:
            o2k = m["ssf_o2_mol_h"] / kg
            i = int(np.nanargmax(o2k))
            c.update(peak_mol_h_kg=float(o2k[i]), peak_h=float(m["ssf_time_h"][i]),
                     optimum_peak_mol_h_kg=float(np.nanmax(m["ssf_o2_optimum_mol_h"] / kg)),
                     T_max_C_max=float(np.nanmax(m["ssf_T_max_C"])), T_mean_C_max=float(np.nanmax(m["ssf_T_mean_C"])),
                     yield_45h=r.get("yield_45h"), yield_100h=at(m, "ssf_biomass_kg_kg", 100.0 / (10 if R.quick else 1)))
            for h in (40.0, 48.0):
                v, o = at(m, "ssf_o2_mol_h", h), at(m, "ssf_o2_optimum_mol_h", h)
                c[f"mol_h_kg_{h:g}h"] = v / kg if v is not None else None
                c[f"ratio_{h:g}h"] = v / o if v is not None and o else None
            cum = np.concatenate([[0.0], np.cumsum(np.diff(m["ssf_time_h"]) * 0.5 * (o2k[1:] + o2k[:-1]))])
            cumo = np.concatenate([[0.0], np.cumsum(np.diff(m["ssf_time_h"]) * 0.5
                                                    * (m["ssf_o2_optimum_mol_h"][1:] + m["ssf_o2_optimum_mol_h"][:-1]) / kg)])
            c["o2_total_mol_kg"] = float(cum[-1])
            c["o2_total_ratio_to_optimum"] = float(cum[-1] / cumo[-1]) if cumo[-1] > 0 else None
        res["cases"][f"{D:g}"] = c
    plt = plt_mod()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, (D, q) in enumerate(SCALE_D):
        r = recs[D]
        m, kg = r.get("_m") or {}, idm_kg(r)
        if not m or not kg:
            continue
        col = f"C{k}"
        t = m["ssf_time_h"]
        ax[0].plot(t, 1e3 * m["ssf_o2_mol_h"] / kg, color=col, label=f"D {D:g} m, {q:g} L/min, N {r['n_particles']}")
        ax[0].plot(t, 1e3 * m["ssf_o2_optimum_mol_h"] / kg, color=col, ls="--", lw=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            ax[1].plot(t, m["ssf_o2_mol_h"] / m["ssf_o2_optimum_mol_h"], color=col, label=f"D {D:g} m")
    ax[0].set(xlabel="time (h)", ylabel="O2 uptake (mmol / h / kg IDM)",
              title="scale-up (Fig. 7.7); dashed: optimum (34 degC)")
    ax[1].set(xlabel="time (h)", ylabel="uptake / optimum uptake", title="ratio to the optimum-temperature run")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    save(fig, R.out / "ssf_scaleup.png", figs)
    return res


def study_yield(R: Runner, figs: list) -> dict:
    res = dict(runs=[], cases=[])
    for base in YIELD_BASE:
        for rad in YIELD_R:
            D = 2 * rad
            q = base * (rad / 0.15) ** 2
            key = f"yield_q{base:g}_r{rad:g}"
            r = R.run(key, {"diameter": D, "length": 4.0 / 3.0 * D, "aeration": f"0:{q:.6g}",
                            "premix_rotations": 0.0, "n_particles": 0, "M": 0}, 45.0)
            res["runs"].append(key)
            m = r.get("_m") or {}
            res["cases"].append(dict(key=key, base_L_min=base, radius_m=rad, D_m=D, aeration_L_min=q,
                                     N=r.get("n_particles"), M=r.get("M"), yield_45h=r.get("yield_45h"),
                                     T_max_C_max=float(np.nanmax(m["ssf_T_max_C"])) if m else None,
                                     status=r.get("status"), error=r.get("error")))
    yo = float(optimum_biomass([45.0 / (10 if R.quick else 1)])[0])
    res["optimum_yield_45h"] = yo
    plt = plt_mod()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for base in YIELD_BASE:
        cs = [c for c in res["cases"] if c["base_L_min"] == base and c["yield_45h"] is not None]
        ax.plot([c["radius_m"] for c in cs], [c["yield_45h"] for c in cs], "o-",
                label=f"{base:g} L/min at r 0.15 m (x (r/0.15)^2)")
    ax.axhline(yo, color="k", ls=":", lw=1, label="optimum (34 degC)")
    ax.set(xlabel="drum radius (m)", ylabel="biomass yield at 45 h (kg / kg IDM)", title="yield vs drum size (Fig. 7.8)")
    ax.set_ylim(bottom=0.0)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    save(fig, R.out / "ssf_yield.png", figs)
    return res


# -- report ----------------------------------------------------------------------------------
def report(R: Runner, results: dict) -> str:
    L = [f"# Thesis chapter 7 studies with ssf_drum{' (QUICK: durations / 10)' if R.quick else ''}", ""]
    L += ["Wall times: total = summary total_time_s (setup incl. settle when not cached, integration, "
          "output); integrate = the module's integrate_wall_s. CPU, f64.", ""]
    v = results.get("validation")
    if v:
        r = R.records.get("validation", {})
        L += ["## validation (D 0.3 m, premixed 0.5 rot, 0:6,30:15 L/min, 60 h; Figs. 7.4 left, 7.5)", ""]
        if "o2_mol_h" not in v:
            L += [f"FAILED: {v.get('error')}", ""]
        else:
            L += ["| quantity | model | thesis |", "|---|---|---|",
                  f"| O2 uptake at 40 h (mol/h) | {fmt(v['o2_mol_h']['40h'])} | ~0.14 |",
                  f"| O2 uptake at 48 h (mol/h) | {fmt(v['o2_mol_h']['48h'])} | - |",
                  f"| uptake / optimum at 40 h | {fmt(v['o2_ratio_to_optimum']['40h'])} | - |",
                  f"| uptake / optimum at 48 h | {fmt(v['o2_ratio_to_optimum']['48h'])} | 0.77 |",
                  f"| biomass / optimum biomass at 40 h | {fmt(v['growth_ratio_40h'])} | 0.97 ('97 % of optimal growth') |",
                  f"| biomass yield at 45 h (kg/kg IDM) | {fmt(v['yield_45h'])} | - |",
                  f"| wall: total / integrate (s) | {wall_cols(r)} | - |", ""]
            keys = list(next(iter(v["T_C"].values())).keys())
            L += ["| T (degC) | " + " | ".join(k[6:-2] for k in keys) + " |", "|---" * (len(keys) + 1) + "|"]
            for h, row in v["T_C"].items():
                L.append(f"| {h} | " + " | ".join(fmt(row[k], "{:.1f}") for k in keys) + " |")
            L.append("| first h > 40 degC | " + " | ".join(fmt(v["first_hour_above_40C"][k], "{:.1f}") for k in keys) + " |")
            L += ["", f"Balance closures (rel.): {json.dumps({k: float(f'{x:.2g}') for k, x in (v.get('balances') or {}).items()})}", ""]
    s = results.get("schedules")
    if s:
        L += ["## schedules (D 0.3 m, 60 h; Fig. 7.4 right)", "",
              "| case | O2 40 h (mol/h) | O2 48 h (mol/h) | ratio to (a) 40 h | ratio to (a) 48 h | yield 45 h | T max 48 h (degC) | wall total / integrate (s) | note |",
              "|---|---|---|---|---|---|---|---|---|"]
        for k in ("a", "b", "c"):
            r = R.records.get(f"schedules_{k}", {})
            ra = s.get(f"{k}/a", {"40h": 1.0, "48h": 1.0} if k == "a" else {})
            L.append(f"| ({k}) {s['labels'][k]} | {fmt(s['o2_mol_h'][k]['40h'])} | {fmt(s['o2_mol_h'][k]['48h'])} | "
                     f"{fmt(ra.get('40h'))} | {fmt(ra.get('48h'))} | {fmt(s['yield_45h'][k])} | "
                     f"{fmt(s['T_max_C_48h'][k], '{:.1f}')} | {wall_cols(r)} | {status_note(r)} |")
        L += ["", f"(a) against the closed-form optimum: {s['a/closed_form_optimum']}", ""]
    u = results.get("scaleup")
    if u:
        L += ["## scaleup (Fig. 7.7): constant aeration ~ D^2, 100 h, length 4/3 D, settled bed (premix 0), M auto", "",
              "Uptake per kg initial dry matter of the drum (N x L/d_p grains x 40 mg); the optimum per kg is the same for every size.", "",
              "| D (m) | L (m) | L/min | N | M | IDM (kg) | L/min per kg | peak (mmol/h/kg) at h | optimum peak | "
              "40 h (mmol/h/kg) | 48 h | ratio 40 h | ratio 48 h | O2 total / optimum | T max (degC) | yield 45 h | wall total / integrate (s) | note |",
              "|" + "---|" * 18]
        for D, q in SCALE_D:
            c = u["cases"].get(f"{D:g}", {})
            r = R.records.get(f"scaleup_D{D:g}", {})
            pk = f"{fmt(1e3 * c['peak_mol_h_kg'] if c.get('peak_mol_h_kg') else None)} at {fmt(c.get('peak_h'), '{:.0f}')}"
            L.append(f"| {D:g} | {c['L_m']:.3g} | {q:g} | {c.get('N')} | {c.get('M')} | {fmt(c.get('idm_kg'))} | "
                     f"{fmt(c.get('aeration_L_min_per_kg'))} | {pk} | "
                     f"{fmt(1e3 * c['optimum_peak_mol_h_kg'] if c.get('optimum_peak_mol_h_kg') else None)} | "
                     f"{fmt(1e3 * c['mol_h_kg_40h'] if c.get('mol_h_kg_40h') else None)} | "
                     f"{fmt(1e3 * c['mol_h_kg_48h'] if c.get('mol_h_kg_48h') else None)} | {fmt(c.get('ratio_40h'))} | "
                     f"{fmt(c.get('ratio_48h'))} | {fmt(c.get('o2_total_ratio_to_optimum'))} | {fmt(c.get('T_max_C_max'), '{:.1f}')} | "
                     f"{fmt(c.get('yield_45h'))} | {wall_cols(r)} | {status_note(r)} |")
        L.append("")
    y = results.get("yield")
    if y:
        L += ["## yield (Fig. 7.8): biomass yield at 45 h (kg/kg IDM), aeration = base x (r/0.15)^2, L = 4/3 D, settled bed", "",
              f"Optimum (every grain at 34 degC): {fmt(y['optimum_yield_45h'])}", "",
              "| base (L/min at r 0.15) | r (m) | aeration (L/min) | N | M | yield 45 h | T max (degC) | wall total / integrate (s) | note |",
              "|---|---|---|---|---|---|---|---|---|"]
        for c in y["cases"]:
            r = R.records.get(c["key"], {})
            L.append(f"| {c['base_L_min']:g} | {c['radius_m']:g} | {c['aeration_L_min']:.4g} | {c['N']} | {c['M']} | "
                     f"{fmt(c['yield_45h'])} | {fmt(c['T_max_C_max'], '{:.1f}')} | {wall_cols(r)} | {status_note(r)} |")
        L.append("")
    L += ["## all runs", "", "| run | status | N | M | steps | total (s) | setup (s) | integrate (s) | error |",
          "|---|---|---|---|---|---|---|---|---|"]
    for k, r in R.records.items():
        L.append(f"| {k} | {r.get('status')} | {r.get('n_particles', '-')} | {r.get('M', '-')} | {r.get('steps', '-')} | "
                 f"{fmt(r.get('total_time_s'), '{:.1f}')} | {fmt(r.get('setup_time_s'), '{:.1f}')} | "
                 f"{fmt(r.get('integrate_wall_s'), '{:.1f}')} | {r.get('error') or ''} |")
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="outputs/ssf_studies")
    ap.add_argument("--only", default="", help="comma-separated subset of " + ", ".join(STUDIES))
    ap.add_argument("--resume", action="store_true", help="reuse runs whose summary.json says completed")
    ap.add_argument("--quick", action="store_true", help="durations / 10 (a try-out; figures not copied to docs)")
    ap.add_argument("--no-docs", action="store_true", help="do not copy the figures to docs/figures")
    a = ap.parse_args(argv)
    only = [s.strip() for s in a.only.split(",") if s.strip()] or list(STUDIES)
    bad = [s for s in only if s not in STUDIES]
    if bad:
        ap.error(f"unknown study {bad}; allowed: {', '.join(STUDIES)}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    R = Runner(out, a.resume, a.quick)
    figs, results = [], {}
    t0 = time.perf_counter()
    fns = dict(validation=study_validation, schedules=study_schedules, scaleup=study_scaleup, yield_=study_yield)
    for name in only:
        try:
            results[name] = fns["yield_" if name == "yield" else name](R, figs)
        except Exception as e:   # a bug in one study's analysis: keep the others
            traceback.print_exc()
            results[name] = dict(error=f"{type(e).__name__}: {e}")
    prev = {}
    if (out / "results.json").exists():   # keep the studies of an earlier --only run
        try:
            prev = json.loads((out / "results.json").read_text()).get("studies", {})
        except ValueError:
            prev = {}
    runs = {k: {kk: vv for kk, vv in r.items() if kk != "_m"} for k, r in R.records.items()}
    blob = dict(quick=a.quick, wall_s=time.perf_counter() - t0, thesis=THESIS,
                studies={**prev, **results}, runs=runs)
    (out / "results.json").write_text(json.dumps(blob, indent=1, default=str))
    text = report(R, results)
    (out / "results.md").write_text(text)
    if not a.quick and not a.no_docs:
        dst = ROOT / "docs" / "figures"
        dst.mkdir(parents=True, exist_ok=True)
        for f in figs:
            shutil.copy2(f, dst / f.name)
        print(f"figures copied to {dst}: {', '.join(f.name for f in figs)}")
    print("\n" + text)
    print(f"written {out / 'results.md'}, {out / 'results.json'}; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
