"""Frames a person can read (io/render.decorate, RunAnalysis.render): header with title, time,
rotations and the main metric; a scale bar of the right length; a colour legend, or a colour bar
whose pixels follow the colour map; 3D views named; wall outlines on the box edges complete.
Checked on the rendered arrays.
"""
from __future__ import annotations

import numpy as np
import pytest

from ssf_taichi.io import render as R
from ssf_taichi.io.render import View, decorate, pad_view, render, scale_bar_px, tag_colors, view_label

WHITE = 255


def _dark(a):
    return (np.asarray(a, int).sum(axis=-1) < 3 * 128)


def _picture():
    view = View(2, (-0.1, -0.1), (0.1, 0.1), width_px=200)
    x = np.array([[-0.05, -0.05], [0.05, -0.05]])
    img = render(view, x, np.full(2, 0.02), tag_colors([0, 1]), walls=[("circle", 0.0, 0.0, 0.09)])
    return view, img


def test_header_footer_scale_bar_and_legend():
    view, img = _picture()
    H, W = img.shape[:2]
    legend = [("tag 0", tag_colors([0])[0]), ("tag 1", tag_colors([1])[0])]
    a = decorate(img, view, "drum2d test", "t = 1.00 s   0.10 rotations   entropy S = 0.500", legend=legend)
    b = decorate(img, view, "drum2d test", "t = 2.00 s   0.20 rotations   entropy S = 0.600", legend=legend)
    assert a.shape == (R.HEADER_PX + H + R.LEGEND_PX, W, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a[R.HEADER_PX:R.HEADER_PX + H], img)      # the picture is untouched
    head = a[:R.HEADER_PX]
    assert _dark(head[:17]).sum() > 60 and _dark(head[17:]).sum() > 100      # title line, status line
    assert not np.array_equal(head[17:], b[:R.HEADER_PX][17:])               # the status is drawn
    np.testing.assert_array_equal(head[:17], b[:R.HEADER_PX][:17])
    foot = a[R.HEADER_PX + H:]
    # scale bar: 5 cm at 1000 px/m = 50 px of black, the longest 1-2-5 length <= a quarter of 0.2 m
    L, n, text = scale_bar_px(view)
    assert (L, n, text) == (0.05, 50, "5 cm")
    row = foot[R.SCALE_BAR_ROWS.start + 1]
    black = np.flatnonzero(np.all(row == 0, axis=-1))
    assert black[0] == R.SCALE_BAR_X0 and np.all(np.diff(black[black < R.SCALE_BAR_X0 + n + 5]) == 1)
    assert black[black < R.SCALE_BAR_X0 + n + 5][-1] == R.SCALE_BAR_X0 + n - 1
    for _label, rgb in legend:                                               # both swatches, exact colours
        assert np.any(np.all(foot == R._to_u8(rgb), axis=-1))


@pytest.mark.parametrize("width_m, expect", [(0.2, 0.05), (0.3, 0.05), (1.0, 0.2), (0.012, 0.002), (3.0, 0.5)])
def test_scale_bar_lengths_are_round(width_m, expect):
    v = View(2, (0.0, 0.0), (width_m, width_m), width_px=400)
    assert R.scale_bar_length(v) == pytest.approx(expect)
    assert expect <= 0.25 * width_m < 2.5 * expect


def test_colorbar_pixels_follow_the_map():
    import matplotlib
    view, img = _picture()
    H, W = img.shape[:2]
    vmin, vmax = 20.0, 40.0
    a = decorate(img, view, "heat", "t = 0 s", colorbar=(vmin, vmax, "inferno", "temperature (\u00b0C)"))
    assert a.shape[0] == R.HEADER_PX + H + R.COLORBAR_PX + R.LEGEND_PX
    strip = a[R.HEADER_PX + H:R.HEADER_PX + H + R.COLORBAR_PX]
    x0, x1 = R.colorbar_columns(W)
    row = strip[(R.COLORBAR_ROWS.start + R.COLORBAR_ROWS.stop) // 2, x0:x1].astype(float)
    t = np.linspace(0.0, 1.0, x1 - x0)
    expect = np.asarray(matplotlib.colormaps["inferno"](t))[:, :3] * 255
    assert np.abs(row - expect).max() <= 4.0                                  # 256-entry table rounding
    assert np.all(np.all(strip[R.COLORBAR_ROWS, :x0 - 1] == WHITE, axis=-1))  # left of the bar: blank
    assert _dark(strip[R.COLORBAR_ROWS.stop + 2:]).sum() > 50                 # limits and label drawn


def test_view_labels():
    v3 = View(3, (-0.1, -0.1, -0.1), (0.1, 0.1, 0.1), width_px=64)
    assert view_label(View(2, (0, 0), (1, 1))) == ""
    assert view_label(v3) == "view along +y"
    top = lambda q: np.stack([q[..., 0], -q[..., 2], q[..., 1]], -1)  # noqa: E731 - drum3d's top view
    assert view_label(v3, top) == "top view (down z)"
    assert view_label(View(3, v3.lo, v3.hi, mode="section", y_section=0.01)) == "cross-section at y = 0.01 m"
    assert view_label(View(3, v3.lo, v3.hi, mode="slab")) == "slice at y = 0 m"


def test_outline_on_the_box_edges_is_complete_with_padding():
    """drum3d's top view outlines the drum by a rectangle on the view box itself: unpadded, the
    right and bottom edges fall outside the image; padded, all four sides are drawn."""
    view = View(3, (-0.05, -0.05, -0.02), (0.05, 0.05, 0.02), width_px=100)
    rect = [("rect", -0.05, -0.02, 0.05, 0.02)]
    raw = render(view, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), walls=rect)
    assert _dark(raw[:, -1]).sum() <= 2 and _dark(raw[-1]).sum() <= 2        # the bug being fixed
    pv = pad_view(view, 8)
    assert pv.px_per_m == pytest.approx(view.px_per_m)
    img = render(pv, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), walls=rect)
    d = _dark(img)
    cols, rows = np.flatnonzero(d.any(axis=0)), np.flatnonzero(d.any(axis=1))
    c0, c1, r0, r1 = cols[0], cols[-1], rows[0], rows[-1]
    assert (c0, c1) == (8, 8 + 100) or abs(c0 - 8) <= 1 and abs(c1 - 108) <= 1
    for line in (d[r0 + 1:r1, c0], d[r0 + 1:r1, c1], d[r0, c0:c1], d[r1, c0:c1]):
        assert line.all()                                                     # four complete sides


def test_run_analysis_frame_carries_metric_legend_and_colorbar(ti_cpu):
    from ssf_taichi.analysis_run import RunAnalysis
    from ssf_taichi.modules.heat import HeatModule, HeatParams
    from ssf_taichi.scene import Setup
    from ssf_taichi.trajectory import frozen_bed
    d = 0.004
    x = np.array([[i * d * 1.01, 0.0] for i in range(6)])
    heat = HeatModule(HeatParams(), T0_K=300.0 + np.arange(6))
    sim = frozen_bed(x, [heat])
    view = View(2, (-0.01, -0.01), (0.03, 0.01), width_px=160)
    setup = Setup(model=sim.model, view=view, color=("heat", "T_C", 26.0, 34.0),
                  analysis={"entropy": {"cell_size": 2 * d}})
    setup.model.info["title"] = "hot row"
    ra = RunAnalysis(setup, sim, writer=None)
    title, status, legend, colorbar = ra.frame_text(sim.state())
    assert title == "hot row"
    assert status.startswith("t = 0.00 s") and "entropy S = " in status
    assert "temperature 26.9 - 31.9 \u00b0C" in status
    assert colorbar == (26.0, 34.0, "inferno", "temperature (\u00b0C)") and legend is None
    img = ra.render()
    pv = pad_view(view, 8)
    h = pv.shape[0]
    assert img.shape == (R.HEADER_PX + h + R.COLORBAR_PX + R.LEGEND_PX, pv.width_px, 3)
    assert _dark(img[:R.HEADER_PX]).sum() > 100
    tagged = Setup(model=sim.model, view=view)
    _t, _s, legend, colorbar = RunAnalysis(tagged, sim, writer=None).frame_text(sim.state())
    assert colorbar is None and [lab for lab, _ in legend] == ["tag 0"]
