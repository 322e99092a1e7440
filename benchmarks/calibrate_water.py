"""Calibration of the absorption parameters V_abs0 and k_abs (thesis ch. 5) to what the text
states, then the fill 0.4 spray-then-mix case as a prediction. Not part of the test suite.

The thesis gives V_abs0 and k_abs only as the intercept and slope of a trend line in a plot
(Fig. 5.7). This script fits them to the two statements the text makes about the 2D drum
(D 0.3 m, fill 0.33, 1 rpm, 1.95 mL/s scaled to the 2D bed; docs/model.md section 6.6):
  (a) spray 80 s, then mix: "after four rotations (or 240 s) the local moisture concentrations
      were about equal to the average" while the profile at 180 s still shows the gradient
      (Fig. 5.9; the thesis sampled at 80, 180, 240 and 480 s): at those snapshots the gradient
      index G (ssf_taichi.analysis.moisture) exceeds the sampling scatter s at 180 s and is
      within it at 240 s and 480 s. (t_gone, the first time from which G <= s at every 10 s
      snapshot, is reported beside it: with ~50 grains per sampled slice it is noisy);
  (b) spray 160 s continuously: "the absorbed volume levelled off, whereas the free water volume
      continued to increase" (Fig. 5.10): the slope of the bed's absorbed volume over 120-160 s
      at most LEVEL x its slope over 0-40 s, and free water rising over 120-160 s at more than
      half the spray rate.
The bed motion does not depend on the water (droplets exert no force), so one DEM run per fill
level stores the positions every 1 s (480 s, spray_mix) and every (V_abs0, k_abs) of the grid is
a replay of the water model on them (`spray2d --set trajectory=...`, as the thesis did), run as
sweeps (resumable). The fit: the feasible cells of the grid; the calibrated value is the
feasible cell nearest (in log distance) to our earlier reading of Fig. 5.7 (2 uL, 0.002 uL/s),
its uncertainty the range of the feasible set. Then the prediction: fill 0.4 (1364 grains,
2.54 mL/s scaled) spray 80 s then mix, with the calibrated values and with the corners of the
feasible set; the thesis saw the gradient gone after about 8 rotations (480 s), still there at
300 s (Fig. 5.12): "as thesis" = G > s at 300 s and G <= s at 480 s.

    python benchmarks/calibrate_water.py                    # DEM (~20 min each fill), grid, prediction
    python benchmarks/calibrate_water.py --report           # tables and figures from finished runs
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np

V_GRID = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0)   # uL
K_GRID = (0.00025, 0.0005, 0.001, 0.002, 0.004, 0.008)   # uL/s
PRIOR = (2.0, 0.002)                                # our reading of Fig. 5.7 (docs/model.md 6.1)
LEVEL = 0.25                                        # (b): late / early slope of the absorbed volume
MIX_TIMES = tuple(range(80, 481, 10))               # profile snapshots of the spray-then-mix runs, s
SPRAY_RATE_MLS = {0.33: 1.95 * 1137 / 86051, 0.4: 2.54 * 1364 / 102985}


def sfx(seed: int) -> str:
    """Folder suffix of a seed's runs (none for seed 0)."""
    return f"_seed{seed}" if seed else ""


def dem(out: Path, fill: float, log=print, seed: int = 0) -> Path:
    """The stored trajectory of one spray_mix DEM run (run, or continued, if missing)."""
    from ssf_taichi.run import run_scene
    d = out / f"dem_fill{fill:g}{sfx(seed)}"
    traj = d / "trajectory.h5"
    s = {}
    if (d / "summary.json").exists():
        s = json.loads((d / "summary.json").read_text())
    if s.get("status") == "completed" and traj.exists():
        return traj
    while s.get("status") == "running" and time.time() - (d / "metrics.csv").stat().st_mtime < 120:
        log(f"DEM fill {fill:g} is running in another process (metrics written < 2 min ago): waiting")
        time.sleep(60)        # (a killed run stops writing; then it is continued below)
        s = json.loads((d / "summary.json").read_text())
    if s.get("status") == "completed" and traj.exists():
        return traj
    t0 = time.perf_counter()
    if s.get("status") in ("running", "interrupted") and (d / "checkpoint.npz").exists():
        run_scene("spray2d", {}, out_dir=d, resume=True, progress=False, log=log)
    else:
        run_scene("spray2d", {"protocol": "spray_mix", "fill": str(fill), "store_trajectory": "1"},
                  duration_s=480.0, out_dir=d, frames=10, movie="none", progress=False, log=log,
                  overwrite=True, seed=seed)
    log(f"DEM fill {fill:g}: {time.perf_counter() - t0:.0f} s")
    return traj


def grid_sweep(out: Path, name: str, fill: float, traj: Path, protocol: str, duration: float, cases,
               workers):
    from ssf_taichi.sweep import run_sweep
    fixed = {"trajectory": str(traj.resolve()), "protocol": protocol, "fill": str(fill)}
    if protocol == "spray_mix":
        fixed["profile_times"] = ",".join(str(t) for t in MIX_TIMES)
    vs = sorted({v for v, _k in cases})
    ks = sorted({k for _v, k in cases})
    return run_sweep("spray2d", {"V_abs0": [str(v) for v in vs], "k_abs": [str(k) for k in ks]}, fixed=fixed,
                     duration_s=duration, out_dir=out / name, workers=workers, progress=False,
                     log=lambda s: print(f"[{name}] {s}", flush=True))


def _runs(out: Path, name: str) -> dict:
    """(V_abs0, k_abs) -> (summary, metrics) of the finished runs of one sweep."""
    res = {}
    for d in sorted((out / name / "runs").glob("V_abs0=*_k_abs=*_seed0")):
        try:
            s = json.loads((d / "summary.json").read_text())
        except (OSError, ValueError):
            continue
        if s.get("status") != "completed":
            continue
        p = s["parameters"]
        m = np.genfromtxt(d / "metrics.csv", delimiter=",", names=True)
        res[(p["V_abs0"]["value"], p["k_abs"]["value"])] = (s, m)
    return res


def mix_numbers(s: dict) -> dict:
    from ssf_taichi.analysis import gradient_gone_time, gradient_index, sampling_scatter
    prof = {float(t): p for t, p in s["results"]["water"]["profiles"].items()}
    g = {t: gradient_index(p) for t, p in prof.items()}
    sc = {t: sampling_scatter(p) for t, p in prof.items()}
    return dict(t_gone=gradient_gone_time(prof, after=80.0), G80=g.get(80.0), G150=g.get(150.0), G180=g.get(180.0),
                G240=g.get(240.0), G300=g.get(300.0), G480=g.get(480.0), s240=sc.get(240.0), s180=sc.get(180.0),
                s480=sc.get(480.0), s300=sc.get(300.0),
                profiles=prof)


def spray_numbers(m, fill: float) -> dict:
    from ssf_taichi.analysis import slope_ratio
    t, a, f = m["time_s"], m["water_absorbed_mL"], m["water_free_mL"]
    late = (t >= 120) & (t <= 160)
    free_slope = float(np.polyfit(t[late], f[late], 1)[0])
    return dict(level=slope_ratio(t, a, (0.0, 40.0), (120.0, 160.0)),
                free_rate=free_slope / SPRAY_RATE_MLS[fill], absorbed_160=float(a[-1]), free_160=float(f[-1]))


def feasible(mx: dict, sp: dict) -> bool:
    """Statements (a) at the thesis' sampling times and (b)."""
    a = mx["G180"] > mx["s180"] and mx["G240"] <= mx["s240"] and mx["G480"] <= mx["s480"]
    return bool(a and sp["level"] <= LEVEL and sp["free_rate"] > 0.5)


def grid_rows(out: Path, seed: int = 0) -> tuple:
    mix = _runs(out, f"mix_fill0.33{sfx(seed)}")
    cont = _runs(out, f"continuous_fill0.33{sfx(seed)}")
    rows = []
    for key in sorted(set(mix) & set(cont)):
        mx, sp = mix_numbers(mix[key][0]), spray_numbers(cont[key][1], 0.33)
        rows.append(dict(V_abs0_uL=key[0], k_abs_uL_s=key[1], feasible=feasible(mx, sp), seed=seed,
                         **{k: v for k, v in mx.items() if k != "profiles"}, **sp))
    return rows, mix


def report(out: Path, fig_dir: Path | None, seeds=(0,)) -> dict:
    rows, mix = grid_rows(out, 0)
    print(f"\nfill 0.33 grid (DEM seed 0): G(t) gradient index and s(t) sampling scatter at the thesis' times; "
          f"t_gone (s) = G <= s at every 10 s snapshot from then on; "
          f"level = absorbed slope 120-160 s / 0-40 s (continuous); free = free-water slope 120-160 s / spray rate")
    print(f"{'V_abs0 uL':>9} {'k_abs uL/s':>10} {'t_gone':>7} {'G180':>6} {'s180':>6} {'G240':>6} {'s240':>6} "
          f"{'G480':>6} {'s480':>6} {'level':>6} {'free':>6} {'fit':>4}")
    for r in rows:
        tg = f"{r['t_gone']:.0f}" if r["t_gone"] is not None else ">480"
        print(f"{r['V_abs0_uL']:>9g} {r['k_abs_uL_s']:>10g} {tg:>7} {r['G180']:>6.3f} {r['s180']:>6.3f} "
              f"{r['G240']:>6.3f} {r['s240']:>6.3f} {r['G480']:>6.3f} {r['s480']:>6.3f} {r['level']:>6.3f} "
              f"{r['free_rate']:>6.2f} {'yes' if r['feasible'] else '':>4}")
    per_seed = {0: {(r["V_abs0_uL"], r["k_abs_uL_s"]) for r in rows if r["feasible"]}}
    for sd in seeds:
        if sd == 0:
            continue
        rs, _m = grid_rows(out, sd)
        if rs:
            per_seed[sd] = {(r["V_abs0_uL"], r["k_abs_uL_s"]) for r in rs if r["feasible"]}
            print(f"DEM seed {sd}: {len(per_seed[sd])} of {len(rs)} cells meet both statements: "
                  f"{sorted(per_seed[sd])}")
    robust = set.intersection(*per_seed.values()) if per_seed else set()
    fit = [r for r in rows if (r["V_abs0_uL"], r["k_abs_uL_s"]) in robust]
    result = dict(grid=rows, level_limit=LEVEL, prior=PRIOR, seeds=sorted(per_seed),
                  feasible_per_seed={str(k): sorted(v) for k, v in per_seed.items()})
    if fit:
        best = min(fit, key=lambda r: math.hypot(math.log(r["V_abs0_uL"] / PRIOR[0]),
                                                 math.log(r["k_abs_uL_s"] / PRIOR[1])))
        result.update(calibrated=dict(V_abs0_uL=best["V_abs0_uL"], k_abs_uL_s=best["k_abs_uL_s"]),
                      feasible_V_abs0_uL=[min(r["V_abs0_uL"] for r in fit), max(r["V_abs0_uL"] for r in fit)],
                      feasible_k_abs_uL_s=[min(r["k_abs_uL_s"] for r in fit), max(r["k_abs_uL_s"] for r in fit)],
                      feasible_cells=len(fit))
        print(f"\ncalibrated (of the cells that meet both statements for every DEM seed {sorted(per_seed)}, the one "
              f"nearest the Fig. 5.7 reading {PRIOR}): V_abs0 = {best['V_abs0_uL']:g} uL, "
              f"k_abs = {best['k_abs_uL_s']:g} uL/s; that set ({len(fit)} of {len(rows)} cells): "
              f"V_abs0 {result['feasible_V_abs0_uL']} uL, k_abs {result['feasible_k_abs_uL_s']} uL/s")
    else:
        print("\nno grid cell meets both statements for every seed")
    pred = _runs(out, "predict_fill0.4")
    if pred:
        print("\nprediction, fill 0.4 (spray 80 s, mix to 480 s; thesis: gradient gone after ~480 s, there at 300 s)")
        print(f"{'V_abs0 uL':>9} {'k_abs uL/s':>10} {'t_gone':>7} {'G150':>6} {'G300':>6} {'s300':>6} {'G480':>6} "
              f"{'s480':>6} {'as thesis':>9}")
        result["prediction"] = []
        for key, (s, _m) in sorted(pred.items()):
            mx = mix_numbers(s)
            G150 = mx["G150"] if mx["G150"] is not None else float("nan")
            tg = f"{mx['t_gone']:.0f}" if mx["t_gone"] is not None else ">480"
            like = bool(mx["G300"] > mx["s300"] and mx["G480"] <= mx["s480"])
            print(f"{key[0]:>9g} {key[1]:>10g} {tg:>7} {G150:>6.3f} {mx['G300']:>6.3f} {mx['s300']:>6.3f} "
                  f"{mx['G480']:>6.3f} {mx['s480']:>6.3f} {'yes' if like else 'no':>9}")
            result["prediction"].append(dict(V_abs0_uL=key[0], k_abs_uL_s=key[1], t_gone=mx["t_gone"],
                                             G150=G150, G300=mx["G300"], s300=mx["s300"], G480=mx["G480"],
                                             s480=mx["s480"], as_thesis=like))
    if fig_dir is not None and rows:
        figures(out, rows, result, mix, pred, fig_dir)
    (out / "calibration.json").write_text(json.dumps(result, indent=2, default=float))
    return result


def figures(out, rows, result, mix, pred, fig_dir: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig_dir.mkdir(parents=True, exist_ok=True)
    vs = sorted({r["V_abs0_uL"] for r in rows})
    ks = sorted({r["k_abs_uL_s"] for r in rows})
    T = np.full((len(vs), len(ks)), np.nan)
    L = np.full_like(T, np.nan)
    early = []
    for r in rows:
        i, j = vs.index(r["V_abs0_uL"]), ks.index(r["k_abs_uL_s"])
        T[i, j] = max(r["G240"] / r["s240"], r["G480"] / r["s480"])
        L[i, j] = r["level"]
        if not r["G180"] > r["s180"]:
            early.append((j, i))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    im = a1.imshow(T, origin="lower", aspect="auto", cmap="viridis_r", vmin=0, vmax=3)
    fig.colorbar(im, ax=a1, label="max(G/s at 240 s, at 480 s) (fit <= 1)")
    for j, i in early:
        a1.plot(j, i, "rx", ms=9)
    im2 = a2.imshow(L, origin="lower", aspect="auto", cmap="magma")
    fig.colorbar(im2, ax=a2, label="absorbed slope 120-160 s / 0-40 s")
    for ax, title in ((a1, "(a) spray 80 s + mix: G/s at 240 and 480 s (x: gone by 180 s)"),
                      (a2, f"(b) continuous: levelling (fit <= {LEVEL})")):
        ax.set_xticks(range(len(ks)), [f"{k:g}" for k in ks])
        ax.set_yticks(range(len(vs)), [f"{v:g}" for v in vs])
        ax.set_xlabel("k_abs (uL/s)")
        ax.set_ylabel("V_abs0 (uL)")
        ax.set_title(title, fontsize=9)
        for r in rows:
            if r["feasible"]:
                ax.plot(ks.index(r["k_abs_uL_s"]), vs.index(r["V_abs0_uL"]), "w*", ms=12, mec="k")
        if PRIOR[0] in vs and PRIOR[1] in ks:
            ax.plot(ks.index(PRIOR[1]), vs.index(PRIOR[0]), "rs", ms=9, mfc="none", mew=2)
    fig.suptitle("calibration of V_abs0 and k_abs (stars: both statements met; red square: Fig. 5.7 reading)",
                 fontsize=10)
    fig.savefig(fig_dir / "water_calibration.png", dpi=120)
    plt.close(fig)
    cal = result.get("calibrated")
    for name, runs, times, title in (("mix_fill0.33", mix, (80, 180, 240, 480), "fill 0.33 (Fig. 5.9), calibrated"),
                                     ("predict_fill0.4", pred, (80, 150, 300, 480), "fill 0.4 (Fig. 5.12), prediction")):
        if not cal:
            continue
        key = (cal["V_abs0_uL"], cal["k_abs_uL_s"])
        if key not in runs:
            continue
        prof = mix_numbers(runs[key][0])["profiles"]
        fig, ax = plt.subplots(figsize=(4.6, 3.6), constrained_layout=True)
        for t in times:
            p = prof.get(float(t))
            if p is None:
                continue
            d = 100 * np.asarray(p["depth_m"])
            m = np.asarray(p["total_uL"]) / p["bed_mean_uL"]
            err = 2 * np.asarray(p["sd_uL"]) / np.sqrt(np.maximum(p["count"], 1)) / p["bed_mean_uL"]
            ax.errorbar(d, m, yerr=err, marker="o", capsize=3, label=f"{t} s")
        ax.axhline(1.0, color="0.5", ls="--", lw=1)
        ax.set_xlabel("depth below the bed surface (cm)")
        ax.set_ylabel("sprayed water / bed mean (-)")
        ax.set_title(f"{title}: V_abs0 {key[0]:g} uL, k_abs {key[1]:g} uL/s", fontsize=8)
        ax.legend(fontsize=8)
        fig.savefig(fig_dir / f"water_profiles_{name}.png", dpi=120)
        plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="outputs/calibrate_water")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--report", action="store_true", help="only the tables and figures of the finished runs")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1],
                    help="DEM seeds of the fill 0.33 bed (the fit uses the cells that meet both statements for all)")
    ap.add_argument("--figures", default="docs/figures", help="folder for the figures ('' = none)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    t0 = time.perf_counter()
    if not a.report:
        cases = list(itertools.product(V_GRID, K_GRID))
        for seed in a.seeds:
            traj = dem(out, 0.33, seed=seed)
            grid_sweep(out, f"mix_fill0.33{sfx(seed)}", 0.33, traj, "spray_mix", 480.0, cases, a.workers)
            grid_sweep(out, f"continuous_fill0.33{sfx(seed)}", 0.33, traj, "continuous", 160.0, cases, a.workers)
    res = report(out, Path(a.figures) if a.figures else None, a.seeds)
    if not a.report and res.get("calibrated"):
        cal = res["calibrated"]
        lo_v, hi_v = res["feasible_V_abs0_uL"]
        lo_k, hi_k = res["feasible_k_abs_uL_s"]
        corners = {(cal["V_abs0_uL"], cal["k_abs_uL_s"]), (lo_v, lo_k), (hi_v, hi_k), (lo_v, hi_k), (hi_v, lo_k)}
        traj4 = dem(out, 0.4)
        grid_sweep(out, "predict_fill0.4", 0.4, traj4, "spray_mix", 480.0, sorted(corners), a.workers)
        report(out, Path(a.figures) if a.figures else None, a.seeds)
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
