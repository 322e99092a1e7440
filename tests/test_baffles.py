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


def test_drum2d_baffle_spacing_sets_the_plate_roughness(ti_cpu):
    """The scene's baffle_spacing reaches the plates: neighbours along a plate sit that many
    grain diameters apart, over the same extent (a rougher plate, not a shorter one)."""
    from ssf_taichi.scene import Context, load_scene, resolve_params
    scene = load_scene("drum2d")
    out = {}
    for sp in (0.25, 1.0):
        p = resolve_params(scene, {"n_particles": 60, "diameter": 0.15, "baffles": "small",
                                   "baffle_length": 0.03, "settle_time": 0.05, "baffle_spacing": sp})
        g = np.asarray(scene.build(p, Context(log=lambda s: None)).model.geom_ref)
        plate = g[np.isclose(g[:, 0], 0.0, atol=1e-9) & (g[:, 1] > 0)]
        out[sp] = np.sort(plate[:, 1])
    d = 4.9e-3
    assert np.diff(out[1.0]).max() <= 1.0 * d + 1e-12 and np.diff(out[1.0]).min() > 0.75 * d
    assert np.diff(out[0.25]).max() <= 0.25 * d + 1e-12
    assert np.isclose(out[0.25].max(), out[1.0].max()) and np.isclose(out[0.25].min(), out[1.0].min())
