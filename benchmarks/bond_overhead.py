"""Cost of hyphal bonds: the same run with and without the bond module (target: <= +30 %).

Cases (JIT excluded: warm-up first; guards included as in a real run; beds cached):
  bonds2d   the thesis' chapter-6 drum: D 0.3 m, fill 0.33, N 1137, premixed bed, 1 rpm, bonds
            within 1 mm at 18.9 mN (the scene's defaults), against the same premixed bed
            without bonds;
  box3d     a settled 3D box bed of --n3d grains (default 36000) with bonds within 1 mm, at rest
            under gravity, against the same bed without bonds.
Each case times --steps steps from the same start state (best of --repeats), after
--lead-in steps that let the bonded bed take up its bonds.

    python benchmarks/bond_overhead.py
    python benchmarks/bond_overhead.py --steps 20000 --n3d 36000 --json out.json
"""

import argparse
import dataclasses
import json

from dem_throughput import time_steps  # same folder: the timing every benchmark here uses
from ssf_taichi import runtime
from ssf_taichi.engine import Simulation
from ssf_taichi.scene import Context, load_scene, resolve_params


def _time(model, steps, repeats, lead_in):
    sim = Simulation(model)
    sim.warmup()
    sim.advance(lead_in)
    best = time_steps(sim, steps, repeats)
    bonds = [m for m in model.modules if m.name == "bonds"]
    alive = int(bonds[0].bonds()["alive"].sum()) if bonds else 0
    return dict(grains=sim.n, s_per_step=best, steps_per_s=1 / best, ns_per_grain_step=1e9 * best / sim.n,
                bonds_alive=alive, list_builds=int(sim.nl.builds[None]), steps=int(sim.step_count))


def compare(case, model_bonded, steps, repeats, lead_in):
    plain = dataclasses.replace(model_bonded, modules=[m for m in model_bonded.modules if m.name != "bonds"])
    a = _time(plain, steps, repeats, lead_in)
    b = _time(model_bonded, steps, repeats, lead_in)
    row = dict(case=case, without=a, with_bonds=b, overhead=b["s_per_step"] / a["s_per_step"] - 1)
    print(f"{case}: {a['grains']} grains, {b['bonds_alive']} bonds alive; without bonds "
          f"{a['steps_per_s']:.4g} steps/s ({a['ns_per_grain_step']:.1f} ns/grain-step), with bonds "
          f"{b['steps_per_s']:.4g} steps/s ({b['ns_per_grain_step']:.1f} ns); overhead {100 * row['overhead']:+.1f} % "
          f"(list builds {a['list_builds']} / {b['list_builds']})", flush=True)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--steps3d", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n3d", type=int, default=36000)
    ap.add_argument("--cases", nargs="*", default=["bonds2d", "box3d"])
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    runtime.init("cpu", "f64")
    rows = []
    ctx = Context(log=lambda s: None)
    if "bonds2d" in a.cases:
        sc = load_scene("bonds2d")
        setup = sc.build(resolve_params(sc, {}), ctx)
        rows.append(compare("bonds2d N=1137 (1 rpm, 18.9 mN)", setup.model, a.steps, a.repeats, 2000))
    if "box3d" in a.cases:
        sc = load_scene("box")
        setup = sc.build(resolve_params(sc, {"n_particles": a.n3d, "settle_time": 0.3, "spacing": 1.01,
                                             "bond_strength": 18.9}), ctx)
        m = setup.model
        rows.append(compare(f"box3d N={m.n_grains} (at rest, 18.9 mN)", m, a.steps3d, a.repeats, 50))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
