"""DEM throughput: particle-steps/s on settled 3D box beds and steps/s on drum2d (N = 1137).

Targets on the 2-core CPU (issue 2): >= 1.4e7 particle-steps/s on the dense 36k bed and
>= 2e4 steps/s for drum2d N = 1137. JIT compilation is excluded (warm-up first, ti.sync()
before the clock stops); settling is excluded (beds are settled once and cached).

    python benchmarks/dem_throughput.py                 # 10k, 36k, 100k beds + drum2d
    python benchmarks/dem_throughput.py --sizes 10000 --steps 200 --arch cpu
"""
from __future__ import annotations

import argparse
import json
import time

import taichi as ti

from ssf_taichi import runtime
from ssf_taichi.engine import Simulation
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


def bench_box(n: int, steps: int, settle_time: float, variants=((None, None),)) -> list:
    scene = load_scene("box")
    p = resolve_params(scene, {"n_particles": n, "settle_time": settle_time, "spacing": 1.01})
    setup = scene.build(p, Context(log=lambda s: None))
    rows = []
    for fused, half in variants:
        sim = Simulation(setup.model, fused=fused, half_pairs=half)
        sec = time_steps(sim, steps)
        kind = ("fused" if sim.fused else "parallel") + ("/half" if sim.half_pairs and not sim.fused else "")
        rows.append(dict(case=f"box3d N={n}", particles=n, fused=sim.fused, kernel=kind, s_per_step=sec,
                         steps_per_s=1 / sec, particle_steps_per_s=n / sec,
                         cells=sim.grid.n_cells, mem_MB=sim.nbytes() / 1e6))
        del sim
    return rows


def bench_drum2d(steps: int, fused=None) -> dict:
    scene = load_scene("drum2d")
    p = resolve_params(scene, {"rpm": 5.0})
    setup = scene.build(p, Context(log=lambda s: None))
    sim = Simulation(setup.model, fused=fused)
    sim.advance(int(0.2 / sim.dt))  # get the bed flowing
    sec = time_steps(sim, steps)
    return dict(case="drum2d N=1137", particles=sim.n, fused=sim.fused,
                kernel="fused" if sim.fused else "parallel", s_per_step=sec,
                steps_per_s=1 / sec, particle_steps_per_s=sim.n / sec, cells=sim.grid.n_cells,
                mem_MB=sim.nbytes() / 1e6)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[10000, 36000, 100000])
    ap.add_argument("--steps", type=int, default=300, help="steps per timed repeat (3D beds)")
    ap.add_argument("--drum-steps", type=int, default=5000)
    ap.add_argument("--settle-time", type=float, default=0.25)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--precision", default="f64")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", help="also write the figures to this JSON file")
    ap.add_argument("--compare-kernels", action="store_true",
                    help="3D beds also with the half-pair parallel and the serial fused kernels")
    a = ap.parse_args(argv)
    runtime.init(a.arch, a.precision, cpu_threads=a.threads)
    rows = []
    rows.append(bench_drum2d(a.drum_steps))
    rows.append(bench_drum2d(max(500, a.drum_steps // 5), fused=False))
    variants = [(None, None)]
    if a.compare_kernels:
        variants += [(False, True), (True, True)]
    for n in a.sizes:
        rows += bench_box(n, a.steps, a.settle_time, variants)
    print(f"arch={a.arch} precision={a.precision} taichi={'.'.join(map(str, ti.__version__))}")
    print(f"{'case':<16} {'kernel':<14} {'steps/s':>10} {'particle-steps/s':>17} {'cells':>9} {'MB':>7}")
    for r in rows:
        print(f"{r['case']:<16} {r['kernel']:<14} {r['steps_per_s']:>10.4g} "
              f"{r['particle_steps_per_s']:>17.4g} {r['cells']:>9d} {r['mem_MB']:>7.1f}")
    print("targets: drum2d >= 2e4 steps/s; box3d N=36000 >= 1.4e7 particle-steps/s")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(arch=a.arch, precision=a.precision, rows=rows), f, indent=2)


if __name__ == "__main__":
    main()
