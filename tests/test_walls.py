"""Walls and prescribed-motion geometry particles (docs/model.md sections 2.1 and 2.3, thesis
Eq. 3.3-3.4).

- `DrumMantle.query` (2D and 3D, tilted axis, both senses of rotation): gap, inward normal,
  and the wall velocity at the foot point equal to omega x r, of magnitude |omega| R, tangent
  to the mantle, and consistent with `Rotation.rotate_np` (finite difference) and
  `Rotation.velocity_np`; `gap_np` agrees with the kernel.
- `Plane` with a rotation (drum end plate): velocity omega x r at the foot point, in the plate;
  without rotation zero.
- Geometry particles (drum baffles) after k steps sit at `Rotation.rotate_np(ref, t)` and move
  with velocity = prescribed displacement / dt.
- `ModelBuilder.finalize` refuses grains beyond a wall.
"""
import math

import numpy as np
import pytest
import taichi as ti

from ssf_taichi import baffles
from ssf_taichi.errors import SSFInputError
from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.walls import DrumMantle, Plane, Rotation

pytestmark = pytest.mark.usefixtures("ti_cpu")

R = 0.15


@ti.kernel
def _query(wall: ti.template(), xs: ti.types.ndarray(), t: ti.f64, out: ti.types.ndarray()):
    for i in range(xs.shape[0]):
        x = ti.Vector.zero(ti.f64, wall.dim)
        for d in ti.static(range(wall.dim)):
            x[d] = xs[i, d]
        gap, n, v = wall.query(x, t)
        out[i, 0] = gap
        for d in ti.static(range(wall.dim)):
            out[i, 1 + d] = n[d]
            out[i, 1 + wall.dim + d] = v[d]


def query(wall, xs, t=0.0):
    """(gap (N,), n (N, dim), v (N, dim)) from the wall's @ti.func query."""
    xs = np.ascontiguousarray(xs, dtype=np.float64)
    dim = xs.shape[1]
    out = np.zeros((len(xs), 1 + 2 * dim))
    _query(wall, xs, t, out)
    return out[:, 0], out[:, 1:1 + dim], out[:, 1 + dim:]


def _finite_difference_velocity(rot, x, h=1e-6):
    return (rot.rotate_np(x, h) - rot.rotate_np(x, -h)) / (2 * h)


def _points_in_drum(rot, n, rng, axial=0.0):
    dim = rot.dim
    rho = R * np.sqrt(rng.uniform(0.05, 0.99, n))
    th = rng.uniform(0, 2 * np.pi, n)
    c = np.asarray(rot.center)
    if dim == 2:
        return c + np.stack([rho * np.cos(th), rho * np.sin(th)], 1)
    a = np.asarray(rot.axis) / np.linalg.norm(rot.axis)
    e1 = np.cross(a, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    s = rng.uniform(-axial, axial, n)
    return c + np.outer(rho * np.cos(th), e1) + np.outer(rho * np.sin(th), e2) + np.outer(s, a)


@pytest.mark.parametrize("omega", [0.7, -0.4])
@pytest.mark.parametrize("dim", [2, 3])
def test_drum_mantle_velocity_is_omega_cross_r(dim, omega):
    rng = np.random.default_rng(3)
    if dim == 2:
        rot = Rotation(center=(0.02, -0.01), omega=omega)
    else:
        rot = Rotation(center=(0.01, 0.02, -0.03), omega=omega, axis=(0.2, 1.0, 0.1))
    wall = DrumMantle(R, rot)
    x = _points_in_drum(rot, 40, rng, axial=0.1)
    gap, n, v = query(wall, x, t=1.3)

    c = np.asarray(rot.center)
    a = np.asarray(rot.axis) / np.linalg.norm(rot.axis) if dim == 3 else None
    r = x - c
    if dim == 3:
        r = r - np.outer(r @ a, a)
    rho = np.linalg.norm(r, axis=1)
    np.testing.assert_allclose(gap, R - rho, atol=1e-14)
    np.testing.assert_allclose(gap, wall.gap_np(x), atol=1e-14)
    np.testing.assert_allclose(n, -r / rho[:, None], atol=1e-13)
    foot = x - gap[:, None] * n
    # foot point on the mantle; velocity omega x (foot - c), |v| = |omega| R, tangent
    if dim == 2:
        rf = foot - c
        expected = omega * np.stack([-rf[:, 1], rf[:, 0]], 1)
    else:
        expected = omega * np.cross(a, foot - c)
    np.testing.assert_allclose(v, expected, atol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), abs(omega) * R, rtol=1e-12)
    np.testing.assert_allclose(np.sum(v * n, axis=1), 0.0, atol=1e-13)
    np.testing.assert_allclose(v, rot.velocity_np(foot), atol=1e-13)
    np.testing.assert_allclose(v, _finite_difference_velocity(rot, foot), atol=1e-8)
    if dim == 3:
        np.testing.assert_allclose(v @ a, 0.0, atol=1e-13)
    if dim == 2:   # sense: omega > 0 turns counter-clockwise in the (x, z) view
        bottom = np.array([[c[0], c[1] - 0.5 * R]])
        _, _, vb = query(wall, bottom)
        assert np.sign(vb[0, 0]) == np.sign(omega) and abs(vb[0, 1]) < 1e-14


def test_end_plate_velocity():
    """3D end plate y = -L/2 (normal +y) turning with the drum about y: v = omega y x r at the
    foot point, lying in the plate (v . n = 0), |v| = omega * distance from the axis."""
    L, omega = 0.2, 0.5
    rot = Rotation(center=(0.0, 0.0, 0.0), omega=omega, axis=(0.0, 1.0, 0.0))
    plate = Plane((0.0, -L / 2, 0.0), (0.0, 1.0, 0.0), rotation=rot, name="end_plate_front")
    rng = np.random.default_rng(5)
    x = np.column_stack([rng.uniform(-R, R, 20), -L / 2 + rng.uniform(0.0, 0.01, 20),
                         rng.uniform(-R, R, 20)])
    gap, n, v = query(plate, x)
    np.testing.assert_allclose(gap, x[:, 1] + L / 2, atol=1e-15)
    np.testing.assert_allclose(n, np.tile([0.0, 1.0, 0.0], (20, 1)), atol=0)
    foot = x.copy()
    foot[:, 1] = -L / 2
    np.testing.assert_allclose(v, omega * np.column_stack([foot[:, 2], np.zeros(20), -foot[:, 0]]),
                               atol=1e-14)
    np.testing.assert_allclose(v, rot.velocity_np(foot), atol=1e-14)
    np.testing.assert_allclose(v, _finite_difference_velocity(rot, foot), atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), omega * np.hypot(foot[:, 0], foot[:, 2]),
                               rtol=1e-12)
    assert np.abs(v).max() > 0.01
    # a plate at rest, and one with a zero-speed rotation, have no wall velocity
    for still in (Plane((0.0, -L / 2, 0.0), (0.0, 1.0, 0.0)),
                  Plane((0.0, -L / 2, 0.0), (0.0, 1.0, 0.0), rotation=Rotation((0.0, 0.0, 0.0)))):
        assert np.all(query(still, x)[2] == 0.0)


def test_oblique_plane_gap_and_normal_2d():
    wall = Plane((0.1, -0.2), (1.0, 1.0), name="slope")
    x = np.array([[0.1, -0.2], [0.2, -0.1], [0.0, -0.2]])
    gap, n, v = query(wall, x)
    np.testing.assert_allclose(gap, [0.0, 0.2 / math.sqrt(2), -0.1 / math.sqrt(2)], atol=1e-15)
    np.testing.assert_allclose(n, np.tile([1 / math.sqrt(2)] * 2, (3, 1)), atol=1e-15)
    np.testing.assert_allclose(gap, wall.gap_np(x), atol=1e-15)
    assert np.all(v == 0.0)


# ------------------------------------------------------------------ geometry particles

def _geometry_sim(dim, rot, ref):
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(dim, WHEAT, gravity=0.0)
    b.add_grains(np.zeros((1, dim)))                   # one grain at the centre, out of reach
    b.add_geometry(ref, motion=b.add_motion(rot), tag=-1)
    static = np.zeros((1, dim))
    static[0, -1] = -0.5 * R
    b.add_geometry(static, tag=-2)                      # no motion given: stays put
    lo, hi = np.full(dim, -R), np.full(dim, R)
    return Simulation(b.finalize(lo, hi)), np.concatenate([ref, static])


@pytest.mark.parametrize("dim", [2, 3])
def test_baffle_particles_follow_rotation(dim):
    """Baffles (4 straight plates, 2/3 R) turning at omega = 2 rad/s: after k steps the geometry
    particles sit at Rotation.rotate_np(ref, t) (to 1e-12 m) and carry velocity
    (x(t + dt) - x(t)) / dt (to 1e-9 m/s), t = k dt after check() (2D) or the last step's start
    time (k - 1) dt without it (3D); a geometry particle without motion stays put."""
    omega, k = 2.0, 150
    if dim == 2:
        rot = Rotation(center=(0.0, 0.0), omega=omega)
        ref = baffles.straight_2d(R, 4, 2 * R / 3, WHEAT.d_p)
    else:
        rot = Rotation(center=(0.0, 0.0, 0.0), omega=omega, axis=(0.0, 1.0, 0.0))
        ref = baffles.straight_3d(R, 0.02, 4, 2 * R / 3, WHEAT.d_p)
    sim, all_ref = _geometry_sim(dim, rot, ref)
    if dim == 2:
        sim.advance(k)                 # ends with check(), which puts the geometry at sim.t
        t, dt = sim.t, sim.dt
    else:                              # (skips compiling the diagnostics kernel in 3D)
        sim.advance(k, check=False)    # geometry as placed by the last step, at its start time
        t, dt = sim.t - sim.dt, sim.dt
    assert t == pytest.approx((k if dim == 2 else k - 1) * dt)
    gx = sim.state()["geom_x"]
    want = rot.rotate_np(ref, t)
    np.testing.assert_allclose(gx[:len(ref)], want, atol=1e-12)
    assert np.abs(want - ref).max() > 100 * 1e-12 and np.abs(want - ref).max() > 1e-4
    np.testing.assert_allclose(gx[len(ref):], all_ref[len(ref):], atol=0)
    gv = sim.v.to_numpy()[sim.n:sim.n + sim.ng]
    np.testing.assert_allclose(gv[:len(ref)], (rot.rotate_np(ref, t + dt) - want) / dt, atol=1e-9)
    np.testing.assert_allclose(gv[:len(ref)], rot.velocity_np(want), atol=omega ** 2 * R * dt)
    assert np.all(gv[len(ref):] == 0.0)
    # the model's own host-side positions agree
    np.testing.assert_allclose(sim.model.geometry_positions(t)[:len(ref)], want, atol=1e-15)


def test_rotation_rotate_np_tilted_axis_is_rigid():
    rot = Rotation(center=(0.1, -0.2, 0.05), omega=0.3, axis=(1.0, 2.0, 2.0))
    x = np.random.default_rng(0).normal(size=(10, 3)) * 0.1
    y = rot.rotate_np(x, 2.0)
    c, a = np.asarray(rot.center), np.array([1.0, 2.0, 2.0]) / 3
    np.testing.assert_allclose(np.linalg.norm(y - c, axis=1), np.linalg.norm(x - c, axis=1), rtol=1e-12)
    np.testing.assert_allclose((y - c) @ a, (x - c) @ a, atol=1e-14)
    np.testing.assert_allclose(rot.rotate_np(y, -2.0), x, atol=1e-14)


# ------------------------------------------------------------------ refusal at finalize

def test_grain_outside_a_wall_is_refused():
    rot = Rotation(center=(0.0, 0.0), omega=0.0)
    b = ModelBuilder(2, WHEAT)
    b.add_wall(DrumMantle(0.1, rot))
    b.add_grains([[0.0, 0.0], [0.0, -0.09], [0.075, 0.075]])   # the last at radius 0.106 m
    with pytest.raises(SSFInputError, match=r"wall 'mantle'.*particle 2") as ei:
        b.finalize()
    assert "allowed" in str(ei.value)
    # beyond the mantle's bounding box: refused too (as outside the domain box)
    b = ModelBuilder(2, WHEAT)
    b.add_wall(DrumMantle(0.1, rot))
    b.add_grains([[0.0, 0.0], [0.12, 0.0]])
    with pytest.raises(SSFInputError, match=r"particle 1"):
        b.finalize()
    # a floor: a grain below it is refused, one overlapping by 5 % of d is accepted
    d = WHEAT.d_p
    for z, ok in ((-0.01, False), (0.45 * d, True), (0.35 * d, False)):
        b = ModelBuilder(2, WHEAT)
        b.add_wall(Plane((0.0, 0.0), (0.0, 1.0), name="floor"))
        b.add_grains([[0.0, 0.5 * d + 0.01], [3 * d, z]])
        if ok:
            assert b.finalize((-0.02, -0.01), (0.02, 0.03)).n_grains == 2
        else:
            with pytest.raises(SSFInputError, match=r"wall 'floor'.*particle 1"):
                b.finalize((-0.02, -0.01), (0.02, 0.03))
