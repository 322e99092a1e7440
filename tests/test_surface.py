"""Dynamic surface angle of a 2D drum bed (ssf_taichi.analysis.surface) on synthetic beds of
known angle: a hexagonal disc packing inside a drum of radius R, cut by a line at a given angle."""
import math

import numpy as np
import pytest

from ssf_taichi.analysis import surface_angle, surface_points

R, D_P = 0.15, 4.9e-3


def bed(angle_deg, depth=0.06, rng=None):
    """Grain centres of a hexagonal packing (spacing d) inside the circle of radius R - d/2,
    below the line z = tan(angle) x - (R - depth) through the drum (angle > 0: rising to +x)."""
    s = D_P
    xs, zs = np.meshgrid(np.arange(-R, R, s), np.arange(-R, R, s * math.sqrt(3) / 2))
    xs = xs + (np.arange(xs.shape[0])[:, None] % 2) * s / 2
    x = np.column_stack([xs.ravel(), zs.ravel()])
    keep = (np.hypot(x[:, 0], x[:, 1]) < R - s / 2)
    keep &= x[:, 1] + D_P / 2 <= math.tan(math.radians(angle_deg)) * x[:, 0] - (R - depth)
    x = x[keep]
    if rng is not None:
        x = x + rng.uniform(-0.05, 0.05, x.shape) * D_P
    return x


@pytest.mark.parametrize("angle", [0.0, 20.0, 37.0, 50.0])
def test_angle_of_a_cut_packing(angle):
    """The line fitted through the column tops has the angle of the cut within 1 degree (the
    packing's tops lie within one row spacing under the cut line)."""
    x = bed(angle, rng=np.random.default_rng(1))
    got = surface_angle(x, D_P / 2)
    assert got == pytest.approx(angle, abs=1.0)


def test_sign_follows_the_sense_of_rotation_and_mirror():
    """A mirrored bed (surface rising to -x) gives the negative angle; for a drum turning
    clockwise (omega_sign -1) that is the positive angle of its rolling bed."""
    x = bed(30.0)
    xm = x * np.array([-1.0, 1.0])
    assert surface_angle(xm, D_P / 2) == pytest.approx(-surface_angle(x, D_P / 2), abs=1e-9)
    assert surface_angle(xm, D_P / 2, omega_sign=-1.0) == pytest.approx(30.0, abs=1.0)
    assert surface_angle(x, D_P / 2) == pytest.approx(30.0, abs=1.0)


def test_grains_in_flight_or_on_a_baffle_do_not_count():
    """Grains separated from the bed by more than two diameters (saltating, or lifted by a
    baffle) leave the surface and its angle unchanged; a grain resting on the surface does not."""
    x = bed(30.0)
    c0, h0 = surface_points(x, D_P / 2)
    flying = np.array([[0.0, 0.05], [0.02, 0.08], [-0.03, 0.0]])
    c1, h1 = surface_points(np.vstack([x, flying]), D_P / 2)
    # the columns shift slightly (the extent is a percentile of all grains), the surface does not
    np.testing.assert_allclose(h1, np.interp(c1, c0, h0), rtol=0, atol=1.5 * D_P)
    assert h1.max() < (x[:, 1].max() + D_P)
    assert surface_angle(np.vstack([x, flying]), D_P / 2) == pytest.approx(surface_angle(x, D_P / 2), abs=0.5)
    # a grain on top of the surface column at the centre raises that column by about d
    k = np.argmin(np.abs(c0))
    top = x[np.abs(x[:, 0] - c0[k]) < D_P][:, 1].max()
    c2, h2 = surface_points(np.vstack([x, [[c0[k], top + D_P]]]), D_P / 2)
    assert h2[k] > h0[k] + 0.5 * D_P


def test_too_few_columns_and_bad_input():
    assert math.isnan(surface_angle(np.array([[0.0, 0.0], [0.001, 0.0]]), D_P / 2))
    with pytest.raises(ValueError, match="shape"):
        surface_points(np.zeros((4, 3)), D_P / 2)
    with pytest.raises(ValueError, match="core"):
        surface_points(np.zeros((4, 2)), D_P / 2, core=0.0)
