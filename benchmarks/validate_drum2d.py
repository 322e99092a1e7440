"""Validation of the 2D drum against thesis chapter 2 (Table 2.II) at the thesis' own speed, 0.5 rpm.
Not part of the test suite.

Every row of Table 2.II and the baffle study, with --seeds seeds each (default 3; the thesis shows
duplicates): mixing time (rotations to entropy S >= 0.9, interpolated; mean and scatter over the
seeds), dynamic surface angle (least-squares line through the free surface, mean over each run
from 0.25 rotations on; ssf_taichi.analysis.surface), Froude number, run time.
  fill 0.2 / 0.33 / 0.4 at D = 0.3 m      (thesis 1.5 / 3 / 6 rotations)
  D 0.15 / 0.3 / 1.0 m at fill 0.33       (thesis 1.5 / 3 / 10)
  baffles none / small / large            (thesis 3 / 3 (no gain) / 1.5)
The D 0.3 m, fill 0.33, no-baffle run is one case (the reference), shared by the three studies.
Extra studies: rpm (1, 2, 5 rpm next to the 0.5 rpm reference: mixing and surface angle, the
angle-vs-rpm plot), friction (the reference with the Coulomb cap mu max(F_n, 0),
Material.friction_cap = 'compressive', docs/model.md section 1.3), large_rpm (D = 1.0 m at 0.5,
1 and 2 rpm for --probe-rotations, surface angle only: which rpm stays within 5 degrees of the
0.5 rpm angle) and large (D = 1.0 m to S = 0.9 at --large-rpm, the rpm chosen from large_rpm).

Each run stops once S >= 0.9 has held for 0.25 rotation, or at its rotation budget (2 x thesis
+ 1). All studies share one dask cluster (--workers processes, one Taichi thread each, or
--scheduler); every case's first seed runs before any second seed. Runs live in
OUT/<study>/runs/<key>=<value>_seed<k>/; a rerun skips finished runs and continues killed or
interrupted ones from their checkpoints, so a long validation can be spread over several
sessions. --report prints the tables from the runs finished so far without running anything.

    python benchmarks/validate_drum2d.py                                   # Table 2.II x 3 seeds, rpm, friction
    python benchmarks/validate_drum2d.py --studies large_rpm --seeds 1     # D = 1.0 m angle probes
    python benchmarks/validate_drum2d.py --studies large --large-rpm 2     # D = 1.0 m mixing
    python benchmarks/validate_drum2d.py --studies large --seeds 1 --workers 1 --threads 2 --max-hours 2.7
                                           # one D = 1.0 m seed alone on both cores, stopped in time
    python benchmarks/validate_drum2d.py --report                          # tables so far
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

#: study -> (swept scene parameter, [(label, value, thesis mixing rotations)], fixed parameters)
#: the two cases that disagreed with the thesis at 5 rpm store their positions every 0.01 rotation
#: (trajectory.h5) so that the reasons can be studied without rerunning them (entropy on other
#: cells, grains near the baffles): see benchmarks/drum2d_discrepancies.py
TRAJ = {"store_trajectory": "1.2"}
STUDIES = {
    "fill": ("fill", [("fill 0.33 (reference)", 0.33, 3.0), ("fill 0.2", 0.2, 1.5)], {}),
    "fill04": ("fill", [("fill 0.4", 0.4, 6.0)], TRAJ),
    "scale": ("diameter", [("D 0.15 m", 0.15, 1.5)], {}),
    "baffles": ("baffles", [("large baffles", "large", 1.5), ("small baffles", "small", 3.0)], TRAJ),
    "rpm": ("rpm", [("5 rpm", 5.0, 3.0), ("2 rpm", 2.0, 3.0), ("1 rpm", 1.0, 3.0)], {}),
    "friction": ("friction_cap", [("cap mu max(F_n, 0)", "compressive", 3.0)], {}),
    "large_rpm": ("rpm", [("D 1.0 m, 0.5 rpm", 0.5, None), ("D 1.0 m, 1 rpm", 1.0, None),
                          ("D 1.0 m, 2 rpm", 2.0, None)], {"diameter": "1.0"}),
    "large": ("diameter", [("D 1.0 m", 1.0, 10.0)], {}),
}
DEFAULT_STUDIES = ["fill", "fill04", "scale", "baffles", "rpm", "friction"]
#: the order in which a seed's cases run (cheap and central ones first)
ORDER = ["fill", "scale", "baffles", "fill04", "friction", "rpm", "large_rpm", "large"]
REFERENCE = ("fill", 0.33)
THESIS_ANGLE_NOTE = "thesis: simulated angle of repose below the experiment's (about 35 degrees)"


def _summ(d: Path) -> dict:
    try:
        return json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def run_row(d: Path) -> dict | None:
    """The numbers of one finished run folder (None if it has not completed)."""
    s = _summ(d)
    if s.get("status") != "completed":
        return None
    rs = s["results"]
    rpm = s["parameters"]["rpm"]["value"]
    return dict(mixing=rs.get("mixing_time_rotations"), angle=rs.get("surface_angle_deg"),
                angle_sd=rs.get("surface_angle_sd_deg"), froude=rs.get("froude"), n=s["particles"], rpm=rpm,
                av=rs.get("top_area_volume_ratio_per_m"), visc=rs.get("viscous_share_mean"),
                # total_time_s adds up over resumes only for runs finished since it did; the DEM
                # time always did, so it bounds the older resumed runs' time from below
                rotations=s["simulated_time_s"] * rpm / 60,
                run_s=max(s.get("total_time_s") or 0.0, s.get("wall_time_s") or 0.0),
                final_entropy=rs.get("final_entropy"), seed=s["seed"])


def collect(out: Path, study: str, key: str, value) -> list:
    runs = sorted((out / study / "runs").glob(f"{key}={value}_seed*"))
    from ssf_taichi.sweep import set_aside
    rows = [run_row(d) for d in runs if not set_aside(d.name)]
    return [r for r in rows if r is not None]


def aggregate(rows: list, budget: float | None) -> dict:
    """Mean and sd over seeds; a run that did not reach S = 0.9 counts as '> its rotations'."""
    if not rows:
        return {}
    mix = [r["mixing"] for r in rows if r["mixing"] is not None]
    unmixed = [r["rotations"] for r in rows if r["mixing"] is None]
    ang = [r["angle"] for r in rows if r["angle"] is not None]
    return dict(seeds=len(rows), n=rows[0]["n"], rpm=rows[0]["rpm"], froude=rows[0]["froude"], av=rows[0]["av"],
                mixing_mean=float(np.mean(mix)) if mix else None,
                mixing_sd=float(np.std(mix, ddof=1)) if len(mix) > 1 else None,
                mixing_runs=[r["mixing"] for r in rows], unmixed=len(unmixed),
                unmixed_after=float(min(unmixed)) if unmixed else None,
                angle_mean=float(np.mean(ang)) if ang else None,
                angle_sd=float(np.std(ang, ddof=1)) if len(ang) > 1 else None,
                visc=float(np.mean([r["visc"] for r in rows if r["visc"] is not None] or [np.nan])),
                run_s_mean=float(np.mean([r["run_s"] for r in rows])), budget=budget)


def fmt_mix(a: dict) -> str:
    if not a:
        return "-"
    parts = []
    if a["mixing_mean"] is not None:
        sd = f" +- {a['mixing_sd']:.2f}" if a["mixing_sd"] is not None else ""
        parts.append(f"{a['mixing_mean']:.2f}{sd}")
    if a["unmixed"]:
        parts.append(f"{a['unmixed']} run(s) > {a['unmixed_after']:.2f}")
    return "; ".join(parts)


def fmt_angle(a: dict) -> str:
    if not a or a["angle_mean"] is None:
        return "-"
    sd = f" +- {a['angle_sd']:.1f}" if a["angle_sd"] is not None else ""
    return f"{a['angle_mean']:.1f}{sd}"


def budget_of(study: str, thesis, a) -> float:
    if study == "large_rpm":
        return a.probe_rotations
    if study == "large":
        return a.large_rotations
    return max(a.max_rotations or (2 * thesis + 1), a.budget_at_least or 0.0)


def run_all(a, out: Path):
    from ssf_taichi.sweep import HeldAbove, run_sweeps
    jobs = []
    for study in [s for s in ORDER if s in a.studies]:
        key, cases, fixed = STUDIES[study]
        fixed = dict(fixed)
        if study != "rpm" and study != "large_rpm":
            fixed["rpm"] = str(a.large_rpm if study == "large" else a.rpm)
        by_value = {str(v): (label, v, thesis) for label, v, thesis in cases}
        rank = ORDER.index(study)

        def options(params, study=study, key=key, by_value=by_value):
            label, v, thesis = by_value[str(params[key])]
            o = dict(rotations=budget_of(study, thesis, a), metrics_every_s=(60.0 / params["rpm"]) / 100,
                     threads=a.threads)
            if study != "large_rpm":
                o["stop_when"] = HeldAbove("entropy", 0.9, rotations=0.25)   # samples every 0.01 rotation
            return o

        def priority(params, seed, key=key, rank=rank, values=[str(v) for _l, v, _t in cases]):
            return -1000 * seed - 10 * rank - values.index(str(params[key]))

        jobs.append(dict(scene="drum2d", grid={key: [str(v) for _l, v, _t in cases]}, fixed=fixed,
                         seeds=1 if study == "large_rpm" else a.seeds, out_dir=out / study,
                         progress=False, options=options, first_seed=a.seed, priority=priority, extend=a.extend,
                         log=lambda s, study=study: print(f"[{study}] {s}", flush=True)))
    for e in run_sweeps(jobs, workers=a.workers, scheduler=a.scheduler, max_hours=a.max_hours):
        print("error:", e)


def report(a, out: Path) -> dict:
    ref = STUDIES["fill"][1][0]
    table = []

    def row(label, study, key, value, thesis):
        rows = collect(out, study, key, value)
        agg = aggregate(rows, budget_of(study, thesis, a) if thesis else a.probe_rotations)
        table.append(dict(label=label, study=study, thesis=thesis, **agg))
        return agg

    print(f"Table 2.II at {a.rpm:g} rpm ({a.seeds} seeds requested; mean +- sd over the seeds that ran)")
    hdr = (f"{'case':<22} {'N':>6} {'seeds':>5} {'Fr':>8} {'A/V 1/m':>8} {'mixing (rot)':>26} {'thesis':>7} "
           f"{'angle (deg)':>12} {'visc%':>6} {'run s':>7}")
    print(hdr)

    def show(label, agg, thesis):
        if not agg:
            print(f"{label:<22} (no finished run yet)")
            return
        av = f"{agg['av']:.1f}" if agg.get("av") else "-"
        vs = f"{100 * agg['visc']:.0f}" if agg["visc"] == agg["visc"] else "-"
        th = f"{thesis:g}" if thesis else "-"
        print(f"{label:<22} {agg['n']:>6} {agg['seeds']:>5} {agg['froude']:>8.2e} {av:>8} {fmt_mix(agg):>26} "
              f"{th:>7} {fmt_angle(agg):>12} {vs:>6} {agg['run_s_mean']:>7.0f}")

    main_rows = [("fill 0.2", "fill", "fill", 0.2, 1.5), ("fill 0.33", "fill", "fill", 0.33, 3.0),
                 ("fill 0.4", "fill04", "fill", 0.4, 6.0), ("D 0.15 m", "scale", "diameter", 0.15, 1.5),
                 ("D 0.3 m (= fill 0.33)", "fill", "fill", 0.33, 3.0), ("D 1.0 m", "large", "diameter", 1.0, 10.0),
                 ("no baffles (= ref.)", "fill", "fill", 0.33, 3.0),
                 ("small baffles", "baffles", "baffles", "small", 3.0),
                 ("large baffles", "baffles", "baffles", "large", 1.5)]
    for label, study, key, value, thesis in main_rows:
        show(label, row(label, study, key, value, thesis), thesis)
    print("\nrpm study (D 0.3 m, fill 0.33)")
    print(hdr)
    ang_rpm = []
    for label, study, key, value in [("0.5 rpm (reference)", "fill", "fill", 0.33), ("1 rpm", "rpm", "rpm", 1.0),
                                     ("2 rpm", "rpm", "rpm", 2.0), ("5 rpm", "rpm", "rpm", 5.0)]:
        agg = row(label, study, key, value, 3.0)
        show(label, agg, 3.0)
        if agg:
            ang_rpm.append((agg["rpm"], agg["angle_mean"], agg["angle_sd"], agg["mixing_mean"], agg["mixing_sd"],
                            agg["seeds"]))
    print("\nfriction cap (reference case)")
    print(hdr)
    show("cap mu |F_n| (thesis)", row("cap mu |F_n| (thesis)", "fill", "fill", 0.33, 3.0), 3.0)
    show("cap mu max(F_n, 0)", row("cap mu max(F_n, 0)", "friction", "friction_cap", "compressive", 3.0), 3.0)
    print(f"\nD 1.0 m surface angle probes ({a.probe_rotations:g} rotations each)")
    probes = []
    for label, rpm in [("D 1.0 m, 0.5 rpm", 0.5), ("D 1.0 m, 1 rpm", 1.0), ("D 1.0 m, 2 rpm", 2.0)]:
        agg = row(label, "large_rpm", "rpm", rpm, None)
        show(label, agg, None)
        if agg and agg["angle_mean"] is not None:
            probes.append((rpm, agg["angle_mean"]))
    if probes and probes[0][0] == 0.5:
        ok = [r for r, ang in probes if abs(ang - probes[0][1]) <= 5.0]
        print(f"  rpm within 5 degrees of the 0.5 rpm angle ({probes[0][1]:.1f}): "
              f"{', '.join(f'{r:g}' for r in ok)}; the highest of these sets --large-rpm")
    print(f"({THESIS_ANGLE_NOTE})")
    if ang_rpm and a.plot:
        plot_rpm(ang_rpm, Path(a.plot))
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.json").write_text(json.dumps(table, indent=2, default=float))
    return dict(table=table)


def plot_rpm(rows, path: Path):
    """Surface angle and mixing time against rpm (mean +- sd over seeds)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    rows = sorted(rows)
    rpm = np.array([r[0] for r in rows])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8.5, 3.4), constrained_layout=True)
    a1.errorbar(rpm, [r[1] for r in rows], yerr=[r[2] or 0 for r in rows], marker="o", capsize=3)
    a1.axhline(35.0, color="0.5", ls="--", lw=1, label="experiment, about 35 deg")
    a1.set_xscale("log")
    a1.set_xlabel("rpm")
    a1.set_ylabel("dynamic surface angle (deg)")
    a1.legend(fontsize=8)
    a2.errorbar(rpm, [r[3] if r[3] is not None else np.nan for r in rows], yerr=[r[4] or 0 for r in rows],
                marker="s", capsize=3, color="C1")
    a2.axhline(3.0, color="0.5", ls="--", lw=1, label="thesis, 3 rotations")
    a2.set_xscale("log")
    a2.set_xlabel("rpm")
    a2.set_ylabel("mixing time (rotations to S = 0.9)")
    a2.legend(fontsize=8)
    for ax in (a1, a2):   # ticks at the rpm run, plain numbers (no 3 x 10^0 minor labels)
        ax.set_xticks(rpm)
        ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    n_seeds = ", ".join(map(str, sorted({r[5] for r in rows})))
    fig.suptitle(f"2D drum D 0.3 m, fill 0.33: surface angle and mixing vs rpm, mean +- sd (seeds per "
                 f"point: {n_seeds})", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"plot: {path}")


def main(argv=None):
    from ssf_taichi.cli import hours_arg
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--studies", nargs="*", default=DEFAULT_STUDIES, choices=list(STUDIES))
    ap.add_argument("--rpm", type=float, default=0.5, help="rotation speed of Table 2.II (thesis 0.5)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--max-rotations", type=float, default=None,
                    help="rotation budget per run (default 2 x thesis value + 1)")
    ap.add_argument("--budget-at-least", type=float, default=None, metavar="R",
                    help="raise the rotation budget of every Table 2.II, rpm and friction run to at least R "
                         "(not the D 1.0 m runs: --large-rotations); with --extend the runs that ended "
                         "unmixed go on from their checkpoints")
    ap.add_argument("--extend", action="store_true",
                    help="with a larger budget: continue the runs that ended unmixed at the old one "
                         "from their checkpoints (runs that mixed count as finished)")
    ap.add_argument("--probe-rotations", type=float, default=0.5, help="length of the D = 1.0 m angle probes")
    ap.add_argument("--large-rpm", type=float, default=2.0, help="rpm of the D = 1.0 m mixing runs")
    ap.add_argument("--large-rotations", type=float, default=21.0, help="rotation budget at D = 1.0 m")
    ap.add_argument("--out", default="outputs/validate_drum2d_thesis")
    ap.add_argument("--max-hours", type=hours_arg, default=None, metavar="H",
                    help="wall-time limit of the whole campaign: runs under way stop with a checkpoint "
                         "after H hours, runs not started are left; the same command goes on")
    ap.add_argument("--workers", type=int, default=None, help="parallel runs (default: CPU cores)")
    ap.add_argument("--threads", type=int, default=1,
                    help="CPU threads per run (default 1: the --workers runs share the cores); "
                         "--workers 1 --threads 2 runs one case at a time on both cores (the D = 1.0 m bed)")
    ap.add_argument("--scheduler", default=None, help="a running dask scheduler to run the cases on")
    ap.add_argument("--report", action="store_true", help="only print the tables of the finished runs")
    ap.add_argument("--plot", default=None, help="write the angle/mixing-vs-rpm plot here (png)")
    a = ap.parse_args(argv)
    if a.threads < 1:
        ap.error(f"--threads must be >= 1; got {a.threads}")
    out = Path(a.out)
    t0 = time.perf_counter()
    if not a.report:
        run_all(a, out)
    report(a, out)
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
