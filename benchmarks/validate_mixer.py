"""Validation of the helical-blade mixer against thesis chapter 4 (Table 4.II). Not a test.

Runs the helix_mixer cases (default 1-6) for --rotations blade rotations each (the thesis ran
12), one `python -m ssf_taichi scene helix_mixer --set case=K` process per case (--jobs at a
time; --resume reuses finished runs and continues killed or interrupted ones from their
checkpoints, so the 12-rotation runs can span several sessions; with --extend a run shorter than
--rotations, finished or not, goes on to it from its checkpoint), and prints per case: entropy after each rotation (Eq. 4.7,
cubic cells of 2 d_p), mean speed of the bed and of the top region (mm/s), the tracers' dominant
z period against the blade period, and the run time; then the thesis statements that the runs
can check:
  - a tracer's z oscillates at the blade period (12 s at 5 rpm),
  - the top-region mean speed is only about 2.2x higher at 5 rpm than at 1 rpm (interior 4.2x;
    also over the same blade rotations, from the stored trajectories of cases 1 and 2, finished
    or not: --compare),
  - the larger blade mixes faster per rotation (entropy, cases 3 vs 1, 4 vs 2),
  - wheat and peas mix alike (cases 5 vs 1, 6 vs 3),
  - without wall friction the bed turns with the blade (--friction-study: case 1 with
    wall_friction=false; the bed's mean angular speed about the axis against the blade's).
Each case's entropy curve is also read for how far it has levelled off (the slope over its last
3 rotations and a fit S_inf - A exp(-n / tau); --plot prints it for every series kept).
The 60-rotation run (entropy levels off at ~0.87 after 30-40 rotations) is
`--cases 1 --rotations 60` (or, after case 1's 12, `--cases 1 --rotations 60 --resume --extend`).

    python benchmarks/validate_mixer.py --cases 1 --rotations 2          # ~40 min on 2 cores
    python benchmarks/validate_mixer.py --rotations 12 --jobs 2          # the thesis' length, 2 cases
                                                                         # at a time, 1 thread each
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np


def case_threads(a) -> int:
    """CPU threads per case: --threads, else the cores shared out among the --jobs runs side by
    side (a partitioned run whose partner thread is descheduled spins: docs/model.md 1.7)."""
    if getattr(a, "threads", None):
        return a.threads
    return max(1, (os.cpu_count() or 1) // max(1, a.jobs))


def case_command(case, a, d: Path, extra=()):
    """What to do with one case in folder d: ("run", the `python -m ssf_taichi scene helix_mixer`
    command), ("reuse", why) for a finished run kept as it is, or ("skip", why). Resumes a killed
    (status still 'running') or interrupted run, and with --extend a finished shorter one, from
    its checkpoint."""
    summ = d / "summary.json"
    s = json.loads(summ.read_text()) if summ.exists() else {}
    prev, planned = s.get("status"), s.get("rotations")
    shorter = planned is not None and planned < a.rotations * (1 - 1e-9)
    has_ck = (d / "checkpoint.npz").exists()
    longer_ok = a.extend and shorter and has_ck
    if a.resume and prev == "completed" and not longer_ok:
        return "reuse", (f"case {case}: reused as it is"
                + (f", {planned:g} of the {a.rotations:g} rotations asked "
                   + ("(--extend goes on from its checkpoint)" if has_ck
                      else "(no checkpoint: run it again without --resume)") if shorter else ""))
    if a.resume and (longer_ok or prev in ("running", "interrupted")) and has_ck:
        cmd = [sys.executable, "-m", "ssf_taichi", "scene", "helix_mixer", "--resume", str(d), "--no-progress"]
        if longer_ok:
            cmd += ["--extend", "--rotations", str(a.rotations)]
    else:
        cmd = [sys.executable, "-m", "ssf_taichi", "scene", "helix_mixer", "--set", f"case={case}",
               "--rotations", str(a.rotations), "--out", str(d), "--overwrite", "--no-progress",
               "--frames", str(a.frames)]
        for kv in list(a.set) + list(extra):
            cmd += ["--set", kv]
    cmd += ["--threads", str(case_threads(a))]
    if a.deadline is not None:   # --max-hours: what is left of it, or not started at all
        left = a.deadline - time.time()
        if left <= 0:
            return "skip", f"case {case}: not started (the --max-hours limit has passed; the same command starts it)"
        cmd += ["--max-hours", repr(left / 3600.0)]
    return "run", cmd


def run_case(case, a, out: Path, extra=()):
    tag = f"case{case}" + ("".join("_" + e.replace("=", "-") for e in extra))
    d = out / tag
    summ = d / "summary.json"
    what, cmd = case_command(case, a, d, extra)
    if what != "run":
        print(cmd, flush=True)
        return tag, (json.loads(summ.read_text()) if what == "reuse" else {"status": "not started"})
    with open(out / f"{tag}.log", "a") as log:
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ, TI_SKIP_VERSION_CHECK="ON"))
    return tag, (json.loads(summ.read_text()) if summ.exists() else {"status": f"failed rc={rc}"})


def trajectory_file(d: Path):
    """The trajectory a run folder stores (trajectory.h5, or the .npz of older runs), or None."""
    return next((d / n for n in ("trajectory.h5", "trajectory.npz") if (d / n).exists()), None)


def bed_turning(d: Path):
    """Mean angular speed (rad/s) of the grains about the axis over the stored trajectory."""
    from ssf_taichi.trajectory import Trajectory
    f = trajectory_file(d)
    if f is None:
        return None
    tr = Trajectory.load(f)          # read block by block (an .h5 file is never loaded whole)
    total, count = 0.0, 0
    for _a, _b, _t, x, v in tr.blocks():
        rho2 = x[..., 0] ** 2 + x[..., 1] ** 2
        om = (x[..., 0] * v[..., 1] - x[..., 1] * v[..., 0]) / np.maximum(rho2, 1e-12)
        total, count = total + float(om.sum()), count + om.size
    tr.close()
    return total / count if count else None


#: the rpm comparison skips the blade's first quarter rotation (the bed starts at rest)
RPM_WINDOW_FROM = 0.25


def window_speeds(d: Path, r0: float, r1: float, top_m: float | None = None):
    """PEPT mean speeds (mm/s: bed, top region, interior) of run folder d between blade
    rotations r0 and r1, from its stored trajectory (top region: the run's thickness, or
    `top_m`); None without one."""
    from ssf_taichi.analysis import pept
    from ssf_taichi.trajectory import Trajectory
    f = trajectory_file(d)
    if f is None:
        return None
    tr = Trajectory.load(f)
    try:
        meta = tr.meta or {}
        omega = meta["omega_rad_s"]
        period = 2 * np.pi / abs(omega)
        top = meta.get("top_thickness_m", 0.02) if top_m is None else top_m
        an = pept.analyse_blocks(tr, omega, meta.get("tracers", [0]), top, t_range=(r0 * period, r1 * period))
        return an["summary"]
    finally:
        tr.close()


def stored_rotations(d: Path):
    """Blade rotations spanned by the trajectory stored in run folder d (None without one)."""
    from ssf_taichi.trajectory import Trajectory
    f = trajectory_file(d)
    if f is None:
        return None
    tr = Trajectory.load(f)
    try:
        return float(tr.times_s[-1]) * abs(tr.meta["omega_rad_s"]) / (2 * np.pi) if tr.n_frames else 0.0
    finally:
        tr.close()


#: top-region thicknesses (m) of the --compare read-out: is the 5 / 1 rpm ratio of the top
#: region a matter of how thick the region is taken?
TOP_STUDY_M = (0.005, 0.01, 0.02, 0.04)


def rpm_ratios(out: Path, top_study=TOP_STUDY_M) -> dict:
    """Top-region and interior mean speeds of case 1 (5 rpm) over case 2 (1 rpm), both over
    the same blade rotations (RPM_WINDOW_FROM to the end of the shorter stored trajectory),
    from the run folders on disk (finished or not); and the displacement-speed ratios for each
    top-region thickness of `top_study`."""
    from ssf_taichi.errors import SSFInputError
    try:
        spans = [stored_rotations(out / c) for c in ("case1", "case2")]
    except SSFInputError as e:   # e.g. a run still writing its trajectory.h5 holds its lock
        print(f"rpm comparison skipped: {e}")
        return {}
    if None in spans or min(spans) <= RPM_WINDOW_FROM + 0.1:
        return {}
    r1 = min(spans)
    fast, slow = (window_speeds(out / c, RPM_WINDOW_FROM, r1) for c in ("case1", "case2"))
    res = {"rpm_window_rotations": [RPM_WINDOW_FROM, r1]}
    # instantaneous velocities, and displacements between frames (PEPT's read-out)
    for tag, stem in (("", "mean_speed"), ("displacement_", "mean_displacement_speed")):
        ks = (f"{stem}_mm_s", f"{stem}_top_mm_s", f"{stem}_interior_mm_s")
        if not (fast.get(ks[1]) and slow.get(ks[1])):
            continue
        res[f"top_{tag}speed_ratio_5_over_1_rpm_same_rotations"] = fast[ks[1]] / slow[ks[1]]
        res[f"interior_{tag}speed_ratio_5_over_1_rpm_same_rotations"] = fast[ks[2]] / slow[ks[2]]
        res[f"{tag}speeds_mm_s_same_rotations"] = {"case1": [fast[k] for k in ks], "case2": [slow[k] for k in ks]}
    k = "mean_displacement_speed"
    study = {}
    for th in top_study:
        f, s = (window_speeds(out / c, RPM_WINDOW_FROM, r1, th) for c in ("case1", "case2"))
        if all(x.get(f"{k}_{r}_mm_s") for x in (f, s) for r in ("top", "interior")):
            study[f"{th * 1000:g} mm"] = dict(top_5_over_1=f[f"{k}_top_mm_s"] / s[f"{k}_top_mm_s"],
                                              case1_top_mm_s=f[f"{k}_top_mm_s"], case2_top_mm_s=s[f"{k}_top_mm_s"],
                                              interior_5_over_1=f[f"{k}_interior_mm_s"] / s[f"{k}_interior_mm_s"])
    if study:
        res["displacement_ratios_by_top_thickness"] = study
    return res


def entropy_series(out: Path, keep: Path | None = None) -> dict:
    """{case: (label, substrate, rotations, entropy)} of every case folder in `out` (finished or
    not), merged with the series kept in the CSV `keep` (columns case, label, substrate,
    rotations, entropy) for cases whose folder is gone or holds a shorter run: run folders do
    not always outlive a machine, the figure's data do."""
    series = {}
    if keep is not None and keep.is_file():
        rows = np.genfromtxt(keep, delimiter=",", names=True, dtype=None, encoding="utf-8")
        for case in dict.fromkeys(np.atleast_1d(rows["case"]).tolist()):
            r = np.atleast_1d(rows)[np.atleast_1d(rows["case"]) == case]
            series[case] = (str(r["label"][0]), str(r["substrate"][0]), r["rotations"].astype(float),
                            r["entropy"].astype(float))
    for d in sorted(p for p in out.glob("case*") if (p / "metrics.csv").is_file()):
        data = np.atleast_1d(np.genfromtxt(d / "metrics.csv", delimiter=",", names=True))
        if data.size < 2:
            continue
        if d.name in series and series[d.name][2][-1] > data["rotations"][-1]:
            continue     # the kept series is longer
        ps = json.loads((d / "summary.json").read_text()).get("parameters_si", {})
        rpm = abs(ps.get("omega_rad_s", 0.0)) * 60 / (2 * np.pi)
        label = (f"{ps.get('substrate', '?')}; {rpm:.0f} rpm; {1e3 * ps.get('blade_width_m', 0):.0f} mm blade"
                 + ("" if ps.get("wall_friction", True) else "; no wall friction"))
        series[d.name] = (label, str(ps.get("substrate", "?")), data["rotations"], data["entropy"])
    return series


def plot_entropy(out: Path, path: Path) -> dict:
    """Entropy of mixing against blade rotations of every case (as thesis Fig. 4.10), one line
    per case, labelled by substrate, rpm and blade width: the case folders in `out` merged with
    the series kept beside the figure (`path` with .csv, rewritten with the merged series).
    Returns the merged series (as entropy_series)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keep = path.with_suffix(".csv")
    series = entropy_series(out, keep)
    if not series:
        raise SystemExit(f"no case folder with metrics in {out} and no series in {keep}")
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for case in sorted(series):
        label, substrate, rot, ent = series[case]
        ok = np.isfinite(ent)
        ax.plot(rot[ok], ent[ok], "-" if substrate == "wheat" else "--", label=f"{case}: {label}")
    ax.axhline(0.87, color="0.6", lw=0.8, ls=":")
    ax.text(0.2, 0.875, "thesis plateau 0.87 (wheat, 30-40 rotations)", fontsize=7, color="0.4")
    ax.set_xlabel("blade rotations")
    ax.set_ylabel("entropy of mixing S (-), cells of 2 d_p")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title("helical mixer: entropy of mixing (cf. thesis Fig. 4.10)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    with open(keep, "w") as f:
        f.write("case,label,substrate,rotations,entropy\n")
        for case in sorted(series):
            label, substrate, rot, ent = series[case]
            for a, b in zip(rot, ent):
                if np.isfinite(b):
                    f.write(f"{case},{label},{substrate},{a:.4f},{b:.5f}\n")
    return series


def plateau_text(rotations, entropy) -> str:
    """One line on how far an entropy series has levelled off (analysis.entropy_plateau)."""
    from ssf_taichi.analysis import entropy_plateau
    p = entropy_plateau(rotations, entropy)
    tail = (f"rises {p['tail_slope_per_rotation']:+.4f} per rotation over rotations "
            f"{p['tail_span'][0]:.1f}-{p['tail_span'][1]:.1f}" if p["tail_span"] else "too short for a slope")
    if p["s_inf"] is None:
        return tail
    return (f"{tail}; fit S_inf - A exp(-n / tau) from rotation 1: S_inf {p['s_inf']:.3f}, tau "
            f"{p['tau_rotations']:.1f} rotations, within 0.01 of S_inf after {p['rotations_to_within_0_01']:.0f}, "
            f"rms {p['rms']:.3f}" + ("" if p["constrained"] else " (tau beyond the data: S_inf extrapolated)")
            + (f" (the tail rises faster than the fit's {p['fit_tail_slope_per_rotation']:+.4f} per rotation: "
               "not levelling off as fitted)" if p["tail_outruns_fit"] else ""))


def _per_rotation(s: dict):
    """DEM wall seconds per blade rotation done (a run stopped early has done fewer than asked)."""
    if not (s.get("wall_time_s") and s.get("rotations") and s.get("duration_s") and s.get("simulated_time_s")):
        return None
    return s["wall_time_s"] / (s["rotations"] * s["simulated_time_s"] / s["duration_s"])


def main(argv=None):
    from ssf_taichi.cli import hours_arg
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, nargs="*", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--rotations", type=float, default=12.0)
    ap.add_argument("--jobs", type=int, default=1, help="cases run side by side")
    ap.add_argument("--threads", type=int, default=None,
                    help="CPU threads per case (default: the cores divided by --jobs, at least 1)")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--friction-study", action="store_true", help="also case 1 without wall friction")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", default="outputs/validate_mixer")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--max-hours", type=hours_arg, default=None, metavar="H",
                    help="wall-time limit of the whole command: a case under way stops with a checkpoint "
                         "after H hours (continue with --resume), cases not started are left")
    ap.add_argument("--extend", action="store_true",
                    help="with --resume: take runs shorter than --rotations on to it from their checkpoints")
    ap.add_argument("--compare", action="store_true",
                    help="only print the 5-vs-1 rpm speed ratios over the same rotations (no runs)")
    ap.add_argument("--plot", metavar="PNG", help="only plot the entropy of every case folder against "
                    "blade rotations (no runs)")
    a = ap.parse_args(argv)
    a.deadline = None if a.max_hours is None else time.time() + 3600.0 * a.max_hours
    if a.jobs < 1 or (a.threads is not None and a.threads < 1):
        ap.error(f"--jobs and --threads must be >= 1; got {a.jobs} and {a.threads}")
    if a.extend and not a.resume:
        ap.error("--extend goes on from the runs' checkpoints: give it with --resume")
    out = Path(a.out)
    if a.plot:
        series = plot_entropy(out, Path(a.plot))
        print(a.plot)
        for case, (label, _sub, rot, ent) in sorted(series.items()):
            print(f"{case} ({label}): {plateau_text(rot, ent)}")
        return None
    if a.compare:
        r = rpm_ratios(out)
        print(json.dumps(r, indent=1) if r else "cases 1 and 2 need stored trajectories beyond "
              f"{RPM_WINDOW_FROM} rotation in {out}")
        return r
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(c, ()) for c in a.cases] + ([(1, ("wall_friction=false",))] if a.friction_study else [])
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max(1, a.jobs)) as pool:
        res = list(pool.map(lambda j: run_case(j[0], a, out, j[1]), jobs))
    rows = {}
    for tag, s in res:
        r = s.get("results", {})
        p = r.get("pept", {})
        m = out / tag / "metrics.csv"
        ent, plateau = {}, None
        if m.exists():
            data = np.atleast_1d(np.genfromtxt(m, delimiter=",", names=True))
            if data.size >= 2:
                plateau = plateau_text(data["rotations"], data["entropy"])
            for k in range(1, int(a.rotations) + 1):
                sel = np.flatnonzero(data["rotations"] >= k - 1e-6)
                if len(sel):
                    ent[k] = float(data["entropy"][sel[0]])
        rows[tag] = dict(status=s.get("status"), entropy_by_rotation=ent, entropy_plateau=plateau,
                         entropy_random_mixture=r.get("entropy_random_mixture"), mean_speed_mm_s=p.get("mean_speed_mm_s"),
                         mean_speed_top_mm_s=p.get("mean_speed_top_mm_s"),
                         mean_speed_interior_mm_s=p.get("mean_speed_interior_mm_s"),
                         tracer_z_period_s=p.get("tracer_z_period_s"),
                         tracer_z_fast_period_s=p.get("tracer_z_fast_period_s"), blade_period_s=p.get("blade_period_s"),
                         dem_wall_s=s.get("wall_time_s"), rotations=s.get("rotations"),
                         wall_s_per_rotation=_per_rotation(s),
                         bed_angular_speed_rad_s=bed_turning(out / tag),
                         blade_angular_speed_rad_s=-(s.get("parameters_si") or {}).get("omega_rad_s", float("nan")))
    checks = {}
    g = lambda t, k: (rows.get(t) or {}).get(k)  # noqa: E731
    if g("case1", "mean_speed_top_mm_s") and g("case2", "mean_speed_top_mm_s"):
        checks["top_speed_ratio_5_over_1_rpm"] = g("case1", "mean_speed_top_mm_s") / g("case2", "mean_speed_top_mm_s")
        checks["interior_speed_ratio_5_over_1_rpm"] = g("case1", "mean_speed_interior_mm_s") / g("case2", "mean_speed_interior_mm_s")
    checks.update(rpm_ratios(out))
    last = lambda t: (list((g(t, "entropy_by_rotation") or {}).values()) or [None])[-1]  # noqa: E731
    for big, small in (("case3", "case1"), ("case4", "case2"), ("case5", "case1"), ("case6", "case3")):
        if last(big) is not None and last(small) is not None:
            checks[f"final_entropy_{big}_vs_{small}"] = (last(big), last(small))
    report = dict(rows=rows, checks=checks, rotations=a.rotations, total_wall_s=time.perf_counter() - t0)
    (out / "validate_mixer.json").write_text(json.dumps(report, indent=1))
    for tag, r in rows.items():
        e = r["entropy_by_rotation"]
        print(f"{tag}: {r['status']}; entropy by rotation {', '.join(f'{k}: {v:.3f}' for k, v in e.items())}; "
              f"mean speed {r['mean_speed_mm_s']} mm/s (top {r['mean_speed_top_mm_s']}); tracer z period "
              f"{r['tracer_z_period_s']} s, below 4 blade periods {r.get('tracer_z_fast_period_s')} s "
              f"(blade {r['blade_period_s']} s); bed turning {r['bed_angular_speed_rad_s']} "
              f"rad/s (blade {r['blade_angular_speed_rad_s']:.3g}); {r['wall_s_per_rotation']} s per rotation")
        if r["entropy_plateau"]:
            print(f"  entropy: {r['entropy_plateau']}")
        if r["entropy_random_mixture"] is not None:
            print(f"  a random mixture of the final bed on the same cells: S = {r['entropy_random_mixture']:.3f}")
    for k, v in checks.items():
        print(k, v)
    return report


if __name__ == "__main__":
    main()
