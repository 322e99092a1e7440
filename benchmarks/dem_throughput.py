"""DEM throughput on the CPU (or a GPU): every speed figure of the README comes from here.

Cases (JIT compilation excluded: warm-up first, ti.sync() before the clock stops; settling
excluded: beds are settled once and cached; guards included as in a real run):
  drum2d     the thesis' 2D drum, D 0.3 m, fill 0.33, N = 1137, 5 rpm: steps/s,
  box3d N    settled dense 3D box beds of N grains: particle-steps/s (grains x steps / s),
             ns per particle-step, bytes per grain, neighbour-list builds per 1000 steps,
  order      a settled box as poured, shuffled (the memory order a mixing bed reaches), and
             shuffled with the engine's periodic reordering by cell (--order-study N ...),
  checkpoint a run's checkpoint (a bed that has mixed) in the Model's order and reordered by
             cell, alternating (--from-checkpoint PATH); or with the Verlet list repair on and
             off (--from-checkpoint PATH --repair-study), or with the guards' check doing list
             upkeep only and rebuilding every list (--from-checkpoint PATH --guard-study), or
             with the repaired set that forces a build at several sizes (--esc-study CAP ...),
  drum3d     the thesis' 3D drum (36k grains, straight baffles, rotation on, 2 rpm): steps/s and
             wall time per drum rotation (--drum3d),
  mixer      the thesis' helical mixer, case 1 (13248 wheat grains, 5 rpm, 10 mm blade): steps/s,
             wall time per blade rotation, geometry neighbours per grain (--mixer),
  breakdown  time per step of drum2d split into list/grid rebuild, force terms and integration
             (--breakdown); of the thesis drum3d by force term, integration, geometry, list
             rebuilds and guards (--breakdown-drum3d).
Particle-steps count grains only; geometry particles (baffles) are reported separately.

    python benchmarks/dem_throughput.py                          # drum2d + 10k/36k/100k boxes, both kernels
    python benchmarks/dem_throughput.py --sizes 10000 36000 100000 1000000 --precision f32
    python benchmarks/dem_throughput.py --drum3d --breakdown --sizes
    python benchmarks/dem_throughput.py --arch cuda --sizes 100000 1000000
    python benchmarks/dem_throughput.py --no-drum2d --sizes --order-study 13000 36000 100000 --kernels serial
Targets (2-core CPU): drum2d >= 2e4 steps/s; cost per particle-step flat within 20 % from 1e4
to 1e6 grains, 1e6 grains in 2 GB; thesis drum3d <= 20 min per rotation; mixer case 1 <= 10 min per rotation (12 in 2 h); the 36k box against
LAMMPS is benchmarks/peer_lammps.py.
"""

import argparse
import json
import math
import time

import taichi as ti

from ssf_taichi import runtime
from ssf_taichi.engine import KERNELS, Simulation
from ssf_taichi.scene import Context, load_scene, resolve_params


def time_steps(sim, steps: int, repeats: int = 3) -> float:
    """Best-of-`repeats` seconds per step (guards included, as in a real run)."""
    sim.warmup()
    sim.advance(min(steps, 50))
    best = float("inf")
    for _ in range(repeats):
        ti.sync()
        t0 = time.perf_counter()
        sim.advance(steps)
        ti.sync()
        best = min(best, (time.perf_counter() - t0) / steps)
    return best


def _row(case, sim, sec, steps_timed):
    b0 = sim.nl.builds[None]
    return dict(case=case, grains=sim.n, geometry=sim.ng, kernel=sim.kernel, s_per_step=sec,
                steps_per_s=1 / sec, particle_steps_per_s=sim.n / sec,
                ns_per_particle_step=1e9 * sec / max(sim.n, 1),
                bytes_per_grain=sim.nbytes() / max(sim.n, 1), mem_MB=sim.nbytes() / 1e6,
                builds=int(b0), repairs=int(sim.nl.repairs[None]), steps=int(sim.step_count))


def bench_box(n: int, steps: int, settle_time: float, kernels, skin=None) -> list:
    scene = load_scene("box")
    p = resolve_params(scene, {"n_particles": n, "settle_time": settle_time, "spacing": 1.01})
    setup = scene.build(p, Context(log=lambda s: None))
    rows = []
    for k in kernels:
        sim = Simulation(setup.model, kernel=k, skin=skin)
        sec = time_steps(sim, steps)
        rows.append(_row(f"box3d N={n}", sim, sec, steps))
        del sim
    return rows


def bench_order(n: int, steps: int, settle_time: float, kernels) -> list:
    """The settled box in the order it was poured, shuffled (the order a mixing drum reaches)
    without reordering, and shuffled and then reordered by cell (what the engine's periodic
    check does to a scattered bed)."""
    import dataclasses

    import numpy as np
    scene = load_scene("box")
    p = resolve_params(scene, {"n_particles": n, "settle_time": settle_time, "spacing": 1.01})
    m = scene.build(p, Context(log=lambda s: None)).model
    shuffle = np.random.default_rng(0).permutation(m.n_grains)
    shuffled = dataclasses.replace(m, **{k: getattr(m, k)[shuffle] for k in ("x", "v", "w", "radius", "mass", "tag")})
    rows = []
    for k in kernels:
        for label, model, every in (("poured order, not reordered", m, 0),
                                    ("shuffled, not reordered", shuffled, 0),
                                    ("shuffled, reordered by cell", shuffled, None)):
            sim = Simulation(model, kernel=k, reorder_every=every)
            if every is None:   # what the engine's periodic check does to it, now
                sim.advance(1)
                assert sim.reorder()
            rows.append(_row(f"box3d N={n} {label}", sim, time_steps(sim, steps), steps))
            del sim
    return rows


def bench_checkpoint(path: str, steps: int, kernels, repair_study: bool = False,
                     guard_study: bool = False, esc_caps=()) -> list:
    """A run's checkpoint (a bed that has mixed, e.g. a validation run's): steps/s with the grains
    put back in the Model's order and not reordered, and reordered by cell (the default); with
    `repair_study`, reordered by cell with the Verlet list repair on (the default) and off
    (every grain past skin / 2 rebuilds every list); with `guard_study`, reordered by cell with
    the guards' check doing only the list upkeep the next step would do (the default) and with
    the check that rebuilt every list (as before: `refresh`); with `esc_caps`, reordered by cell
    with the set of repaired grains that forces a full build (`neighbours.ESC_CAP`) at each of
    those sizes; alternating, three repeats."""
    import ast

    import numpy as np
    from ssf_taichi import checkpoint, neighbours
    from ssf_taichi.reorder import permute
    ck = checkpoint.load(path)
    args = ck["meta"]["args"]
    args = ast.literal_eval(args) if isinstance(args, str) else args
    scene = load_scene(args["scene"])
    setup = scene.build(resolve_params(scene, args["params"]), Context(seed=args.get("seed", 0), log=lambda s: None))
    rot = ck["meta"]["time_s"] * abs(setup.omega) / (2 * math.pi) if setup.omega else None
    rows = []
    # (reorder, list repair, guards' check rebuilding every list, repaired-set size)
    cap0 = neighbours.ESC_CAP
    if repair_study:
        variants = ((True, True, False, cap0), (True, False, False, cap0))
    elif guard_study:
        variants = ((True, True, False, cap0), (True, True, True, cap0))
    elif esc_caps:
        variants = tuple((True, True, False, int(c)) for c in esc_caps)
    else:
        variants = ((False, True, False, cap0), (True, True, False, cap0))
    studied = repair_study or guard_study or bool(esc_caps)
    for k in kernels:
        for rep in range(3 if studied else 2):
            for reorder, repair, old_guards, cap in variants:
                neighbours.ESC_CAP = cap     # read when the Simulation builds its lists
                try:
                    sim = Simulation(setup.model, kernel=k, list_repair=repair)
                finally:
                    neighbours.ESC_CAP = cap0
                if old_guards:
                    sim._maintain_lists = sim.refresh   # the check as it was: a full build
                sim.warmup()
                fields = ck["fields"]
                if esc_caps:   # every size starts from an empty repaired set and a build
                    repair_state = ("nl.esc", "nl.n_esc", "nl.escaped", "nl.mv", "nl.n_mv", "nl.pending")
                    fields = {name: v for name, v in fields.items() if name not in repair_state}
                checkpoint.restore(sim, fields, ck["host"])
                if esc_caps:
                    sim.nl.invalidate()
                if reorder:
                    sim.reorder()
                    sim.reorder_every = 10 ** 9     # not again within the timing
                else:
                    if sim.order is not None:       # back to the Model's order, as before the reordering
                        permute(sim.n, np.argsort(sim.order), sim.s.grain_fields())
                        sim.order = None
                        sim.nl.invalidate()
                    sim.reorder_every = 0
                label = ("reordered by cell" if reorder else "Model order") + (
                    (", list repair " + ("on" if repair else "off")) if repair_study else "") + (
                    (", guards " + ("rebuild" if old_guards else "upkeep only")) if guard_study else "") + (
                    f", repaired set {cap}" if esc_caps else "")
                c0 = (sim.step_count, int(sim.nl.builds[None]), int(sim.nl.repairs[None]))
                sec = time_steps(sim, steps, repeats=1)
                row = _row(f"{args['scene']} checkpoint ({rot:.2f} rot) {label}" if rot is not None
                           else f"{args['scene']} checkpoint {label}", sim, sec, steps)
                # the counters restored from the checkpoint are the run's: count this timing's only
                row.update(steps=sim.step_count - c0[0], builds=int(sim.nl.builds[None]) - c0[1],
                           repairs=int(sim.nl.repairs[None]) - c0[2])
                if setup.omega:
                    row.update(dt_s=sim.dt, minutes_per_rotation=2 * math.pi / abs(setup.omega) / sim.dt / row["steps_per_s"] / 60)
                rows.append(row)
                del sim
    return rows


def _drum2d(kernel=None, skin=None):
    scene = load_scene("drum2d")
    p = resolve_params(scene, {"rpm": 5.0})
    setup = scene.build(p, Context(log=lambda s: None))
    sim = Simulation(setup.model, kernel=kernel, skin=skin)
    sim.advance(int(0.2 / sim.dt))  # get the bed flowing
    return sim


def bench_drum2d(steps: int, kernel=None, skin=None) -> dict:
    sim = _drum2d(kernel, skin)
    return _row("drum2d N=1137", sim, time_steps(sim, steps), steps)


def bench_drum3d(steps: int, kernel=None) -> dict:
    scene = load_scene("drum3d")
    p = resolve_params(scene, {"baffles": "straight", "rpm": 2.0})
    setup = scene.build(p, Context(log=print))
    sim = Simulation(setup.model, kernel=kernel)
    sim.advance(200)
    sec = time_steps(sim, steps, repeats=2)
    row = _row("drum3d thesis (straight, spin, 2 rpm)", sim, sec, steps)
    steps_per_rot = (2 * math.pi / abs(setup.omega)) / sim.dt
    row.update(dt_s=sim.dt, rotation=sim.rotation, minutes_per_rotation=steps_per_rot * sec / 60)
    return row


def bench_mixer(steps: int, case: int = 1, spacing_mm: float | None = None, kernel=None) -> dict:
    """The thesis' helical mixer, Table 4.II case (13248 wheat grains, blade + axis + arms),
    after the blade has turned 0.1 s: steps/s and wall time per blade rotation."""
    scene = load_scene("helix_mixer")
    over = {"case": case, "store_every": 0.0}
    if spacing_mm:
        over["blade_spacing"] = spacing_mm
    setup = scene.build(resolve_params(scene, over), Context(log=print))
    sim = Simulation(setup.model, kernel=kernel)
    sim.advance(int(0.1 / sim.dt))
    sec = time_steps(sim, steps, repeats=2)
    ng = sim.nl.n_gnbr.to_numpy()[:sim.n]
    row = _row(f"helix_mixer case {case}" + (f" spacing {spacing_mm} mm" if spacing_mm else ""), sim, sec, steps)
    steps_per_rot = (2 * math.pi / abs(setup.omega)) / sim.dt
    row.update(dt_s=sim.dt, minutes_per_rotation=steps_per_rot * sec / 60,
               geometry_neighbours_mean=float(ng.mean()), geometry_neighbours_max=int(ng.max()))
    return row


@ti.kernel
def _k_integrate(sim: ti.template(), n: ti.i32):
    ti.loop_config(serialize=True)
    for _k in range(n):
        sim.integrator.update(0.0)  # dt = 0: the same work, nothing moves


def breakdown(steps: int = 2000) -> dict:
    """us per step of the drum2d step with the serial kernel, by ablation (every part inside the
    one fused launch, as in a run): the full step; the same with the list rebuilt every step
    (skin 0) gives the cost of one rebuild; integration is timed alone in one serial launch;
    the force terms are the rest."""
    sim = _drum2d("serial")
    total = time_steps(sim, steps)
    b0, s0 = sim.nl.builds[None], sim.step_count
    sim.advance(steps)
    per = (sim.nl.builds[None] - b0) / (sim.step_count - s0)
    every = _drum2d("serial", skin=0.0)
    total_rebuild = time_steps(every, steps)
    rebuild = (total_rebuild - total) / max(1e-12, 1.0 - per)
    reps = 2000
    _k_integrate(sim, 1)
    ti.sync()
    t0 = time.perf_counter()
    _k_integrate(sim, reps)
    ti.sync()
    integ = (time.perf_counter() - t0) / reps
    return {"full step (serial kernel, guards included)": 1e6 * total,
            "one list + grid rebuild": 1e6 * rebuild,
            "rebuilds per 1000 steps": 1000 * per,
            "rebuild amortised per step": 1e6 * rebuild * per,
            "integration": 1e6 * integ,
            "force terms and the rest (by difference)": 1e6 * (total - rebuild * per - integ)}


@ti.kernel
def _k_term(sim: ti.template(), term: ti.template(), dt: ti.f64, n: ti.i32):
    ti.loop_config(serialize=True)
    for _k in range(n):
        term.apply(0.0, dt)   # adds into f (not cleared): the same work each time


@ti.kernel
def _k_clear_integrate(sim: ti.template(), n: ti.i32):
    ti.loop_config(serialize=True)
    for _k in range(n):
        sim._clear_forces()
        sim.integrator.update(0.0)


@ti.kernel
def _k_geometry(sim: ti.template(), dt: ti.f64, n: ti.i32):
    ti.loop_config(serialize=True)
    for _k in range(n):
        sim._move_geometry(0.0, dt)


@ti.kernel
def _k_rebuild(sim: ti.template(), n: ti.i32):
    ti.loop_config(serialize=True)
    for _k in range(n):
        sim.nl.rebuild[None] = 1
        sim.nl.build(False)


def _best_ms(fn, n: int, repeats: int = 3) -> float:
    fn(2)
    ti.sync()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n)
        ti.sync()
        best = min(best, (time.perf_counter() - t0) / n)
    return 1e3 * best


def breakdown_drum3d(steps: int = 600) -> dict:
    """ms per step of the thesis drum3d (straight baffles, spin, 2 rpm) with the serial kernel:
    the full step (guards included and not), each force term alone, clearing + integration,
    moving the geometry, one list rebuild and one guard check (each timed in its own serial
    launch), and the rebuilds per 1000 steps."""
    scene = load_scene("drum3d")
    setup = scene.build(resolve_params(scene, {"baffles": "straight", "rpm": 2.0}), Context(log=lambda s: None))
    sim = Simulation(setup.model, kernel="serial")
    sim.warmup()
    sim.advance(300, check=False)
    out = {}
    b0, s0 = sim.nl.builds[None], sim.step_count
    out["full step, no guards"] = _best_ms(lambda n: sim.advance(n, check=False), steps)
    per = (sim.nl.builds[None] - b0) / (sim.step_count - s0)
    for term in sim.terms:
        out[f"term {term.name}"] = _best_ms(lambda n, term=term: _k_term(sim, term, sim.dt, n), steps // 2)
    out["clear forces + integration"] = _best_ms(lambda n: _k_clear_integrate(sim, n), steps // 2)
    if sim.ng:
        out["move geometry"] = _best_ms(lambda n: _k_geometry(sim, sim.dt, n), steps // 2)
    rebuild = _best_ms(lambda n: _k_rebuild(sim, n), 10)
    out["one list + grid rebuild"] = rebuild
    out["rebuilds per 1000 steps (count)"] = 1000 * per
    out["rebuild amortised per step"] = rebuild * per
    check = _best_ms(lambda n: [sim.check() for _ in range(n)], 3)
    out["one guard check (every %d steps)" % sim.check_every] = check
    out["guards amortised per step"] = check / sim.check_every
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[10000, 36000, 100000])
    ap.add_argument("--steps", type=int, default=300, help="steps per timed repeat (3D beds)")
    ap.add_argument("--drum-steps", type=int, default=5000)
    ap.add_argument("--settle-time", type=float, default=0.25)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--precision", default="f64")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--kernels", nargs="*", default=list(KERNELS), choices=KERNELS)
    ap.add_argument("--skin", type=float, default=None, help="Verlet skin (m); default engine's")
    ap.add_argument("--no-drum2d", action="store_true")
    ap.add_argument("--drum3d", action="store_true", help="thesis 3D drum, minutes per rotation")
    ap.add_argument("--breakdown", action="store_true", help="drum2d per-step time breakdown")
    ap.add_argument("--breakdown-drum3d", action="store_true",
                    help="thesis drum3d per-step time by part (serial kernel)")
    ap.add_argument("--mixer", action="store_true", help="helical mixer case 1, minutes per rotation")
    ap.add_argument("--mixer-spacing", type=float, nargs="*", default=[None],
                    help="blade particle spacings (mm) to time; default the scene's")
    ap.add_argument("--order-study", type=int, nargs="*", default=[], metavar="N",
                    help="box beds of N grains in poured / shuffled / shuffled-and-reordered order")
    ap.add_argument("--from-checkpoint", metavar="CHECKPOINT",
                    help="a run's checkpoint.npz (a mixed bed): Model order against reordered by cell")
    ap.add_argument("--repair-study", action="store_true",
                    help="with --from-checkpoint: Verlet list repair on and off, alternating")
    ap.add_argument("--guard-study", action="store_true",
                    help="with --from-checkpoint: the guards' check doing list upkeep only and "
                         "rebuilding every list (as before), alternating")
    ap.add_argument("--esc-study", type=int, nargs="*", default=[], metavar="CAP",
                    help="with --from-checkpoint: the repaired grains' set that forces a full "
                         "build (neighbours.ESC_CAP) at these sizes, alternating")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    runtime.init(a.arch, a.precision, cpu_threads=a.threads)
    rows, extra = [], {}
    if not a.no_drum2d:
        for k in a.kernels:
            rows.append(bench_drum2d(a.drum_steps if k != "parallel" else max(500, a.drum_steps // 5), k, a.skin))
    for n in a.sizes:
        rows += bench_box(n, a.steps, a.settle_time, a.kernels, a.skin)
    for n in a.order_study:
        rows += bench_order(n, a.steps, a.settle_time, a.kernels)
    if a.from_checkpoint:
        rows += bench_checkpoint(a.from_checkpoint, a.steps, a.kernels, a.repair_study, a.guard_study,
                                 a.esc_study)
    if a.drum3d:
        for k in a.kernels:
            rows.append(bench_drum3d(300, k))
    if a.mixer:
        for sp in a.mixer_spacing:
            for k in a.kernels:
                rows.append(bench_mixer(500, 1, sp, k))
    if a.breakdown:
        extra["breakdown_us"] = breakdown()
    if a.breakdown_drum3d:
        extra["breakdown_drum3d_ms"] = breakdown_drum3d()
    print(f"arch={a.arch} precision={a.precision} threads={a.threads or 'default'} "
          f"taichi={'.'.join(map(str, ti.__version__))}")
    print(f"{'case':<58} {'kernel':<9} {'steps/s':>9} {'grain-steps/s':>13} {'ns/grain-step':>13} "
          f"{'B/grain':>8} {'MB':>7} {'builds/1k':>9} {'repairs/1k':>10}")
    for r in rows:
        print(f"{r['case']:<58} {r['kernel']:<9} {r['steps_per_s']:>9.4g} {r['particle_steps_per_s']:>13.4g} "
              f"{r['ns_per_particle_step']:>13.4g} {r['bytes_per_grain']:>8.0f} {r['mem_MB']:>7.1f} "
              f"{1000 * r['builds'] / max(r['steps'], 1):>9.1f} {1000 * r['repairs'] / max(r['steps'], 1):>10.1f}"
              + (f"   {r['minutes_per_rotation']:.1f} min/rotation (dt {r['dt_s']:.3g} s, "
                 f"{r['geometry']} geometry particles)" if "minutes_per_rotation" in r else ""))
    if "breakdown_us" in extra:
        print("drum2d per-step breakdown (us; rebuilds per 1000 steps as a count):")
        for k, v in extra["breakdown_us"].items():
            print(f"  {k:<44} {v:8.2f}")
    if "breakdown_drum3d_ms" in extra:
        print("thesis drum3d per-step breakdown, serial kernel (ms; each part in its own launch):")
        for k, v in extra["breakdown_drum3d_ms"].items():
            print(f"  {k:<44} {v:8.3f}")
    print("targets: drum2d >= 2e4 steps/s; ns/grain-step flat within 20 % from 1e4 to 1e6; "
          "drum3d <= 20 min/rotation")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(arch=a.arch, precision=a.precision, rows=rows, **extra), f, indent=2)


if __name__ == "__main__":
    main()
