"""Tiny scene for the sweep tests: a few 2D grains dropped onto a floor for a few steps.

`k` is the swept knob (result `k_squared` = k^2, and `drop_m` = the grains' start height, so
results vary); `fail_k` makes the run with that k fail in build (while `marker`, if given,
exists), to test that a failing run does not stop the others and is retried on a rerun.
"""
import os

import numpy as np

from ssf_taichi.errors import SimulationError
from ssf_taichi.io.render import View
from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.scene import Param, Setup
from ssf_taichi.walls import Plane

NAME = "sweep_probe"
DESCRIPTION = "a few grains falling onto a floor (sweep tests)"
PARAMS = [
    Param("k", 0, "-", "swept knob", lo=0, hi=100),
    Param("fail_k", -1, "-", "the run with this k fails", lo=-1, hi=100),
    Param("marker", "", "-", "fail only while this file exists ('' = always)"),
    Param("n", 6, "-", "grains", lo=1, hi=100),
]
DEFAULT_RUN = {"duration_s": 0.002}


def build(p, ctx):
    if p["k"] == p["fail_k"] and (not p["marker"] or os.path.exists(p["marker"])):
        raise SimulationError(f"k = {p['k']} fails on purpose")
    d = WHEAT.d_p
    rng = np.random.default_rng(ctx.seed)
    h = d * (1.0 + 0.1 * p["k"]) + 0.1 * d * rng.random()
    x = np.stack([np.arange(p["n"]) * 1.1 * d, np.full(p["n"], h)], 1)
    b = ModelBuilder(2, WHEAT)
    b.add_grains(x, tag=np.arange(p["n"]) % 2)
    b.add_wall(Plane((0.0, 0.0), (0.0, 1.0)))
    lo, hi = (-d, -d), (p["n"] * 1.1 * d + d, h + 2 * d)
    return Setup(model=b.finalize(lo, hi), view=View(2, lo, hi, width_px=64),
                 results={"k_squared": float(p["k"] ** 2), "drop_m": float(h)})
