"""Validation of the 2D drum against thesis chapter 2 (Table 2.II). Not part of the test suite.

Runs the ch. 2 studies and prints the simulated mixing time (rotations to entropy S >= 0.9)
next to the thesis' values, with the top-area/volume ratio (Eq. A4) and the run time:
  fill 0.2 / 0.33 / 0.4 at D = 0.3 m      (thesis 1.5 / 3 / 6 rotations)
  D 0.15 / 0.3 / 1.0 m at fill 0.33       (thesis 1.5 / 3 / 10)
  rpm 0.5 / 2 / 5 at D = 0.3, fill 0.33   (thesis: independent of rpm)
  baffles none / small / large            (thesis: large 3 -> 1.5, small no gain)
The thesis found mixing per rotation independent of rpm (0.5-5 rpm); the rpm study checks
this, and the other studies then run at --rpm (default 5) to save time. Each run stops once
S >= 0.9 has held for 0.25 rotation, or at its rotation budget. Each study is a parameter sweep
(ssf_taichi.sweep, on a local dask cluster, or --scheduler): its cases run in parallel, each in
OUT/<study>/runs/<key>=<value>_seed0/, with OUT/<study>/sweep.csv and plots; a rerun skips the
finished cases and retries failed ones.

    python benchmarks/validate_drum2d.py                    # all studies (long: ~1 h+ on 2 cores)
    python benchmarks/validate_drum2d.py --studies fill baffles --max-rotations 8
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ssf_taichi.constants import THESIS_N_DRUM2D
from ssf_taichi.sweep import HeldAbove, run_sweep

#: study -> (the swept scene parameter, [(label, value, thesis mixing rotations), ...])
STUDIES = {
    "fill": ("fill", [("fill 0.2", 0.2, 1.5), ("fill 0.33", 0.33, 3.0), ("fill 0.4", 0.4, 6.0)]),
    "scale": ("diameter", [("D 0.15 m", 0.15, 1.5), ("D 0.3 m", 0.3, 3.0), ("D 1.0 m", 1.0, 10.0)]),
    "rpm": ("rpm", [("0.5 rpm", 0.5, 3.0), ("2 rpm", 2.0, 3.0), ("5 rpm", 5.0, 3.0)]),
    "baffles": ("baffles", [("no baffles", "none", 3.0), ("small baffles", "small", 3.0),
                            ("large baffles", "large", 1.5)]),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--studies", nargs="*", default=list(STUDIES), choices=list(STUDIES))
    ap.add_argument("--rpm", type=float, default=5.0)
    ap.add_argument("--max-rotations", type=float, default=None,
                    help="rotation budget per run (default 2 x thesis value + 1)")
    ap.add_argument("--rpm-rotations", type=float, default=1.0,
                    help="rotations for the rpm study (0.5 rpm is slow: 120 s per rotation)")
    ap.add_argument("--large-drum-rotations", type=float, default=1.0,
                    help=f"rotation budget for D = 1.0 m ({THESIS_N_DRUM2D[(1.0, 0.33)]} grains; "
                         "mixing needs ~10)")
    ap.add_argument("--out", default="outputs/validate_drum2d")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None, help="parallel runs (default: CPU cores)")
    ap.add_argument("--scheduler", default=None, help="a running dask scheduler to run the cases on")
    ap.add_argument("--resume", action="store_true",
                    help="kept for compatibility: a rerun always reuses the finished cases in --out")
    a = ap.parse_args(argv)
    out = Path(a.out)
    rows = []
    t_all = time.perf_counter()

    def budget(study, value, thesis):
        if study == "rpm":
            return a.rpm_rotations
        b = a.max_rotations or (2 * thesis + 1)
        return min(b, a.large_drum_rotations) if (study == "scale" and value == 1.0) else b

    for study in a.studies:
        key, cases = STUDIES[study]
        by_value = {str(v): (label, v, thesis) for label, v, thesis in cases}

        def options(params, study=study, key=key, by_value=by_value):
            label, v, thesis = by_value[str(params[key])]
            return dict(rotations=budget(study, v, thesis), metrics_every_s=(60.0 / params["rpm"]) / 100,
                        stop_when=HeldAbove("entropy", 0.9, rotations=0.25))   # samples every 0.01 rotation

        res = run_sweep("drum2d", {key: [str(v) for _l, v, _t in cases]},
                        fixed={} if key == "rpm" else {"rpm": str(a.rpm)}, seeds=1, out_dir=out / study,
                        workers=a.workers, scheduler=a.scheduler, progress=True, options=options,
                        log=lambda s: print(s, flush=True), first_seed=a.seed)
        for r in res["runs"]:
            label, v, thesis = by_value[str(r[key])]
            d = res["out"] / r["folder"]
            summ = json.loads((d / "summary.json").read_text()) if (d / "summary.json").exists() else {}
            if r["status"] != "completed" or not summ:
                print(f"  {study:<8} {label:<14} {r['status']}: {r.get('error')}", flush=True)
                continue
            import numpy as np
            m = np.genfromtxt(d / "metrics.csv", delimiter=",", names=True)
            s1 = float(np.interp(1.0, m["rotations"], m["entropy"])) if m["rotations"].max() >= 1.0 else None
            rpm = summ["parameters"]["rpm"]["value"]
            rs = summ["results"]
            row = dict(study=study, label=label, budget=budget(study, v, thesis), particles=summ["particles"],
                       rpm=rpm, mixing_rotations=rs.get("mixing_time_rotations"), thesis=thesis,
                       final_entropy=rs.get("final_entropy"), entropy_1rot=s1,
                       top_area_volume=rs.get("top_area_volume_ratio_per_m"),
                       viscous_share=rs.get("viscous_share_mean"), run_s=summ.get("total_time_s") or 0.0,
                       rotations_run=summ["simulated_time_s"] * rpm / 60)
            rows.append(row)
            print(f"  {study:<8} {label:<14} N={row['particles']:<6} mixing "
                  f"{row['mixing_rotations'] if row['mixing_rotations'] is not None else '>' + format(row['rotations_run'], '.2f')}"
                  f" rot (thesis {thesis}) in {row['run_s']:.0f} s", flush=True)
    print()
    print(f"{'study':<8} {'case':<14} {'N':>6} {'rpm':>4} {'A/V 1/m':>8} {'mixing (rot)':>13} "
          f"{'thesis':>7} {'S(1rot)':>7} {'S_end':>6} {'visc%':>6} {'run s':>7}")
    for r in rows:
        mt = f"{r['mixing_rotations']:.2f}" if r["mixing_rotations"] is not None else f">{r['rotations_run']:.2f}"
        av = f"{r['top_area_volume']:.1f}" if r["top_area_volume"] else "-"
        vs = f"{100 * r['viscous_share']:.0f}" if r["viscous_share"] else "-"
        s1 = f"{r['entropy_1rot']:.3f}" if r.get("entropy_1rot") is not None else "-"
        print(f"{r['study']:<8} {r['label']:<14} {r['particles']:>6} {r['rpm']:>4g} {av:>8} {mt:>13} "
              f"{r['thesis']:>7g} {s1:>7} {r['final_entropy'] or float('nan'):>6.3f} {vs:>6} {r['run_s']:>7.0f}")
    print(f"total run time {time.perf_counter() - t_all:.0f} s")
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
