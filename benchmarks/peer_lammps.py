"""Peer benchmark: ssf_taichi against LAMMPS (pair gran/hooke) on the same settled 3D bed.

    python benchmarks/peer_lammps.py                        # 36k bed, 2000 steps, 1 and 2 cores
    python benchmarks/peer_lammps.py --n 4000 --steps 300 --repeats 1      # quick check
    python benchmarks/peer_lammps.py --precision f64 f32 --cores 2 --json peer.json --keep peer_run
    python benchmarks/peer_lammps.py --kernel parallel      # force our multi-threaded step kernel

What it measures:
1. One settled dense bed of N wheat grains in the `box` scene (floor z = 0, side planes at
   +-width/2, no lid), made by ssf_taichi (settling is cached on disk; the settled positions
   with the scene's initial velocities, zero, are used as they are). It is written as a
   LAMMPS data file (atom_style sphere) and as our NPZ particle file (x, y, z, radius, vx,
   vy, vz), and both codes integrate the SAME bed at our default dt: a short warm-up run,
   then `--steps` timed steps. Figure: particle-steps/s = N x steps / wall seconds of the
   timed loop (LAMMPS: the "Loop time" of its log; ours: sim.advance(steps) up to
   taichi.sync(), JIT compilation excluded, guards included as in a real run). At each core
   count: LAMMPS `mpirun -np P` (OMP_NUM_THREADS=1) and ours in a fresh Python process with
   runtime.init("cpu", precision, cpu_threads=P); repeats alternate LAMMPS, ours (each --precision), LAMMPS, ...
   Sanity line: mean height, kinetic energy and per-grain position difference of the two
   codes after the same number of steps.
2. Restitution cross-check: two grains head-on at 0.1 m/s, no gravity, same dt; e from
   LAMMPS, from ours (default 'predicted' dashpot velocity and 'lagged'), and the analytic
   ssf_taichi.material.restitution(k_n, eta_n, m/2).

Model mapping (LAMMPS gamman/gammat are per unit effective mass, ours are in kg/s):
  pair gran/hooke  kn = k_n, kt = 0 (gran/hooke has no tangential spring), gamman = eta_n/m_eff,
                   gammat = gamma_pp/m_eff, m_eff = m/2, xmu = mu_pp, dampflag 1
  fix wall/gran hooke (floor, x and y planes): same kn, gamman = eta_n/m, gammat = gamma_pw/m
                   (m_eff = m against a wall), xmu = mu_pw
  fix nve (not nve/sphere): spins stay 0, as with our default rotation=False; fix gravity;
  neighbor skin 0.2 d, neigh_modify delay 0 every 1 check yes; `balance ... shift xyz` so that
  the MPI ranks split the bed, not the empty space above it.
Differences that cannot be matched are printed (see MODEL_NOTES).
Internal: the script calls itself with --worker JOB.json for every ssf_taichi measurement.
"""
from __future__ import annotations

import argparse
import atexit
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ssf_taichi.engine import KERNELS
from ssf_taichi.material import WHEAT, restitution, time_step_limits

G = 9.81
WARM_STEPS = 50
APPROACH = 0.1  # m/s, restitution test
MODEL_NOTES = """\
model differences gran/hooke vs ssf_taichi (same forces otherwise, both unclamped normal law):
  - time integration: LAMMPS velocity-Verlet evaluates the dashpots with the half-step velocity
    v(t - dt/2), i.e. it is our velocity_estimate='lagged'; our default 'predicted' normal
    dashpot uses v(t - dt/2) + a dt/2 (tangential term lagged in both).
  - rotation: LAMMPS runs with fix nve (spins frozen at 0 = our rotation=False); gran/hooke would
    add spin velocities and torques under nve/sphere.
  - neighbours: LAMMPS Verlet list (skin 0.2 d, rebuilt on 0.1 d displacement, each pair once with
    newton on, atoms sorted spatially every 1000 steps); ours a Verlet half list (skin 0.15 d,
    rebuilt on 0.075 d displacement) and grains sorted by cell every 1000 steps. Ours also runs
    its guards (overlap, energy, domain) every 200 steps; LAMMPS checks only for lost atoms.
  - precision: LAMMPS is always double; ours follows --precision."""


def lmp_binary(path=None):
    if path:
        return path
    for name in ("lmp", "lmp_serial", "lmp_mpi"):
        if shutil.which(name):
            return shutil.which(name)
    return None


# -- ssf_taichi side (runs inside --worker subprocesses) -------------------------------------
def worker(spec: dict) -> dict:
    import taichi as ti
    from ssf_taichi import runtime
    from ssf_taichi.engine import Simulation
    from ssf_taichi.model import ModelBuilder
    from ssf_taichi.scene import Context, load_scene, resolve_params
    runtime.init("cpu", spec["precision"], cpu_threads=spec["cores"])
    mode = spec["mode"]
    if mode == "restitution":
        out = {}
        for est in ("predicted", "lagged"):
            mat = WHEAT.with_(velocity_estimate=est)
            d = mat.d_p
            x = [[-0.5 * d - 0.005 * d, 0, 0], [0.5 * d + 0.005 * d, 0, 0]]
            v = [[APPROACH / 2, 0, 0], [-APPROACH / 2, 0, 0]]
            b = ModelBuilder(3, mat, gravity=0.0).add_grains(x, v=v)
            sim = Simulation(b.finalize(lo=(-5 * d,) * 3, hi=(5 * d,) * 3), dt=spec["dt"])
            sim.advance(spec["pair_steps"])
            vx = sim.state()["v"][:, 0]
            out[est] = float((vx[1] - vx[0]) / APPROACH)
        return out
    scene = load_scene("box")
    if mode == "bed":
        p = resolve_params(scene, {"n_particles": spec["n"], "settle_time": 0.25, "spacing": 1.01})
        setup = scene.build(p, Context(log=lambda s: None))
        st = dict(x=setup.model.x, radius=setup.model.radius, v=setup.model.v)
        x, v = st["x"], st["v"]
        np.savez(spec["out"], x=x[:, 0], y=x[:, 1], z=x[:, 2], radius=st["radius"],
                 vx=v[:, 0], vy=v[:, 1], vz=v[:, 2])
        return dict(n=int(len(x)), width=float(setup.parameters_si["width_m"]),
                    dt=float(Simulation(setup.model).dt), mass=float(setup.model.mass[0]))
    # mode == "time": load the bed unchanged, warm up, time
    p = resolve_params(scene, {"init_file": spec["bed"], "settle": False, "width": spec["width"]})
    model = scene.build(p, Context(log=lambda s: None)).model
    sim = Simulation(model, kernel=None if spec["kernel"] == "auto" else spec["kernel"])
    assert abs(sim.dt - spec["dt"]) < 1e-15 * spec["dt"], (sim.dt, spec["dt"])
    sim.warmup()
    sim.advance(WARM_STEPS - sim.step_count)
    ti.sync()
    t0 = time.perf_counter()
    sim.advance(spec["steps"])
    ti.sync()
    sec = time.perf_counter() - t0
    st = sim.state()
    np.save(spec["final"], st["x"])
    return dict(seconds=sec, steps=spec["steps"], kernel=sim.kernel,
                zmean=float(st["x"][:, 2].mean()),
                ke=float(0.5 * (model.mass[:, None] * st["v"] ** 2).sum()))


def run_worker(spec: dict, workdir: Path) -> dict:
    path = workdir / f"spec_{spec['mode']}.json"
    path.write_text(json.dumps(spec))
    res = subprocess.run([sys.executable, __file__, "--worker", str(path)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        sys.exit(f"ssf_taichi worker failed ({spec['mode']}):\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


# -- LAMMPS side ----------------------------------------------------------------------------
def lammps_coeffs(m: float):
    """(pair args, floor/side wall args) for gran/hooke: Kn Kt gamman gammat xmu dampflag."""
    mat = WHEAT
    pair = f"{mat.k_n} 0.0 {mat.eta_n / (m / 2)} {mat.gamma_pp / (m / 2)} {mat.mu_pp} 1"
    wall = f"{mat.k_n} 0.0 {mat.eta_n / m} {mat.gamma_pw / m} {mat.mu_pw} 1"
    return pair, wall


def write_data(path: Path, x, radius, v, mass, lo, hi):
    dens = mass / (math.pi / 6 * (2 * radius) ** 3)
    with open(path, "w") as f:
        f.write(f"ssf_taichi bed\n\n{len(x)} atoms\n1 atom types\n\n")
        for k, ax in enumerate("xyz"):
            f.write(f"{lo[k]:.17g} {hi[k]:.17g} {ax}lo {ax}hi\n")
        f.write("\nAtoms # sphere\n\n")
        for i in range(len(x)):
            f.write(f"{i + 1} 1 {2 * radius[i]:.17g} {dens[i]:.17g} "
                    + " ".join(f"{c:.17g}" for c in x[i]) + "\n")
        f.write("\nVelocities\n\n")
        for i in range(len(x)):
            f.write(f"{i + 1} {v[i, 0]:.17g} {v[i, 1]:.17g} {v[i, 2]:.17g} 0 0 0\n")


def lammps_input(data: str, dt: float, m: float, d: float, walls: str, runs: list, tail: str) -> str:
    pair, wall = lammps_coeffs(m)
    s = f"""units si
dimension 3
atom_style sphere
atom_modify map array
boundary f f f
comm_modify vel yes
read_data {data}
pair_style gran/hooke {pair}
pair_coeff * *
neighbor {0.2 * d:.17g} bin
neigh_modify delay 0 every 1 check yes
timestep {dt:.17g}
fix int all nve
balance 1.0 shift xyz 10 1.0
"""
    s += walls.replace("WALL", wall)
    s += "compute ke all ke\nvariable zm equal xcm(all,z)\n"
    s += "thermo_style custom step atoms c_ke v_zm\nthermo_modify norm no format float %.12g\n"
    for n in runs:
        s += f"thermo {n}\nrun {n}\n"
    return s + tail


def run_lammps(lmp: str, cores: int, inp: Path, log: Path) -> str:
    mpi = shutil.which("mpirun")
    cmd = [lmp, "-in", inp.name, "-log", log.name, "-screen", "none", "-nocite"]
    if mpi:
        extra = ["--allow-run-as-root"] if os.geteuid() == 0 else []
        cmd = [mpi, *extra, "--oversubscribe", "-np", str(cores)] + cmd
    elif cores > 1:
        raise RuntimeError("mpirun not found")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run(cmd, cwd=inp.parent, env=env, capture_output=True, text=True)
    text = log.read_text() if log.exists() else ""
    if res.returncode != 0 or "ERROR" in text:
        raise RuntimeError(f"LAMMPS failed ({' '.join(cmd)}):\n{res.stdout[-2000:]}{res.stderr[-2000:]}"
                           f"{text[-2000:]}")
    return text


def loop_time(log: str):
    m = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", log)
    return float(m[-1][0])


def last_thermo(log: str):
    """Last thermo row (step atoms ke zm) of the log."""
    rows = re.findall(r"^\s*(\d+)\s+(\d+)\s+(\S+)\s+(\S+)\s*$", log, re.M)
    return [float(c) for c in rows[-1]]


def restitution_lammps(lmp: str, work: Path, dt: float, m: float, d: float, steps: int) -> float:
    x = np.array([[-0.5 * d - 0.005 * d, 0, 0], [0.5 * d + 0.005 * d, 0, 0]])
    v = np.array([[APPROACH / 2, 0, 0], [-APPROACH / 2, 0, 0]])
    write_data(work / "pair.data", x, np.full(2, d / 2), v, np.full(2, m), (-5 * d,) * 3, (5 * d,) * 3)
    tail = 'print "PAIRV $(vx[1]) $(vx[2])"\n'
    (work / "in.pair").write_text(lammps_input("pair.data", dt, m, d, "", [steps], tail))
    log = run_lammps(lmp, 1, work / "in.pair", work / "log.pair")
    v1, v2 = map(float, re.search(r"^PAIRV (\S+) (\S+)", log, re.M).groups())
    return (v2 - v1) / APPROACH


# -- driver ---------------------------------------------------------------------------------
def ours_label(precision: str, precisions) -> str:
    """Our code's label in the table: 'ssf_taichi', or 'ssf_taichi f32' when several precisions run."""
    return "ssf_taichi" if len(precisions) == 1 else f"ssf_taichi {precision}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=36000, help="grains in the bed")
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per measurement")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--precision", nargs="+", default=["f64"], choices=("f64", "f32"),
                    help="our precision(s); with two, both are timed in the same alternation")
    ap.add_argument("--cores", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--kernel", default="auto", choices=("auto",) + KERNELS,
                    help="our step kernel (auto: the engine's choice for the size and cores)")
    ap.add_argument("--lmp", help="LAMMPS binary (default: lmp, lmp_serial or lmp_mpi on PATH)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    ap.add_argument("--keep", help="keep inputs and logs in this folder (default: a temp dir)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(json.loads(Path(a.worker).read_text()))))
        return
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="peer_lammps_"))
    work.mkdir(parents=True, exist_ok=True)
    work = work.resolve()
    if not a.keep:
        atexit.register(shutil.rmtree, work, True)
    lmp = lmp_binary(a.lmp)
    a.precision = list(dict.fromkeys(a.precision))     # each precision once; the order of repeats rotates

    bed = run_worker(dict(mode="bed", n=a.n, precision="f64", cores=max(a.cores),
                          out=str(work / "bed.npz")), work)
    n, width, dt, m, d = bed["n"], bed["width"], bed["dt"], bed["mass"], WHEAT.d_p
    assert abs(dt - time_step_limits(WHEAT)["dt_default"]) < 1e-12 * dt
    b = np.load(work / "bed.npz")
    x = np.stack([b["x"], b["y"], b["z"]], 1)
    v = np.stack([b["vx"], b["vy"], b["vz"]], 1)
    print(f"bed: N={n} width={width:.4g} m height={x[:, 2].max():.4g} m dt={dt:.4g} s "
          f"steps={a.steps} (+{WARM_STEPS} warm-up) precision={' '.join(a.precision)} work={work}")
    if lmp:
        lo = (-width / 2 - d, -width / 2 - d, -d)
        hi = (width / 2 + d, width / 2 + d, x[:, 2].max() + 5 * d)
        write_data(work / "bed.data", x, b["radius"], v, np.full(n, m), lo, hi)
        walls = (f"fix floor all wall/gran hooke WALL zplane 0.0 NULL\n"
                 f"fix sx all wall/gran hooke WALL xplane {-width / 2:.17g} {width / 2:.17g}\n"
                 f"fix sy all wall/gran hooke WALL yplane {-width / 2:.17g} {width / 2:.17g}\n"
                 f"fix grav all gravity {G} vector 0 0 -1\n")
        tail = "write_dump all custom final.dump id x y z modify sort id\n"
        (work / "in.bed").write_text(lammps_input("bed.data", dt, m, d, walls, [WARM_STEPS, a.steps], tail))
    else:
        print("LAMMPS skipped: lmp not found (apt-get install lammps)")

    rows, sanity = [], {}
    for cores in a.cores:
        for r in range(a.repeats):
            if lmp:
                log = run_lammps(lmp, cores, work / "in.bed", work / f"log.bed.np{cores}.r{r}")
                sec = loop_time(log)
                _, atoms, ke, zm = last_thermo(log)
                rows.append(dict(code="LAMMPS", cores=cores, repeat=r, seconds=sec,
                                 particle_steps_per_s=n * a.steps / sec))
                if r == 0:
                    xl = np.loadtxt(work / "final.dump", skiprows=9)[:, 1:4]
                    sanity[("LAMMPS", cores)] = dict(zmean=zm, ke=ke, atoms=int(atoms), x=xl)
            for prec in a.precision[r % len(a.precision):] + a.precision[:r % len(a.precision)]:
                res = run_worker(dict(mode="time", bed=str(work / "bed.npz"), width=width, dt=dt,
                                      steps=a.steps, precision=prec, cores=cores, kernel=a.kernel,
                                      final=str(work / "ours_final.npy")), work)
                code = ours_label(prec, a.precision)
                rows.append(dict(code=code, precision=prec, cores=cores, repeat=r, seconds=res["seconds"],
                                 particle_steps_per_s=n * a.steps / res["seconds"], kernel=res["kernel"]))
                if r == 0:
                    sanity[(code, cores)] = dict(zmean=res["zmean"], ke=res["ke"], atoms=n,
                                                 x=np.load(work / "ours_final.npy"))

    codes = ["LAMMPS"] + [ours_label(p, a.precision) for p in a.precision]
    print(f"\n{'code':<15} {'cores':>5} {'best p-steps/s':>15} {'ours/LAMMPS':>12}   all repeats")
    best = {}
    for cores in a.cores:
        for code in codes:
            rs = [r for r in rows if r["code"] == code and r["cores"] == cores]
            if not rs:
                continue
            best[(code, cores)] = max(r["particle_steps_per_s"] for r in rs)
            ratio = (f"{best[(code, cores)] / best[('LAMMPS', cores)]:.3g}"
                     if code != "LAMMPS" and ("LAMMPS", cores) in best else "")
            kernel = f"  ({rs[0]['kernel']} kernel)" if code != "LAMMPS" else ""
            print(f"{code:<15} {cores:>5} {best[(code, cores)]:>15.4g} {ratio:>12}   "
                  + " ".join(f"{r['particle_steps_per_s']:.4g}" for r in rs) + kernel)
    print("\nsanity after the same steps (mean height m, kinetic energy J, grain positions):")
    for cores in a.cores:
        for code in codes:
            s = sanity.get((code, cores))
            if s:
                extra = ""
                if code != "LAMMPS" and ("LAMMPS", cores) in sanity:
                    dx = np.linalg.norm(s["x"] - sanity[("LAMMPS", cores)]["x"], axis=1) / d
                    extra = f"  |x_ours - x_LAMMPS|/d: rms {np.sqrt((dx ** 2).mean()):.3g} max {dx.max():.3g}"
                print(f"  {code:<15} np={cores}: z_mean {s['zmean']:.6g}  KE {s['ke']:.4g}  "
                      f"grains {s['atoms']}{extra}")
    z0 = x[:, 2].mean()
    print(f"  initial z_mean {z0:.6g}")

    # restitution cross-check
    t_n = math.pi / math.sqrt(WHEAT.k_n / (m / 2) - (WHEAT.eta_n / m) ** 2)
    pair_steps = int(math.ceil((0.01 * d / APPROACH + 2 * t_n) / dt))
    e_ours = run_worker(dict(mode="restitution", precision=a.precision[0], cores=1, dt=dt,
                             pair_steps=pair_steps), work)
    e_lmp = restitution_lammps(lmp, work, dt, m, d, pair_steps) if lmp else None
    e_an = restitution(WHEAT.k_n, WHEAT.eta_n, m / 2)
    print(f"\nrestitution ({a.precision[0]}), head-on pair at {APPROACH} m/s, dt={dt:.4g} s: analytic {e_an:.5f}  "
          f"LAMMPS {'skipped' if e_lmp is None else f'{e_lmp:.5f}'}  ours(predicted, default) "
          f"{e_ours['predicted']:.5f}  ours(lagged) {e_ours['lagged']:.5f}")
    print("\n" + MODEL_NOTES)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(n=n, steps=a.steps, dt=dt, precision=a.precision, rows=rows,
                           best={f"{c}/np{k}": v for (c, k), v in best.items()},
                           sanity={f"{c}/np{k}": {q: s[q] for q in ("zmean", "ke", "atoms")}
                                   for (c, k), s in sanity.items()},
                           restitution=dict(analytic=e_an, lammps=e_lmp, precision=a.precision[0], **e_ours)),
                      f, indent=2)


if __name__ == "__main__":
    main()
