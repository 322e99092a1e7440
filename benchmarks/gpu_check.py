"""Every GPU check in one command, for a session that is lent a GPU (a few minutes of device time).

1. Agreement, CPU serial kernel against GPU parallel kernel (which gathers reactions without
   atomics, so they differ by round-off only): the forces on 2000 overlapping grains (spin on,
   random velocities) and the positions and velocities after --agree-steps steps of the same
   grains dropped onto a floor (short: round-off grows through collisions).
2. Throughput: benchmarks/dem_throughput.py on the GPU (parallel kernel): box beds of --sizes
   grains (README target: 1e5 and 1e6), the thesis drum3d (minutes per rotation) and the mixer's
   case 1 (minutes per blade rotation), written to OUT/gpu_throughput.json.

Taichi is not installed on the device machine and it has no network: carry the wheels. Once,
here: `echo /.whl/ >> .git/info/exclude` and download taichi==1.7.4 and dill for Python 3.12
(the device tool's README shows the `pip download` line); then, as the device command:

    python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl && \\
      PYTHONPATH=/tmp/site:. TI_SKIP_VERSION_CHECK=ON python3 benchmarks/gpu_check.py --out $OUT

(carry: [".whl"]). `--arch cpu` runs the same checks on the CPU (a dry run of the script).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _bed(spacing: float = 1.15):
    """2000 grains on a jittered lattice (spacing in diameters; below 1 they overlap) above a
    floor in a box (deterministic)."""
    from ssf_taichi.material import WHEAT
    from ssf_taichi.model import ModelBuilder
    from ssf_taichi.walls import Plane
    mat = WHEAT.with_(rotation=True)
    d = 2 * mat.radius
    rng = np.random.default_rng(7)
    g = np.stack(np.meshgrid(*[np.arange(k) for k in (10, 10, 20)], indexing="ij"), -1).reshape(-1, 3)
    x = (g + 0.5) * spacing * d + rng.uniform(-0.02, 0.02, g.shape) * d
    b = ModelBuilder(3, mat)
    b.add_grains(x, v=rng.normal(0.0, 0.05, x.shape))
    lo, hi = np.zeros(3), np.array([11.5 * d, 11.5 * d, 30 * d])
    for k in range(3):
        n = np.zeros(3)
        n[k] = 1.0
        b.add_wall(Plane(tuple(lo), tuple(n), name=f"lo{k}"))
        if k < 2:
            b.add_wall(Plane(tuple(hi), tuple(-n), name=f"hi{k}"))
    return b.finalize(tuple(lo - d), tuple(hi + d))


def _run(arch: str, kernel: str, steps: int) -> dict:
    """Forces on the overlapping lattice, then `steps` steps of the loose one."""
    from ssf_taichi import runtime
    from ssf_taichi.engine import Simulation
    runtime.init(arch, "f64")
    dense = Simulation(_bed(0.99), kernel=kernel)
    f = dense.compute_forces()
    sim = Simulation(_bed(), kernel=kernel)
    sim.warmup()                         # the parallel kernel's takes one step
    t0 = time.perf_counter()
    sim.advance(steps - sim.step_count)
    dt = time.perf_counter() - t0
    st = sim.state()
    return dict(f=f["f"], x=st["x"], v=st["v"], wall_s=dt, kernel=sim.kernel, arch=runtime.current()["arch"])


def agreement(arch: str, steps: int) -> dict:
    """CPU serial against `arch` parallel: forces on an overlapping lattice (relative to the
    largest) and positions / velocities after `steps` steps of a falling one; round-off grows
    through the collisions, so the step count is kept short."""
    a = _run("cpu", "serial", steps)
    b = _run(arch, "parallel", steps)
    df = float(np.abs(a["f"] - b["f"]).max() / np.abs(a["f"]).max())
    dx = float(np.abs(a["x"] - b["x"]).max())
    dv = float(np.abs(a["v"] - b["v"]).max())
    vmax = float(np.abs(a["v"]).max())
    return dict(steps=steps, reference="cpu serial", other=f"{b['arch']} {b['kernel']}",
                force_rel_diff=df, max_dx_m=dx, max_dv_m_s=dv, max_v_m_s=vmax,
                moved_m=float(np.abs(a["x"] - _bed().x).max()),
                ok=bool(df < 1e-10 and dx < 1e-10 and dv < 1e-8 * max(vmax, 1e-12)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arch", default="cuda")
    ap.add_argument("--out", default=os.environ.get("OUT", "outputs/gpu_check"))
    ap.add_argument("--agree-steps", type=int, default=300)
    ap.add_argument("--sizes", type=int, nargs="*", default=[100000, 1000000])
    ap.add_argument("--no-throughput", action="store_true")
    ap.add_argument("--no-scenes", action="store_true", help="throughput of the box beds only (no drum3d, mixer)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = dict(agreement=agreement(a.arch, a.agree_steps))
    print("agreement:", json.dumps(res["agreement"]), flush=True)
    if not a.no_throughput:
        cmd = [sys.executable, str(HERE / "dem_throughput.py"), "--arch", a.arch, "--no-drum2d",
               "--kernels", "parallel", "--json", str(out / "gpu_throughput.json"),
               "--sizes", *map(str, a.sizes)] + ([] if a.no_scenes else ["--drum3d", "--mixer"])
        t0 = time.perf_counter()
        rc = subprocess.call(cmd, env=dict(os.environ, SSF_CACHE=os.environ.get("SSF_CACHE", "/tmp/ssf_gpu_cache")))
        res["throughput"] = dict(rc=rc, wall_s=time.perf_counter() - t0, file="gpu_throughput.json")
    (out / "gpu_check.json").write_text(json.dumps(res, indent=1))
    return 0 if res["agreement"]["ok"] and res.get("throughput", {}).get("rc", 0) == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
