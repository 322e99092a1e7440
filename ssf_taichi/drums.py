"""Builders shared by the drum scenes: settled, coloured drum models in 2D and 3D.

Contract: `drum2d_model(...)` and `drum3d_model(...)` return (Model, info) for a drum of
diameter D (m) filled with n grains, settled at rest (cached) and coloured in two halves, then
set turning at omega (rad/s). Baffles are geometry particles rotating with the mantle. In 3D
the drum axis is y; an inclined drum (ch. 3) is modelled in the drum frame by tilting gravity
by `incline_rad` about x, so the mantle and end plates stay axis-aligned (docs/model.md
sections 2.3-2.4). Grain counts: `particle_count_2d`, `fill_count_2d`, `fill_count_3d`
(docs/model.md section 2.5).
"""
from __future__ import annotations

import math

import numpy as np

from . import baffles, fill
from .constants import GRAVITY, PACKING_2D, PACKING_3D, thesis_n_drum2d
from .errors import SSFInputError
from .model import ModelBuilder
from .settle import layer_tags, settle
from .walls import DrumMantle, Plane, Rotation


def fill_count_2d(D: float, eps: float, d: float, packing: float = PACKING_2D) -> int:
    """Grains (discs of diameter d) filling a fraction eps of a 2D drum of diameter D at the
    area packing fraction `packing` (docs/model.md section 2.5: 0.82, a random close packing of
    discs; it gives 1014 grains at D = 0.3 m, eps = 0.33, where the thesis used 1137)."""
    area = eps * math.pi * (D / 2) ** 2
    return int(round(packing * area / (math.pi * d * d / 4)))


def fill_count_3d(D: float, L: float, eps: float, d: float, packing: float = PACKING_3D) -> int:
    """Grains (spheres of diameter d) filling a fraction eps of a 3D drum of diameter D and
    length L at the volume packing fraction `packing` (docs/model.md section 2.5: 0.6; it gives
    34424 grains for the thesis' drum, D 0.3 m, L 0.2 m, eps 0.25, where the thesis used 36000)."""
    return int(round(packing * eps * math.pi * (D / 2) ** 2 * L / (math.pi * d ** 3 / 6)))


def particle_count_2d(D: float, eps: float, d: float) -> int:
    """The thesis' count for a listed 2D drum (D m, fill eps), else `fill_count_2d`
    (docs/model.md section 2.5)."""
    return thesis_n_drum2d(D, eps) or fill_count_2d(D, eps, d)


def _builder(dim, material, omega, R, geom, incline_rad=0.0, L=None, end_plate_mu=None):
    b = ModelBuilder(dim, material)
    if dim == 3 and incline_rad:
        b.gravity = (0.0, -GRAVITY * math.sin(incline_rad), -GRAVITY * math.cos(incline_rad))
    center = (0.0,) * dim
    rot = Rotation(center=center, omega=omega, axis=(0.0, 1.0, 0.0))
    b.add_wall(DrumMantle(R, rot))
    if dim == 3:
        b.add_wall(Plane((0.0, -L / 2, 0.0), (0.0, 1.0, 0.0), rotation=rot, name="end_plate_front",
                         mu=end_plate_mu))
        b.add_wall(Plane((0.0, L / 2, 0.0), (0.0, -1.0, 0.0), rotation=rot, name="end_plate_back",
                         mu=end_plate_mu))
    if len(geom):
        b.add_geometry(geom, motion=b.add_motion(rot), tag=-1)
    return b


def _box(dim, R, L):
    if dim == 2:
        return (-R, -R), (R, R)
    return (-R, -L / 2, -R), (R, L / 2, R)


def drum_model(dim: int, material, D: float, n: int, omega: float, baffle: str = "none",
               baffle_height: float = 0.0, n_baffles: int = 4, L: float | None = None,
               incline_deg: float = 0.0, colouring: str = "layers", seed: int = 0,
               settle_time_s: float = 1.0, cache_dir=None, log=print, dt=None,
               init_file: str | None = None, unsafe: bool = False, initial: dict | None = None,
               baffle_spacing: float = 0.5, end_plate_mu: float | None = None,
               fill_pattern: str = "lattice", baffle_twist: float = math.pi / 2):
    """Builder of a settled, coloured drum (see module docstring); `init_file` (CSV/NPZ with
    positions in the drum frame) or `initial` (dict x[, v] from our own run, e.g.
    settle.premix) replaces the fill-and-settle procedure; `baffle_spacing`: distance of
    neighbouring baffle particles in grain diameters (baffles.py). 3D only: `end_plate_mu`,
    the end plates' Coulomb coefficient (None: mu_pw), while the bed settles and while it
    turns; `fill_pattern`, where the grains fall from: 'lattice' (fill.cubic_in_cylinder) or
    'random' (fill.random_in_cylinder); ignored with `init_file` or `initial`; `baffle_twist`
    (rad), the angle each curved baffle turns over the drum length (baffles.curved_3d)."""
    if fill_pattern not in ("lattice", "random"):
        raise SSFInputError(f"fill_pattern must be one of lattice, random; got {fill_pattern!r}")
    R = D / 2
    d = material.d_p
    rng = np.random.default_rng(seed)
    inc = math.radians(incline_deg)
    if dim == 2:
        geom = baffles.straight_2d(R, n_baffles, baffle_height, d, baffle_spacing) if baffle != "none" else np.zeros((0, 2))
    elif baffle == "straight":
        geom = baffles.straight_3d(R, L, n_baffles, baffle_height, d, baffle_spacing)
    elif baffle == "curved":
        geom = baffles.curved_3d(R, L, n_baffles, baffle_height, d, twist=baffle_twist,
                                 spacing=baffle_spacing)
    else:
        geom = np.zeros((0, 3))
    gr = np.full(len(geom), 0.5 * d)
    lo, hi = _box(dim, R, L)
    radius = v = file_tag = None
    if init_file:
        data = fill.load_particle_file(init_file, dim)
        x, radius, v, file_tag = data["x"], data["radius"], data["v"], data["tag"]
    elif initial is not None:
        x, v = np.asarray(initial["x"], float), initial.get("v")
    else:
        if dim == 2:
            x0 = fill.hex_in_circle(R, n, d, rng=rng, exclude=(geom, gr))
        else:
            place = fill.cubic_in_cylinder if fill_pattern == "lattice" else fill.random_in_cylinder
            x0 = place(R, L, n, d, rng=rng, exclude=(geom, gr))
        # settle at rest (rotation off: cheaper and what the thesis does before turning)
        still = _builder(dim, material.with_(rotation=False), 0.0, R, geom, inc, L, end_plate_mu)
        still.add_grains(x0)
        x = settle(still.finalize(lo, hi), max_time_s=settle_time_s, cache_dir=cache_dir, log=log, dt=dt,
                   unsafe=unsafe)
    if file_tag is not None and colouring == "both":
        raise SSFInputError("colouring = 'both' computes the tags from the positions (bit 0 the axial "
                            "half, bit 1 the layer); init_file has its own tag column (tags 0 and 1). "
                            "Allowed: an init_file without tags, or colouring = halves or layers")
    if file_tag is not None:
        tag = file_tag
    elif colouring == "layers":
        tag = layer_tags(x, axis=-1)
    elif colouring == "halves":
        tag = (x[:, 1] > 0).astype(np.int32)
    elif colouring == "both" and dim == 3:
        # bit 0: the axial half (y > 0), bit 1: the horizontal layer (upper half of the grains)
        tag = ((x[:, 1] > 0) + 2 * layer_tags(x, axis=-1)).astype(np.int32)
    else:
        raise ValueError(f"colouring must be layers or halves (or both, in 3D); got {colouring!r}")
    b = _builder(dim, material, omega, R, geom, inc, L, end_plate_mu)
    b.add_grains(x, v=v, radius=radius, tag=tag)
    b.info["settled"] = not init_file   # our own settled or premixed bed
    b.info.update(n_geometry=len(geom))
    return b, (lo, hi)
