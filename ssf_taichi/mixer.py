"""Conical helical-blade mixer of thesis ch. 4 (docs/model.md section 9): vessel, blade, axis and
arms, and the filled, settled model.

Contract:
  `blade_height(beta)` (m) and `cone_radius(z)` (m): Eq. 4.3 and the r(beta) of Eq. 4.4.
  `blade_points(width, d_b, spacing)`: reference positions (M, 3) m at t = 0 of the helical
      ribbon (Eq. 4.3-4.4): for beta in [0, 3.5 pi] the blade spans radially from the cone
      radius r(beta) inwards by `width`, one particle thick; particles of diameter d_b sit at
      most `spacing` (m) apart along the outer edge and across the width. `check_sheet(d_b,
      spacing, d_grain)` refuses a sheet whose holes let a grain through.
  `axis_points`, `arm_points`: the vertical central axis and the three radial side arms.
  `mixer_model(...)`: a ModelBuilder with the cone mantle (Eq. 4.6), bottom and top plates, the
      blade + axis + arms as geometry particles turning with the blade (Eq. 4.5:
      x = r cos(omega t - beta), y = -r sin(omega t - beta), a rotation by -omega t about +z),
      and the grains filled on a lattice and settled (cached), coloured in two layers.
Coordinates: z up along the axis, origin at the cone's mid-height (the thesis' Fig. 4.1).
"""
from __future__ import annotations

import math

import numpy as np

from . import fill
from .errors import SSFInputError
from .model import ModelBuilder
from .motions import Rotation
from .settle import layer_tags, settle
from .walls import ConeMantle, Plane

R_MIN = 26.7e-3        # m, cone radius at the bottom
R_MAX = 106.7e-3       # m, at the top
HEIGHT = 0.200         # m, L_D
#: Eq. 4.3 coefficients a0..a3 (mm, mm/rad, mm/rad^2, mm/rad^3)
BLADE_POLY_MM = (100.35, 9.098, -0.605, 0.088)
BETA_MAX = 3.5 * math.pi
#: the side arms join the axis to the blade's inner edge at these blade angles (rad): a Decision
#: (docs/model.md section 9); the highest, at the top of the blade, lies just above the bed
ARM_BETAS = (BETA_MAX / 6, BETA_MAX / 2, BETA_MAX)
WALL_ANGLE = math.atan((R_MAX - R_MIN) / HEIGHT)      # 21.8 deg from the vertical
#: default distance between neighbouring geometry particles, m: a quarter of a 4.9 mm particle
#: (surface bumps 2 % of a grain diameter; the thesis used ~0.3 mm along the blade, 8230 particles)
SPACING = 0.25 * 4.9e-3
#: fill lattices tried in turn (site distance / grain diameter): the loosest that holds the
#: grains clear of the blade (1864 peas need a tighter one beside the 20 mm blade: 1858 sites
#: at 1.15); the bed settles from it in any case
FILL_SPACINGS = (1.15, 1.10, 1.06)


def check_sheet(d_b: float, spacing: float, d_grain: float) -> None:
    """Refuse blade/axis particles whose lattice leaves holes a grain passes through: in a
    square sheet of spacing s the hole between four particles has diameter s sqrt(2) - d_b."""
    if not (d_b > 0 and spacing > 0):
        raise SSFInputError(f"blade_particle_d = {d_b * 1e3:.3g} mm and blade_spacing = {spacing * 1e3:.3g} mm "
                            "must be > 0")
    if spacing * math.sqrt(2) - d_b >= d_grain:
        raise SSFInputError(f"blade_spacing = {spacing * 1e3:.3g} mm with blade_particle_d = {d_b * 1e3:.3g} mm "
                            f"leaves holes of {(spacing * math.sqrt(2) - d_b) * 1e3:.3g} mm in the blade, wide "
                            f"enough for a grain of {d_grain * 1e3:.3g} mm; allowed: blade_spacing < "
                            f"{(d_grain + d_b) / math.sqrt(2) * 1e3:.3g} mm")


def blade_height(beta):
    """z (m) of the blade at angle beta (rad) from its bottom end (Eq. 4.3)."""
    a0, a1, a2, a3 = BLADE_POLY_MM
    b = np.asarray(beta, float)
    return 1e-3 * (-a0 + a1 * b + a2 * b ** 2 + a3 * b ** 3)


def cone_radius(z):
    """Radius (m) of the cone wall at height z (m) (r(beta) of Eq. 4.4 with z = z(beta))."""
    return (R_MAX - R_MIN) / HEIGHT * (np.asarray(z, float) + HEIGHT / 2) + R_MIN


def _across(width, d_b, spacing):
    span = max(width - d_b, 0.0)
    n = int(math.ceil(span / (spacing) - 1e-9)) + 1 if span > 0 else 1
    return np.linspace(0.5 * d_b, 0.5 * d_b + span, n)   # inward offsets of the centres from r(beta)


def blade_points(width: float, d_b: float, spacing: float = SPACING) -> np.ndarray:
    if not width >= d_b:
        raise SSFInputError(f"blade width = {width * 1e3:.3g} mm is below one blade particle "
                            f"({d_b * 1e3:.3g} mm); allowed: width >= {d_b * 1e3:.3g} mm")
    if not spacing > 0:
        raise SSFInputError(f"blade_spacing = {spacing} m; allowed: > 0")
    # arc length of the outer edge, sampled finely, then resampled at the spacing
    b = np.linspace(0.0, BETA_MAX, 20001)
    z = blade_height(b)
    r = cone_radius(z) - 0.5 * d_b
    seg = np.sqrt(np.diff(r * np.cos(b)) ** 2 + np.diff(r * np.sin(b)) ** 2 + np.diff(z) ** 2)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n_along = int(math.ceil(s[-1] / (spacing))) + 1
    beta = np.interp(np.linspace(0.0, s[-1], n_along), s, b)
    zb = blade_height(beta)
    rb = cone_radius(zb)
    off = _across(width, d_b, spacing)
    rho = rb[:, None] - off[None, :]
    B = np.broadcast_to(beta[:, None], rho.shape)
    Z = np.broadcast_to(zb[:, None], rho.shape)
    return np.stack([rho * np.cos(B), rho * np.sin(B), Z], -1).reshape(-1, 3)


def axis_points(d_b: float, spacing: float = SPACING, z_top: float | None = None) -> np.ndarray:
    """Vertical central axis, one particle wide, from the bottom plate to z_top (m; default the
    top of the blade plus one particle)."""
    z0 = -HEIGHT / 2 + 0.5 * d_b
    z1 = float(blade_height(BETA_MAX)) + d_b if z_top is None else z_top
    z = np.linspace(z0, z1, int(math.ceil((z1 - z0) / (spacing))) + 1)
    return np.stack([np.zeros_like(z), np.zeros_like(z), z], 1)


def arm_points(width: float, d_b: float, spacing: float = SPACING, betas=ARM_BETAS) -> np.ndarray:
    """Radial arms at the blade angles `betas`: from the axis to the blade's inner edge, at the
    blade's height there."""
    out = []
    for beta in betas:
        z = float(blade_height(beta))
        r_in = float(cone_radius(z)) - width + 0.5 * d_b
        rho = np.linspace(0.5 * d_b, max(r_in, 0.5 * d_b), max(2, int(math.ceil(r_in / (spacing))) + 1))
        out.append(np.stack([rho * math.cos(beta), rho * math.sin(beta), np.full_like(rho, z)], 1))
    return np.concatenate(out)


def geometry(width: float, d_b: float, spacing: float = SPACING) -> dict:
    """Blade, axis and arm reference positions (m) and their counts."""
    blade = blade_points(width, d_b, spacing)
    ax = axis_points(d_b, spacing)
    arms = arm_points(width, d_b, spacing)
    return dict(blade=blade, axis=ax, arms=arms, all=np.concatenate([blade, ax, arms]))


def walls(rotation: Rotation | None = None):
    """Cone mantle (Eq. 4.6), bottom and top plates (normal force in z, friction in x-y)."""
    return [ConeMantle(R_MIN, R_MAX, HEIGHT, name="cone"),
            Plane((0.0, 0.0, -HEIGHT / 2), (0.0, 0.0, 1.0), name="bottom"),
            Plane((0.0, 0.0, HEIGHT / 2), (0.0, 0.0, -1.0), name="top")]


def box(d_b: float = 4.9e-3):
    """Grid box (m) enclosing the vessel and the geometry (the blade's lower end, z(0) =
    -100.35 mm, lies 0.35 mm below the bottom plate)."""
    return (-R_MAX, -R_MAX, -HEIGHT / 2 - d_b), (R_MAX, R_MAX, HEIGHT / 2)


def cell_capacity(spacing: float, d_grain: float, d_b: float = 4.9e-3) -> int:
    """Grid-cell capacity for grains plus the dense geometry sheets: a cell of edge
    h = 2.3 r_max holds up to 16 grains and (h / spacing + 1)^2 particles of a sheet, twice
    where the blade meets an arm or the axis."""
    h = 1.15 * max(d_grain, d_b)
    return 16 + 2 * int(math.ceil(h / spacing + 1)) ** 2


def geometry_capacity(spacing: float, d_grain: float, d_b: float = 4.9e-3) -> int:
    """Geometry neighbours a grain can have: the sheet particles within the list cut-off
    r_g + r_b + skin (a disc of that radius on a square lattice of `spacing`), twice where
    the blade meets an arm or the axis."""
    rc = 0.5 * (d_grain + d_b) + 0.15 * max(d_grain, d_b)
    return 2 * int(math.ceil(math.pi * (rc / spacing + 1) ** 2))


def _builder(material, omega, geom, spacing, d_b):
    b = ModelBuilder(3, material)
    for w in walls():
        b.add_wall(w)
    rot = Rotation(center=(0.0, 0.0, 0.0), omega=-omega, axis=(0.0, 0.0, 1.0))
    b.add_geometry(geom, radius=0.5 * d_b, motion=b.add_motion(rot), tag=-1)
    b.info["geometry_normal_only"] = True     # the blade only pushes (ch. 4)
    b.info["geometry_capacity"] = geometry_capacity(spacing, material.d_p, d_b)
    return b


def mixer_model(material, n: int, omega: float, width: float, d_b: float = 4.9e-3,
                spacing: float = SPACING, colouring: str = "horizontal", seed: int = 0,
                settle_time_s: float = 1.5, log=print, dt=None, unsafe: bool = False):
    """(ModelBuilder, (lo, hi), geometry dict) of the filled, settled, coloured mixer; finalize
    it with `cell_capacity=cell_capacity(spacing, material.d_p, d_b)`."""
    check_sheet(d_b, spacing, material.d_p)
    geo = geometry(width, d_b, spacing)
    gx = geo["all"]
    gr = np.full(len(gx), 0.5 * d_b)
    rng = np.random.default_rng(seed)
    for k, lattice in enumerate(FILL_SPACINGS):   # the loosest lattice that holds the fill
        try:
            x0 = fill.cubic_in_cone(R_MIN, R_MAX, HEIGHT, n, material.d_p, spacing=lattice, rng=rng,
                                    exclude=(gx, gr))
            break
        except SSFInputError:
            if k == len(FILL_SPACINGS) - 1:
                raise
    lo, hi = box(d_b)
    still = _builder(material.with_(rotation=False), 0.0, gx, spacing, d_b)
    still.add_grains(x0)
    cap = cell_capacity(spacing, material.d_p, d_b)
    x = settle(still.finalize(lo, hi, cell_capacity=cap), max_time_s=settle_time_s, log=log, dt=dt, unsafe=unsafe)
    if colouring == "horizontal":
        tag = layer_tags(x, axis=-1)
    elif colouring == "vertical":
        tag = (x[:, 0] > np.median(x[:, 0])).astype(np.int32)
    else:
        raise SSFInputError(f"colouring = {colouring!r}; allowed: horizontal, vertical")
    b = _builder(material, omega, gx, spacing, d_b)
    b.add_grains(x, tag=tag)
    b.info["settled"] = True
    return b, (lo, hi), geo
