"""Validation of the 3D drum at the thesis' size against chapter 3 (Table 3.I). Not a test.

The thesis' drum (D 0.3 m, L 0.2 m, 36000 grains, 2 rpm): axial mixing of two axial halves
without baffles, with four straight baffles (grain rotation on, as in the thesis) and with four
curved baffles (axis inclined 20 degrees), plus radial mixing of two horizontal layers with
curved baffles. Each run turns --rotations rotations (thesis 5 and 7; at least 3.5); reported:
the dispersion coefficient D fitted to the axial profiles (Eq. 3.10, 9 terms; docs/model.md
section 4) against Table 3.I (simulation / experiment: 4e-5 / 7e-5 m^2/rev without baffles,
1.6e-4 / 5e-4 with straight baffles), the rotations to S = 0.9 extrapolated by Eq. 3.10 (thesis
122 / 28), the mean radial entropy and, for curved baffles, the rotations to S = 0.9 of the
slice entropy (thesis: about 3); for a run under way, D and the rotations to S = 0.9 so far,
fitted to the axial profiles in its checkpoint (interim: the thesis fits 5-7 rotations). Each case's axial profiles are plotted as Fig. 3.6 in its run
folder (plots/axial_profiles.png). The runs are one sweep (resumable: a killed or interrupted
run continues from its checkpoint, so the ~1 h per rotation per run can span sessions). All
cases share one dask cluster (--workers runs side by side, one Taichi thread each).

    python benchmarks/validate_drum3d.py --rotations 5 --workers 2
    python benchmarks/validate_drum3d.py --cases none --rotations 5 --workers 1 --threads 2
    python benchmarks/validate_drum3d.py --report
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

#: case -> (fixed scene parameters, thesis D simulation / experiment (m^2/rev), thesis N to S = 0.9)
CASES = {
    "none": ({"baffles": "none", "colouring": "halves"}, (4e-5, 7e-5), (122, 64)),
    "straight": ({"baffles": "straight", "colouring": "halves"}, (1.6e-4, 5e-4), (28, 9)),
    "curved": ({"baffles": "curved", "colouring": "halves"}, (None, None), (3, "3-4")),
    "curved_radial": ({"baffles": "curved", "colouring": "layers"}, (None, None), (None, None)),
}


def run(a, out: Path):
    """All cases at once on one cluster (--workers runs side by side), the thesis' Table 3.I
    cases (none, straight) first."""
    from ssf_taichi.sweep import run_sweeps
    jobs = []
    for rank, name in enumerate(a.cases):
        fixed, _d, _n = CASES[name]
        jobs.append(dict(scene="drum3d", grid={"baffles": [fixed["baffles"]]},
                         fixed={"rpm": str(a.rpm), "colouring": fixed["colouring"]},
                         seeds=1, rotations=a.rotations, out_dir=out / name, frames=a.frames,
                         progress=False, log=lambda s, name=name: print(f"[{name}] {s}", flush=True),
                         # samples every 0.05 rotation, so that every whole rotation has its
                         # profile (the thesis fits the profiles after 5 and after 7 rotations)
                         options=lambda p: dict(checkpoint_every_s=300.0, metrics_every_s=60.0 / a.rpm / 20,
                                                threads=a.threads),
                         priority=lambda p, seed, rank=rank: -rank, extend=a.extend))
    for e in run_sweeps(jobs, workers=a.workers, max_hours=a.max_hours):
        print("error:", e)


def _metrics_rotations(path: Path) -> list:
    """The last `rotations` value of a metrics.csv, as a one-element list (empty without one)."""
    import csv
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("rotations")]
    return [float(rows[-1]["rotations"])] if rows else []


def interim_dispersion(run: Path):
    """(D in m^2/rev, rotations, rotations to S = 0.9 by Eq. 3.10, {whole rotation: D of its
    profile alone}) fitted as at the end of a run (analysis_run: the joint D over every axial
    profile after 0.05 rotation) to the profiles in the checkpoint of a run under way;
    (None, None, None, {}) without a checkpoint or profiles."""
    import numpy as np
    from ssf_taichi import checkpoint
    from ssf_taichi.analysis.axial import MIXED_ENTROPY, dispersion_by_rotation, fit_dispersion, rotations_to_mixed
    f = run / checkpoint.FILE_NAME
    if not f.is_file():
        return None, None, None, {}
    prof = [(n, np.asarray(c), np.asarray(C)) for n, c, C in checkpoint.load(f)["run_state"].get("profiles", [])]
    use = [(n, c, C) for n, c, C in prof if n > 0.05]
    if not use:
        return None, None, None, {}
    width = float(use[0][1][1] - use[0][1][0])
    L = width * len(use[0][1])          # slice centres from the middle, n slices over the drum
    D = fit_dispersion([c + L / 2 for _, c, _ in use], [C for _, _, C in use], [n for n, _, _ in use], L,
                       slice_width_m=width)
    n_mix = float(rotations_to_mixed(D, L, MIXED_ENTROPY, len(use[0][1]))) if D > 0 else None
    return float(D), float(use[-1][0]), n_mix, dispersion_by_rotation(prof, L, width)


def report(a, out: Path):
    print(f"{'case':<14} {'rotations':>9} {'D (m2/rev)':>11} {'thesis sim/exp':>16} {'N to S=0.9':>11} "
          f"{'thesis':>9} {'radial S':>9} {'run h':>6}")
    rows = []
    for name in a.cases:
        fixed, d_th, n_th = CASES[name]
        runs = sorted((out / name / "runs").glob("baffles=*_seed*"))
        from ssf_taichi.sweep import set_aside
        runs = [r for r in runs if not set_aside(r.name)]
        if not runs:
            print(f"{name:<14} (not run)")
            continue
        s = json.loads((runs[0] / "summary.json").read_text())
        rs = s.get("results", {})
        rot = s.get("simulated_time_s", 0.0) * a.rpm / 60
        if s.get("status") != "completed":   # a run under way: how far its metrics have got
            rot = max([rot] + _metrics_rotations(runs[0] / "metrics.csv"))
        D = rs.get("dispersion_m2_per_rev")
        n = rs.get("rotations_to_axial_mixed")
        by_rot = {int(k): v for k, v in (rs.get("dispersion_by_rotation_m2_per_rev") or {}).items()}
        interim = None
        if s.get("status") != "completed" and D is None and fixed["colouring"] == "halves":
            D, interim, n, by_rot = interim_dispersion(runs[0])   # so far, from the checkpoint's profiles
        th_d = f"{d_th[0]:.1e}/{d_th[1]:.1e}" if d_th[0] else "-"
        row = dict(case=name, status=s.get("status"), rotations=rot, D=D, D_interim_rotations=interim, N=n,
                   D_by_rotation=by_rot,
                   radial_entropy=rs.get("final_entropy"),
                   mixing_rotations=rs.get("mixing_time_rotations"),
                   run_h=(s.get("total_time_s") or s.get("checkpoint", {}).get("wall_time_s") or 0) / 3600)
        rows.append(row)
        def f(v, spec):
            return "-" if v is None else format(v, spec)
        print(f"{name:<14} {rot:>9.2f} {f(D, '.2e'):>11} {th_d:>16} {f(n, '.0f'):>11} {str(n_th[0]):>9} "
              f"{f(rs.get('final_entropy'), '.3f'):>9} {row['run_h']:>6.1f}  ({s.get('status')}"
              + (f"; D so far, from the profiles of {interim:.2f} rotations)" if interim else ")"))
        if by_rot:   # the thesis' read-out: one profile, one fit (after 5: 3.9e-5 sim / 7.1e-5 exp, no baffles)
            print(f"{'':<14} D from each whole rotation's profile alone: "
                  + ", ".join(f"{k}: {v:.2e}" for k, v in by_rot.items()))
    (out / "table.json").parent.mkdir(parents=True, exist_ok=True)
    (out / "table.json").write_text(json.dumps(rows, indent=2, default=float))


def main(argv=None):
    from ssf_taichi.cli import hours_arg
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--rotations", type=float, default=5.0)
    ap.add_argument("--extend", action="store_true",
                    help="take runs that are shorter than --rotations (finished or not) on to it from "
                         "their checkpoints, e.g. the thesis' 7 rotations after 5")
    ap.add_argument("--rpm", type=float, default=2.0)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--max-hours", type=hours_arg, default=None, metavar="H",
                    help="wall-time limit of the whole campaign: runs under way stop with a checkpoint "
                         "after H hours, runs not started are left; the same command goes on")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1,
                    help="CPU threads per run (default 1: --workers runs share the cores); "
                         "--workers 1 --threads 2 runs one case on both cores with the partitioned kernel")
    ap.add_argument("--out", default="outputs/validate_drum3d")
    ap.add_argument("--report", action="store_true")
    a = ap.parse_args(argv)
    if a.threads < 1:
        ap.error(f"--threads must be >= 1; got {a.threads}")
    out = Path(a.out)
    t0 = time.perf_counter()
    if not a.report:
        run(a, out)
    report(a, out)
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
