"""Flowing-layer read-out (ssf_taichi/analysis/flowing_layer.py) on synthetic drum frames:
a bed turning as a solid body has no flowing layer and turns with the wall; grains carried
back against the rotation enter the layer once per pass; a bed slipping along the wall reads
its own rate."""
import numpy as np
import pytest

from ssf_taichi.analysis.flowing_layer import FlowingLayer

R, OMEGA, DT, BAND = 0.15, 0.0524, 1.2, 0.01      # 0.5 rpm, frames every 0.01 rotation


def _frames(rates, n=100, seed=1):
    """Frames of n grains; grain i turns at rates[k][i] x OMEGA during interval k."""
    rng = np.random.default_rng(seed)
    r = R * (0.2 + 0.79 * np.sqrt(rng.random(n)))
    a = rng.random(n) * 2 * np.pi
    out = [np.stack([r * np.cos(a), r * np.sin(a)], 1)]
    for q in rates:
        a = a + np.asarray(q) * OMEGA * DT
        out.append(np.stack([r * np.cos(a), r * np.sin(a)], 1))
    return out, r


def _read(frames, omega=OMEGA):
    fl = FlowingLayer(omega, R, BAND)
    for k, x in enumerate(frames):
        fl.add(k * DT, x)
    return fl.result()


def test_solid_body_rotation_has_no_flowing_layer_and_turns_with_the_wall():
    frames, _r = _frames([np.ones(100)] * 20)
    res = _read(frames)
    assert res["flowing_fraction"] == 0.0 and res["core_fraction"] == 1.0 and res["passes_per_rotation"] == 0.0
    assert res["wall_rate"] == pytest.approx(1.0)
    assert res["intervals"] == 20 and res["rotations"] == pytest.approx(OMEGA * 20 * DT / (2 * np.pi))
    back = _read(frames, -OMEGA)          # read as turning the other way: every grain flows back
    assert back["flowing_fraction"] == 1.0 and back["passes_per_rotation"] == pytest.approx(1 / back["rotations"])


def test_grains_carried_back_enter_once_per_pass_and_the_wall_slip_is_read():
    rates = []
    for k in range(20):
        q = np.full(100, 0.7)              # the bed slips: it turns at 0.7 of the drum's rate
        if k in (3, 4, 5, 8):              # two passes of grains 0-9 down the slope
            q[:10] = -1.0
        if k in (4, 6):                    # grains 10-19 slow down but never turn back
            q[10:20] = -0.3
        rates.append(q)
    frames, r = _frames(rates)
    res = _read(frames)
    assert res["flowing_fraction"] == pytest.approx(10 / 100 * 4 / 20)
    assert res["core_fraction"] == pytest.approx(0.9)
    assert res["passes_per_rotation"] == pytest.approx((10 * 2 / 100) / res["rotations"])
    assert (r > R - BAND).sum() >= 3 and res["wall_rate"] == pytest.approx(0.7)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="omega"):
        FlowingLayer(0.0, R, BAND)
    with pytest.raises(ValueError, match="wall_band_m"):
        FlowingLayer(OMEGA, R, R)
    fl = FlowingLayer(OMEGA, R, BAND)
    fl.add(1.0, np.ones((3, 2)))
    with pytest.raises(ValueError, match="increasing time"):
        fl.add(1.0, np.ones((3, 2)))
