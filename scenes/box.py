"""box: grains poured into (or loaded into) a box with a floor and side walls.

The benchmark and cross-check case. Grains start on a loose lattice filling the box from the
floor up (spacing 1.04 d, small seeded jitter), fall and settle (the settled bed is cached), or
are read from `init_file` (CSV or NPZ with x, y[, z], radius and optional vx, vy[, vz]; in 2D
the second column is the vertical). Walls: floor and four (3D) or two (2D) side planes; no lid:
the grid box reaches `headroom` above the initial packing, and a grain that leaves it stops the
run with a clear error. `bond_strength` > 0 bonds the settled bed (hyphal bonds, ch. 6): a 3D
bonded bed for benchmarks and for a user's own aggregate studies.
Width 0 picks a square footprint holding about `n_particles` grains in a bed as deep as wide.
"""
import math

import numpy as np

from ssf_taichi import fill
from ssf_taichi.errors import SSFInputError
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.scene import Param, Setup
from ssf_taichi.settle import layer_tags, settle
from ssf_taichi.walls import Plane

NAME = "box"
DESCRIPTION = "Grains poured into a box (3D; 2D option): benchmark and cross-check case."
PARAMS = [
    Param("n_particles", 2000, "-", "number of grains (ignored with init_file)", lo=0, hi=5000000),
    Param("dim", 3, "-", "dimension", choices=(2, 3)),
    Param("width", 0.0, "m", "box width in x (and y in 3D); 0 = auto", lo=0.0, hi=10.0),
    Param("headroom", 0.05, "m", "space above the initial packing inside the domain", lo=0.0, hi=10.0),
    Param("init_file", "", "-", "CSV/NPZ particle file to start from instead of pouring"),
    Param("settle", True, "-", "settle the poured bed before the run starts"),
    Param("settle_time", 0.5, "s", "maximum settling time", lo=0.0, hi=20.0),
    Param("rotation", False, "-", "integrate grain spins"),
    Param("spacing", 1.04, "-", "initial lattice spacing / diameter", lo=1.0, hi=3.0),
    Param("bond_strength", 0.0, "mN", "hyphal bonds (docs/model.md section 7) within 1 mm of mean "
          "strength this (sd 10 %), created on the settled bed; 0 = no bonds", lo=0.0, hi=1e4),
]
DEFAULT_RUN = {"duration_s": 0.1}
#: small, fast variant used by the scene smoke test (tests/test_scenes.py)
SMOKE_TEST = {"set": {"n_particles": 200, "settle_time": 0.1}, "duration_s": 0.01}


def auto_width(n, d, dim, spacing):
    per_axis = n ** (1.0 / dim)
    return max(4 * d, math.ceil(per_axis) * spacing * d)


def walls(dim, width, top):
    w = []
    if dim == 2:
        w.append(Plane((0.0, 0.0), (0.0, 1.0), name="floor"))
        w.append(Plane((-width / 2, 0.0), (1.0, 0.0), name="left"))
        w.append(Plane((width / 2, 0.0), (-1.0, 0.0), name="right"))
        return w, (-width / 2, 0.0), (width / 2, top)
    w.append(Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), name="floor"))
    for ax, name in ((0, "x"), (1, "y")):
        for sgn in (-1, 1):
            p = [0.0, 0.0, 0.0]
            p[ax] = sgn * width / 2
            nrm = [0.0, 0.0, 0.0]
            nrm[ax] = -sgn
            w.append(Plane(tuple(p), tuple(nrm), name=f"side_{name}{'+' if sgn > 0 else '-'}"))
    return w, (-width / 2, -width / 2, 0.0), (width / 2, width / 2, top)


def build(p, ctx):
    dim = p["dim"]
    mat = WHEAT.with_(rotation=p["rotation"])
    d = mat.d_p
    rng = np.random.default_rng(ctx.seed)
    if p["init_file"]:
        data = fill.load_particle_file(p["init_file"], dim)
        x, radius, v = data["x"], data["radius"], data["v"]
        width = p["width"] or float(2 * np.abs(x[:, :-1]).max() + 2 * radius.max())
        top = float(x[:, -1].max() + radius.max() + p["headroom"])
    else:
        n = p["n_particles"]
        width = p["width"] or auto_width(n, d, dim, p["spacing"])
        cols = max(1, int((width - 0.0) / (p["spacing"] * d)))
        layers = math.ceil(n / cols ** (dim - 1)) if n else 1
        height = (layers + 1) * p["spacing"] * d
        lo = [-width / 2] * (dim - 1) + [0.0]
        hi = [width / 2] * (dim - 1) + [height]
        x = fill.lattice_in_box(lo, hi, n, d, p["spacing"], rng=rng) if n else np.zeros((0, dim))
        radius, v = None, None
        top = height + p["headroom"]
    wl, lo, hi = walls(dim, width, top)
    if not p["init_file"] and p["settle"] and len(x):
        b0 = ModelBuilder(dim, mat.with_(rotation=False))
        for w in wl:
            b0.add_wall(w)
        b0.add_grains(x)
        x = settle(b0.finalize(lo, hi), max_time_s=p["settle_time"], log=ctx.log, dt=ctx.dt,
                   unsafe=ctx.unsafe)
    b = ModelBuilder(dim, mat)
    for w in wl:
        b.add_wall(w)
    b.add_grains(x, v=v, radius=radius, tag=layer_tags(x) if len(x) else None)
    b.info["settled"] = bool(not p["init_file"] and p["settle"])
    if p["bond_strength"] > 0:
        from ssf_taichi.modules.bonds import BondModule, BondParams
        b.add_module(BondModule(BondParams(mean_strength_N=p["bond_strength"] * 1e-3, seed=ctx.seed)))
    try:
        model = b.finalize(lo, hi)
    except SSFInputError as e:
        raise SSFInputError(f"{e} (box width {width:.4g} m)") from None
    if dim == 2:
        view = View(2, lo, hi, width_px=480)
        project = overlay = None
        overlay = [("rect", lo[0], lo[1], hi[0], hi[1])]
    else:
        view = View(3, lo, hi, width_px=480, mode="spheres")
        project, overlay = None, [("rect", lo[0], lo[2], hi[0], hi[2])]
    return Setup(model=model, view=view, omega=None, analysis={}, project=project, overlay=overlay,
                 parameters_si={"width_m": width, "n_particles": model.n_grains, "dim": dim})
