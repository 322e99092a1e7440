"""Strength study of thesis ch. 6 (Fig. 6.9): aggregates left after five rotations at 1 rpm.

Runs the bonds2d scene (D 0.3 m, fill 0.33, N 1137, premixed bed, bonds within 1 mm) for a list
of mean bond strengths, the thesis' three strengths (9.4, 18.9, 37.8 mN) for several seeds
(seed = fill of the drum and strength draws), and reports:
  - per run: bonds created, fraction of grains aggregated (small 2-20 + large > 20), in large
    aggregates, largest aggregate, bonds broken, wall time;
  - the strength at which half of the grains stay aggregated (linear interpolation of the
    seed-mean curve), and the width of the rise (strength from 10 % to 90 % aggregated);
  - plots: fraction aggregated vs mean strength (Fig. 6.9b, every seed and the mean) and the
    aggregate fractions vs rotations at the thesis strengths (Fig. 6.9a).
Each case is a run of a sweep (ssf_taichi.sweep on Dask, --jobs worker processes): a rerun
reuses the finished runs and retries the others.

    python benchmarks/bond_strength_study.py                          # ~12 min per run on 1 core
    python benchmarks/bond_strength_study.py --strengths 9.4 18.9 --seeds 0 --rotations 1
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ssf_taichi.constants import THESIS_N_BONDS_2D as THESIS_BONDS

THESIS_STRENGTHS = (9.4, 18.9, 37.8)


def crossing(x, y, level):
    """First x where the piecewise-linear y(x) reaches `level` (None if it never does)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    for k in range(len(x) - 1):
        if (y[k] - level) * (y[k + 1] - level) <= 0 and y[k] != y[k + 1]:
            return float(x[k] + (level - y[k]) * (x[k + 1] - x[k]) / (y[k + 1] - y[k]))
        if y[k] == level:
            return float(x[k])
    return None


def run_cases(strengths, seeds, a, out: Path) -> list:
    """One sweep (ssf_taichi.sweep on Dask: --jobs worker processes) over `strengths` x `seeds`;
    returns [((strength, seed), summary dict)] (finished runs are reused on a rerun)."""
    from ssf_taichi.sweep import run_sweep
    if list(seeds) != list(range(seeds[0], seeds[0] + len(seeds))):
        raise SystemExit(f"--seeds must be consecutive (a sweep runs first_seed .. first_seed + n - 1); got {seeds}")
    fixed = dict(kv.split("=", 1) for kv in a.set)
    res = run_sweep("bonds2d", {"strength": [f"{x:g}" for x in strengths]}, fixed=fixed, seeds=len(seeds),
                    first_seed=seeds[0], rotations=a.rotations, out_dir=out, workers=max(1, a.jobs),
                    frames=a.frames, progress=False, log=lambda *m: None)
    results = []
    for row in res["runs"]:
        summ_p = Path(res["out"]) / row["folder"] / "summary.json"
        summ = json.loads(summ_p.read_text()) if summ_p.exists() else {"status": row.get("status")}
        summ["process_time_s"] = row.get("run_time_s")
        results.append(((float(row["strength"]), int(row["seed"])), summ))
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--strengths", type=float, nargs="*",
                    default=[5.0, 9.4, 14.0, 18.9, 25.0, 30.0, 37.8, 50.0, 65.0], help="mean strengths, mN")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2],
                    help="seeds run at the thesis strengths (the other strengths use the first)")
    ap.add_argument("--rotations", type=float, default=5.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--frames", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], help="extra scene KEY=VALUE (e.g. baffles=large)")
    ap.add_argument("--out", default="outputs/bond_strength_study")
    ap.add_argument("--resume", action="store_true", help="(kept for old commands: a rerun always reuses finished runs)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    thesis = [x for x in sorted(set(a.strengths) | set(THESIS_STRENGTHS))
              if any(abs(x - t) < 1e-9 for t in THESIS_STRENGTHS)]
    others = [x for x in sorted(set(a.strengths)) if x not in thesis]
    t_all = time.perf_counter()
    # the thesis strengths for every seed, the others for the first seed: two sweeps
    results = run_cases(thesis, a.seeds, a, out / "thesis_strengths")
    if others:
        results += run_cases(others, a.seeds[:1], a, out / "other_strengths")
    rows = []
    for (s, seed), summ in results:
        b = summ.get("results", {}).get("bonds", {})
        fin = b.get("final", {})
        rows.append(dict(strength_mN=s, seed=seed, status=summ.get("status"), bonds_created=b.get("bonds_created"),
                         bonds_broken=b.get("bonds_broken"), frac_aggregated=fin.get("frac_aggregated"),
                         frac_large=fin.get("frac_large"), frac_small=fin.get("frac_small"),
                         largest=fin.get("largest"), dem_wall_s=summ.get("wall_time_s"),
                         process_s=summ.get("process_time_s"), steps=summ.get("steps"), dt_s=summ.get("dt_s")))
    ok = [r for r in rows if r["status"] == "completed"]
    strengths = sorted({r["strength_mN"] for r in ok})
    mean = [float(np.mean([r["frac_aggregated"] for r in ok if r["strength_mN"] == s])) for s in strengths]
    sd = [float(np.std([r["frac_aggregated"] for r in ok if r["strength_mN"] == s], ddof=1))
          if sum(r["strength_mN"] == s for r in ok) > 1 else None for s in strengths]
    report = dict(rows=rows, strengths_mN=strengths, frac_aggregated_mean=mean, frac_aggregated_sd=sd,
                  half_aggregated_strength_mN=crossing(strengths, mean, 0.5),
                  strength_10pct_mN=crossing(strengths, mean, 0.1), strength_90pct_mN=crossing(strengths, mean, 0.9),
                  thesis_bonds=THESIS_BONDS, rotations=a.rotations, extra_set=a.set,
                  total_wall_s=time.perf_counter() - t_all, jobs=a.jobs)
    lo, hi = report["strength_10pct_mN"], report["strength_90pct_mN"]
    report["rise_width_mN"] = (hi - lo) if lo is not None and hi is not None else None
    (out / "study.json").write_text(json.dumps(report, indent=1))
    _plots(out, ok, strengths, mean, a)
    print(f"{'mN':>6} {'seed':>4} {'bonds':>6} {'broken':>6} {'aggr.':>6} {'large':>6} {'largest':>7} {'DEM s':>7}")
    for r in rows:
        if r["status"] != "completed":
            print(f"{r['strength_mN']:6g} {r['seed']:4d} {r['status']}")
            continue
        print(f"{r['strength_mN']:6g} {r['seed']:4d} {r['bonds_created']:6d} {r['bonds_broken']:6d} "
              f"{r['frac_aggregated']:6.3f} {r['frac_large']:6.3f} {r['largest']:7d} {r['dem_wall_s']:7.0f}")
    for s, m, e in zip(strengths, mean, sd):
        print(f"mean strength {s:6g} mN: aggregated {m:.3f}" + (f" +- {e:.3f} (sd over seeds)" if e is not None else ""))
    print("half aggregated at", report["half_aggregated_strength_mN"], "mN; 10-90 % rise from", lo, "to", hi,
          "mN; width", report["rise_width_mN"], "mN")
    print(f"total wall time {report['total_wall_s']:.0f} s with {a.jobs} jobs -> {out / 'study.json'}")
    return report


def _plots(out, ok, strengths, mean, a):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    seeds = sorted({r["seed"] for r in ok})
    for k in seeds:
        pts = sorted((r["strength_mN"], r["frac_aggregated"]) for r in ok if r["seed"] == k)
        ax.plot(*zip(*pts), "o", ms=4, alpha=0.6, label=f"seed {k}")
    ax.plot(strengths, mean, "k-", label="mean over seeds")
    ax.set_xlabel("mean bond strength (mN)")
    ax.set_ylabel(f"fraction of grains aggregated after {a.rotations:g} rotations (-)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("bonds2d: aggregated fraction vs strength (cf. thesis Fig. 6.9b)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "aggregated_vs_strength.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for s, c in zip(THESIS_STRENGTHS, ("tab:blue", "tab:orange", "tab:red")):
        f = out / f"s{s:g}_seed{seeds[0] if seeds else 0}" / "metrics.csv"
        if not f.exists():
            continue
        data = np.genfromtxt(f, delimiter=",", names=True)
        ax.plot(data["rotations"], data["bonds_frac_large"], "-", color=c, label=f"{s:g} mN large (> 20)")
        ax.plot(data["rotations"], data["bonds_frac_small"], "--", color=c, label=f"{s:g} mN small (2-20)")
    ax.set_xlabel("rotations (-)")
    ax.set_ylabel("fraction of grains (-)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("aggregate break-up at the thesis strengths (cf. Fig. 6.9a)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "aggregates_vs_rotations.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
