"""Validation of the 3D drum at the thesis' size against chapter 3 (Table 3.I). Not a test.

The thesis' drum (D 0.3 m, L 0.2 m, 36000 grains, 2 rpm): axial mixing of two axial halves
without baffles, with four straight baffles (grain rotation on, as in the thesis) and with four
curved baffles (axis inclined 20 degrees), coloured both ways at once (drum3d colouring=both:
one run gives the radial mixing of two horizontal layers and the axial mixing of two halves;
the grains' motion does not depend on their colour). Each run turns --rotations rotations (thesis 5 and 7; at least 3.5); reported:
the dispersion coefficient D fitted to the axial profiles (Eq. 3.10, 9 terms; docs/model.md
section 4) against Table 3.I (simulation / experiment: 4e-5 / 7e-5 m^2/rev without baffles,
1.6e-4 / 5e-4 with straight baffles), the rotations to S = 0.9 extrapolated by Eq. 3.10 (thesis
122 / 28), the mean radial entropy and, for curved baffles, the rotations to S = 0.9 of the
measured slice entropy (Eq. 3.11 of the axial profile; thesis: about 3) and of the radial
entropy; for a run under way, D and the rotations to S = 0.9 so far,
fitted to the axial profiles in its checkpoint (interim: the thesis fits 5-7 rotations). Each case's axial profiles are plotted as Fig. 3.6 in its run
folder (plots/axial_profiles.png). The runs are one sweep (resumable: a killed or interrupted
run continues from its checkpoint, so the ~1 h per rotation per run can span sessions). All
cases share one dask cluster (--workers runs side by side, one Taichi thread each).

    python benchmarks/validate_drum3d.py --rotations 5 --workers 2
    python benchmarks/validate_drum3d.py --cases none --rotations 5 --workers 1 --threads 2
    python benchmarks/validate_drum3d.py --report

Studies of the no-baffle D (half the thesis' simulated value): `--variant NAME` runs the cases
with one change each, in their own folders (OUT/CASE+NAME), next to the reference runs in the
report: `frictionless_end_plates` (end plates with mu = 0 instead of mu_pw 1.5; the thesis
saw the grains at the end plates turn slower than the bulk) and `random_fill` (the grains
fall from random places instead of a cubic lattice, whose order the settled bed keeps) and
`spin_on` (grain rotation on, as in the thesis' straight-baffle run: the bed without baffles
creeps below its surface, `--kinematics`). D is steady from the first rotation on in the
reference, so one rotation per variant shows an effect:

    python benchmarks/validate_drum3d.py --cases none --variant frictionless_end_plates --rotations 1 --workers 1 --threads 2

Studies of the curved baffles, whose bed slides downhill at the thesis' 20 degrees with the
quarter-turn helices (README chapter 3; benchmarks/drum3d_curved_transport.py on a half-size
drum): `half_turn_10deg` (helices of half a turn, axis inclined 10 degrees: the half-size bed
stays even) and `one_turn` (one turn, 20 degrees: the slide slows).

    python benchmarks/validate_drum3d.py --cases curved --variant half_turn_10deg --rotations 3 --workers 1 --threads 2

With `frictionless_end_plates` the bed also settles against frictionless plates. `--packing
FILE ...` prints the order of stored beds (a run's checkpoint.npz or a settled bed from the
cache, ~/.cache/ssf_taichi/beds): coordination, share of bonds along or across the drum axis
(isotropic: 0.20) and share of lattice grains, over all grains and in the core within 5 cm of
the axis (analysis.packing_order). `--kinematics CHECKPOINT ...` prints how far the bed of a
run's checkpoint turns with the drum, band by band from the mantle inwards, in the middle half
of the drum and within 3 d of the end plates (analysis.rate_profile; q = 1: solid-body rotation).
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
    "curved": ({"baffles": "curved", "colouring": "both"}, (None, None), (3, "3-4")),
}
#: variant -> scene parameters it changes (a study of the no-baffle D, module docstring)
VARIANTS = {
    "frictionless_end_plates": {"end_plate_friction": "0"},
    "random_fill": {"fill_pattern": "random"},
    "spin_on": {"rotation": "on"},
    # curved baffles: the pitch and inclination that keep the half-size bed even (README ch. 3)
    "half_turn_10deg": {"baffle_twist": "0.5", "incline_deg": "10"},
    "one_turn": {"baffle_twist": "1"},
}
#: variants that belong to some cases only (a curved-baffle pitch means nothing without them)
VARIANT_CASES = {"half_turn_10deg": ("curved",), "one_turn": ("curved",)}


def _folder(name: str, variant: str | None) -> str:
    return name if not variant else f"{name}+{variant}"


def run(a, out: Path):
    """All cases at once on one cluster (--workers runs side by side), the thesis' Table 3.I
    cases (none, straight) first."""
    from ssf_taichi.sweep import run_sweeps
    jobs = []
    for rank, name in enumerate(a.cases):
        fixed, _d, _n = CASES[name]
        label = _folder(name, a.variant)
        jobs.append(dict(scene="drum3d", grid={"baffles": [fixed["baffles"]]},
                         fixed={"rpm": str(a.rpm), "colouring": fixed["colouring"],
                                **VARIANTS.get(a.variant, {})},
                         seeds=1, rotations=a.rotations, out_dir=out / label, frames=a.frames,
                         progress=False, log=lambda s, label=label: print(f"[{label}] {s}", flush=True),
                         # samples every 0.05 rotation, so that every whole rotation has its
                         # profile (the thesis fits the profiles after 5 and after 7 rotations)
                         options=lambda p: dict(checkpoint_every_s=300.0, metrics_every_s=60.0 / a.rpm / 20,
                                                threads=a.threads),
                         priority=lambda p, seed, rank=rank: -rank, extend=a.extend))
    for e in run_sweeps(jobs, workers=a.workers, max_hours=a.max_hours):
        print("error:", e)


def _metrics(path: Path) -> dict:
    """Columns of a metrics.csv as float arrays (nan where blank; empty without the file)."""
    import csv
    import numpy as np
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return np.nan
    return {k: np.array([num(r.get(k)) for r in rows]) for k in (rows[0] if rows else {})}


def _last(col):
    """The last finite value of a column, or None."""
    import numpy as np
    if col is None or not np.isfinite(col).any():
        return None
    return float(col[np.isfinite(col)][-1])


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


def packing(files, d: float = 4.9e-3, core_m: float = 0.05):
    """Print analysis.packing_order of each stored bed (checkpoint or settled-bed npz)."""
    import numpy as np
    from ssf_taichi.analysis import packing_order
    print(f"{'bed':<40} {'grains':>7} {'coordination':>12} {'aligned':>8} {'lattice':>8} {'core lattice':>12}")
    for f in map(Path, files):
        with np.load(f) as z:
            x = np.asarray(z["x"]) if "x" in z.files else None   # a settled bed from the cache
        if x is None:                            # a checkpoint: grains only (tag >= 0)
            x = _grains(f)[0]
        core = np.hypot(x[:, 0], x[:, 2]) < core_m
        o, oc = packing_order(x, d), packing_order(x, d, select=core)
        print(f"{str(f)[-40:]:<40} {len(x):>7} {o['coordination']:>12.2f} {o['aligned_share']:>8.2f} "
              f"{o['lattice_grains']:>8.3f} {oc['lattice_grains']:>12.3f}")


def _grains(f: Path):
    """(x, v) of the grains (tag >= 0) in a run's checkpoint (m, m/s)."""
    import numpy as np
    from ssf_taichi import checkpoint
    st = checkpoint.load(f)["fields"]
    g = np.asarray(st["s.tag"]) >= 0
    return np.asarray(st["s.x"])[g], np.asarray(st["s.v"])[g]


def kinematics(files, rpm: float, d: float = 4.9e-3, radius: float = 0.15, length: float = 0.2):
    """Print analysis.rate_profile of the bed in each checkpoint: the middle half of the drum and
    the grains within 3 d of the end plates."""
    import numpy as np
    from ssf_taichi.analysis import rate_profile
    omega = rpm * 2 * np.pi / 60
    for f in map(Path, files):
        x, v = _grains(f)
        for name, sel in (("middle half", np.abs(x[:, 1]) < length / 4),
                          ("within 3 d of the end plates", np.abs(x[:, 1]) > length / 2 - 3 * d)):
            print(f"{str(f)[-60:]}: {name}, rate q of the grains in units of the drum's, by distance from the mantle")
            for b in rate_profile(x, v, omega, radius, d, select=sel):
                print(f"  {b['lo_d']:>3}-{b['hi_d']:<3} d  n {b['n']:>6}  median q {b['median_q']:>6.2f}  "
                      f"flowing (q < -0.5) {b['flowing']:.2f}  solid body (0.8 < q < 1.2) {b['solid']:.2f}")


def report(a, out: Path):
    import numpy as np
    print(f"{'case':<30} {'rotations':>9} {'D (m2/rev)':>11} {'thesis sim/exp':>16} {'N to S=0.9':>11} "
          f"{'thesis':>9} {'radial S':>9} {'run h':>6}")
    rows = []
    labels = [(name, v) for name in a.cases for v in [None, *VARIANTS] if (out / _folder(name, v)).is_dir()
              or v is None]
    for name, variant in labels:
        fixed, d_th, n_th = CASES[name]
        label = _folder(name, variant)
        runs = sorted((out / label / "runs").glob("baffles=*_seed*"))
        from ssf_taichi.sweep import set_aside
        runs = [r for r in runs if not set_aside(r.name)]
        if not runs:
            print(f"{label:<30} (not run)")
            continue
        s = json.loads((runs[0] / "summary.json").read_text())
        rs = s.get("results", {})
        rot = s.get("simulated_time_s", 0.0) * a.rpm / 60
        if s.get("status") != "completed":   # a run under way: how far its metrics have got
            from ssf_taichi.analysis import mixing_time
            m = _metrics(runs[0] / "metrics.csv")
            rot = max(rot, _last(m.get("rotations")) or 0.0)
            rs = dict(rs)
            # the metrics so far, newer than the results of the last interruption
            for key, col in (("final_entropy", "entropy"), ("final_axial_entropy", "axial_entropy"),
                             ("final_axial_centre_m", "axial_centre_m")):
                if _last(m.get(col)) is not None:
                    rs[key] = _last(m[col])
            r = m.get("rotations")
            for key, col in (("mixing_time_rotations", "entropy"),
                             ("rotations_to_axial_mixed_measured", "axial_entropy")):
                if r is not None and m.get(col) is not None:
                    ok = np.isfinite(r) & np.isfinite(m[col])
                    try:
                        rs[key] = mixing_time(r[ok], m[col][ok]) if ok.any() else rs.get(key)
                    except ValueError:   # rotations not increasing (rows of a resumed run)
                        rs[key] = None
        convective = d_th[0] is None   # curved baffles: no diffusion fit (docs/model.md section 4)
        D = None if convective else rs.get("dispersion_m2_per_rev")
        n = rs.get("rotations_to_axial_mixed_measured" if convective else "rotations_to_axial_mixed")
        by_rot = {} if convective else {
            int(k): v for k, v in (rs.get("dispersion_by_rotation_m2_per_rev") or {}).items()}
        interim = None
        if s.get("status") != "completed" and D is None and fixed["colouring"] == "halves":
            D, interim, n, by_rot = interim_dispersion(runs[0])   # so far, from the checkpoint's profiles
        th_d = f"{d_th[0]:.1e}/{d_th[1]:.1e}" if d_th[0] else "-"
        row = dict(case=name, variant=variant, status=s.get("status"), rotations=rot, D=D,
                   D_interim_rotations=interim, N=n,
                   D_by_rotation=by_rot,
                   radial_entropy=rs.get("final_entropy"),
                   mixing_rotations=rs.get("mixing_time_rotations"),
                   axial_entropy=rs.get("final_axial_entropy"),
                   axial_mixing_rotations_measured=rs.get("rotations_to_axial_mixed_measured"),
                   axial_centre_m=rs.get("final_axial_centre_m"),
                   run_h=(s.get("total_time_s") or s.get("checkpoint", {}).get("wall_time_s") or 0) / 3600)
        rows.append(row)
        def f(v, spec):
            return "-" if v is None else format(v, spec)
        print(f"{label:<30} {rot:>9.2f} {f(D, '.2e'):>11} {th_d:>16} {f(n, '.0f'):>11} {str(n_th[0]):>9} "
              f"{f(rs.get('final_entropy'), '.3f'):>9} {row['run_h']:>6.1f}  ({s.get('status')}"
              + (f"; D so far, from the profiles of {interim:.2f} rotations)" if interim else ")"))
        if convective:   # measured, not extrapolated: the axial slice entropy and the radial entropy
            print(f"{'':<30} measured: axial slice entropy {f(rs.get('final_axial_entropy'), '.3f')}, "
                  f"S = 0.9 at {f(n, '.2f')} rotations (thesis {n_th[0]} sim / {n_th[1]} exp); radial "
                  f"entropy {f(rs.get('final_entropy'), '.3f')}, S = 0.9 at "
                  f"{f(rs.get('mixing_time_rotations'), '.2f')} rotations; bed centre "
                  f"{f(None if rs.get('final_axial_centre_m') is None else rs['final_axial_centre_m'] * 1e3, '+.1f')}"
                  " mm along the axis (> 0: uphill)")
        if by_rot:   # the thesis' read-out: one profile, one fit (after 5: 3.9e-5 sim / 7.1e-5 exp, no baffles)
            print(f"{'':<30} D from each whole rotation's profile alone: "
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
    ap.add_argument("--variant", choices=list(VARIANTS), default=None,
                    help="run the cases with one change (studies of the no-baffle D and of the curved "
                         "baffles' pitch; module docstring)")
    ap.add_argument("--out", default="outputs/validate_drum3d")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--packing", nargs="+", metavar="FILE", help="print the packing order of stored beds")
    ap.add_argument("--kinematics", nargs="+", metavar="CHECKPOINT",
                    help="print how far the bed in each checkpoint turns with the drum (at --rpm)")
    a = ap.parse_args(argv)
    if a.packing or a.kinematics:
        if a.packing:
            packing(a.packing)
        if a.kinematics:
            kinematics(a.kinematics, a.rpm)
        return
    if a.threads < 1:
        ap.error(f"--threads must be >= 1; got {a.threads}")
    only = VARIANT_CASES.get(a.variant)
    if only and set(a.cases) - set(only):
        ap.error(f"--variant {a.variant} applies to --cases {' '.join(only)} only; got --cases {' '.join(a.cases)}")
    out = Path(a.out)
    t0 = time.perf_counter()
    if not a.report:
        run(a, out)
    report(a, out)
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
