"""Why do two chapter 2 cases differ from the thesis? Post-processing of stored 2D drum runs.
Not part of the test suite.

At 5 rpm fill 0.4 mixed faster than the thesis (3.6 against 6 rotations) and small baffles
slowed mixing where the thesis saw no change. The colours are passive (they exert no force), so
the mixing time of one stored run (`drum2d --set store_trajectory=...`, as the 0.5 rpm runs of
benchmarks/validate_drum2d.py store) can be measured again under other choices of the read-out,
without rerunning the DEM:
  cells     entropy cell edge x 0.5, 0.75, 1 (ours: about 40 grains per cell, docs/model.md
            section 3.2), 1.5, 2;
  grid      the thesis' reading "a grid of size (I, J) across the drum": a 10 x 10 grid fixed to
            the drum's bounding square (D / 10 cells) instead of ours, which starts at the bed;
  colours   the two layers split at mid-height of the bed (equal depth) instead of by count;
  region    (baffled drums) only grains farther than the baffle length from the mantle, i.e.
            outside the ring the baffles sweep;
  flowing   the flowing layer over the rotation from 0.25 to 1.25 (ssf_taichi.analysis.
            flowing_layer: grains carried back against the rotation): the mean fraction of
            grains in it, passes through it per grain and rotation, the fraction of grains that
            never entered it, and the rate at which the grains within 2 d of the mantle turn,
            in units of the drum's (1: the bed turns with the wall; < 1: it slips along it);
and the occupied cells and grains per cell of each grid. The run's own mixing time (ours) is the
first row; each row is the mixing time in rotations to S = 0.9 (interpolated, None = not
reached) and S after 1 and 2 rotations.

    python benchmarks/drum2d_discrepancies.py outputs/validate_drum2d_thesis/fill04/runs/fill=0.4_seed0 \\
        outputs/validate_drum2d_thesis/baffles/runs/baffles=small_seed0
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from ssf_taichi.analysis import entropy_cell_size_2d, entropy_of_mixing, mixing_time
from ssf_taichi.analysis.flowing_layer import FlowingLayer
from ssf_taichi.constants import MIXED_ENTROPY, PACKING_2D


def _occupancy(x, cell, origin):
    idx = np.floor((x - origin) / cell).astype(np.int64)
    _u, counts = np.unique(idx, axis=0, return_counts=True)
    return len(counts), float(counts.mean())


def study(run: Path) -> dict:
    from ssf_taichi.trajectory import Trajectory
    s = json.loads((run / "summary.json").read_text())
    rpm = s["parameters"]["rpm"]["value"]
    D = s["parameters"]["diameter"]["value"]
    R = D / 2
    blen = s["parameters_si"].get("baffle_length_m", 0.0)
    tr = Trajectory.load(run / "trajectory.h5")
    tag = np.asarray(tr.tag, int)
    n = len(tag)
    d = 2 * float(np.mean(tr.radius))
    cell0 = entropy_cell_size_2d(n, n * math.pi * d * d / 4 / PACKING_2D)   # drum2d's rule (section 3.2)
    variants = {f"cells x {f:g}": dict(cell=cell0 * f) for f in (1.0, 0.5, 0.75, 1.5, 2.0)}
    variants["thesis grid: 10 x 10 over the drum"] = dict(cell=D / 10, origin=np.array([-R, -R]))
    variants["colours split at mid-height"] = dict(cell=cell0, recolour=True)
    if blen > 0:
        variants["grains outside the baffle ring"] = dict(cell=cell0, inner=R - blen)
    rows = {k: [] for k in variants}
    rot = []
    x0 = None
    omega = rpm * 2 * math.pi / 60
    layer = FlowingLayer(omega, R, 2 * d)
    for _a, _b, t, xb, _v in tr.blocks(velocities=False):
        for k in range(len(t)):
            x = xb[k]
            if x0 is None:
                x0 = x.copy()
                z = x0[:, 1]
                mid = 0.5 * (z.min() + z.max())
                tag_h = (z >= mid).astype(int)
                occ = {name: _occupancy(x0, v["cell"], v.get("origin", x0.min(0))) for name, v in variants.items()}
            rot.append(t[k] * rpm / 60.0)
            if 0.25 <= rot[-1] <= 1.25 + 1e-9:
                layer.add(float(t[k]), x)
            for name, v in variants.items():
                tg = tag_h if v.get("recolour") else tag
                mask = None
                if "inner" in v:
                    mask = np.hypot(x[:, 0], x[:, 1]) < v["inner"]
                rows[name].append(entropy_of_mixing(x, tg, v["cell"], origin=v.get("origin"), mask=mask))
    tr.close()
    rot = np.asarray(rot)
    out = {}
    for name, S in rows.items():
        S = np.asarray(S)
        out[name] = dict(mixing=mixing_time(rot, S, MIXED_ENTROPY), S1=float(np.interp(1.0, rot, S)),
                         S2=float(np.interp(2.0, rot, S)) if rot.max() >= 2 else None,
                         cells=occ[name][0], per_cell=occ[name][1], cell_m=variants[name]["cell"])
    return dict(run=str(run), rpm=rpm, n=len(tag), own=s["results"].get("mixing_time_rotations"),
                upper_fraction_by_height=float(tag_h.mean()), variants=out, flowing=layer.result())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="drum2d run folders holding trajectory.h5")
    ap.add_argument("--json", default=None, help="write the results here")
    a = ap.parse_args(argv)
    res = []
    for r in a.runs:
        st = study(Path(r))
        res.append(st)
        print(f"\n{st['run']} (N {st['n']}, {st['rpm']:g} rpm; run's own mixing time {st['own']}; a mid-height "
              f"split puts {100 * st['upper_fraction_by_height']:.0f} % of the grains in the upper layer)")
        print(f"  {'read-out':<38} {'cell (cm)':>9} {'cells':>6} {'per cell':>8} {'mixing (rot)':>12} {'S(1)':>6} {'S(2)':>6}")
        for name, v in st["variants"].items():
            mt = f"{v['mixing']:.2f}" if v["mixing"] is not None else "-"
            s2 = f"{v['S2']:.3f}" if v["S2"] is not None else "-"
            print(f"  {name:<38} {100 * v['cell_m']:>9.2f} {v['cells']:>6} {v['per_cell']:>8.1f} {mt:>12} "
                  f"{v['S1']:>6.3f} {s2:>6}")
        fl = st["flowing"]
        print(f"  flowing layer, rotation 0.25-1.25: {100 * fl['flowing_fraction']:.1f} % of the grains in it, "
              f"{fl['passes_per_rotation']:.2f} passes per grain and rotation, "
              f"{100 * fl['core_fraction']:.1f} % never in it; grains at the wall turn at "
              f"{fl['wall_rate']:.2f} of the drum's rate ({fl['intervals']} intervals)")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2, default=float))


if __name__ == "__main__":
    main()
