"""Baffle geometry-particle arrays (ssf_taichi/baffles.py): shape, extent and smoothness."""
import numpy as np

from ssf_taichi import baffles

R, L, D_P = 0.15, 0.2, 4.9e-3


def _polar(x):
    return np.hypot(x[:, 0], x[:, 2]), np.arctan2(x[:, 2], x[:, 0])


def test_straight_2d_four_plates_reach_inwards():
    x = baffles.straight_2d(R, 4, 0.10, D_P)
    rho = np.hypot(x[:, 0], x[:, 1])
    assert np.isclose(rho.max(), R - D_P / 2) and np.isclose(rho.min(), R - 0.10 + D_P / 2)
    ang = np.round(np.degrees(np.arctan2(x[:, 1], x[:, 0]))) % 360
    assert sorted(set(ang)) == [0.0, 90.0, 180.0, 270.0]
    # neighbours along a plate closer than half a diameter: a smooth surface for grains
    plate = x[np.isclose(ang, 90)]
    gaps = np.diff(np.sort(plate[:, 1]))
    assert gaps.max() <= 0.5 * D_P + 1e-12


def test_straight_3d_plates_span_the_drum_length():
    x = baffles.straight_3d(R, L, 4, 2 * R / 3, D_P)
    rho, _ = _polar(x)
    assert np.isclose(x[:, 1].min(), -L / 2 + D_P / 2) and np.isclose(x[:, 1].max(), L / 2 - D_P / 2)
    assert rho.min() >= R - 2 * R / 3 + D_P / 2 - 1e-12 and rho.max() <= R - D_P / 2 + 1e-12


def test_curved_3d_turns_a_quarter_turn_over_the_length():
    x = baffles.curved_3d(R, L, 1, 2 * R / 3, D_P, twist=np.pi / 2)
    _, th = _polar(x)
    front = np.isclose(x[:, 1], x[:, 1].min())
    back = np.isclose(x[:, 1], x[:, 1].max())
    turn = np.unwrap([th[front].mean(), th[back].mean()])
    expected = np.pi / 2 * (x[:, 1].max() - x[:, 1].min()) / L
    assert np.isclose(turn[1] - turn[0], expected, rtol=1e-6)
    # consecutive points along the helix at the mantle stay closer than half a diameter
    outer = x[np.isclose(_polar(x)[0], R - D_P / 2)]
    outer = outer[np.argsort(outer[:, 1])]
    assert np.linalg.norm(np.diff(outer, axis=0), axis=1).max() <= 0.5 * D_P + 1e-9
