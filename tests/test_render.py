"""Tests of the headless renderer, frame/movie writer, plots and live view."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ssf_taichi.io.live import HEADLESS_MSG, LiveView, to_gui_image
from ssf_taichi.io.movie import FrameWriter
from ssf_taichi.io.plots import plot_profiles, plot_series
from ssf_taichi.io.render import (
    BACKGROUND, View, add_colorbar_strip, annotate, render, scalar_colors, tag_colors,
)

RED = (1.0, 0.0, 0.0)
GREEN = (0.0, 1.0, 0.0)
WHITE = np.array(BACKGROUND, np.uint8)
REPO = Path(__file__).resolve().parents[1]

# 100 px across 1 m: pixel (row, col) has centre x = (col + 0.5) / 100, z = 1 - (row + 0.5) / 100.
V2 = View(dim=2, lo=(0.0, 0.0), hi=(1.0, 1.0), width_px=100)
V3 = View(dim=3, lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0), width_px=100)


def is_colour(px, rgb):
    return np.array_equal(px, np.round(np.array(rgb) * 255).astype(np.uint8))


# ---------------------------------------------------------------- render 2D

def test_single_disc_colour_at_expected_pixel():
    img = render(V2, [[0.305, 0.705]], [0.05], [RED])
    assert img.shape == (100, 100, 3) and img.dtype == np.uint8
    row, col = 100 - 71, 30            # z = 0.705 -> row 29; x = 0.305 -> col 30
    assert is_colour(img[row, col], RED)
    assert is_colour(img[row, col + 4], RED)          # inside r = 5 px
    assert np.array_equal(img[row, col + 7], WHITE)    # outside
    assert np.array_equal(img[0, 0], WHITE) and np.array_equal(img[-1, -1], WHITE)
    covered = np.all(img == (255, 0, 0), axis=-1).sum()
    assert abs(covered - np.pi * 5 ** 2) < 12          # ~78.5 px


def test_z_up_orientation():
    img = render(V2, [[0.5, 0.9], [0.5, 0.1]], [0.03, 0.03], [RED, GREEN])
    red_rows = np.nonzero(np.all(img == (255, 0, 0), axis=-1))[0]
    green_rows = np.nonzero(np.all(img == (0, 255, 0), axis=-1))[0]
    assert red_rows.max() < 20 and green_rows.min() > 80   # high z -> upper rows


def test_aspect_and_later_particle_on_top():
    v = View(2, (0.0, 0.0), (2.0, 1.0), width_px=200)
    img = render(v, [[1.0, 0.5], [1.0, 0.5]], [0.1, 0.1], [RED, GREEN])
    assert img.shape == (100, 200, 3)
    assert is_colour(img[50, 100], GREEN)


def test_geometry_grey_and_walls():
    img = render(V2, np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)),
                 walls=[("circle", 0.5, 0.5, 0.4), ("segment", 0.1, 0.1, 0.9, 0.1),
                        ("rect", 0.05, 0.05, 0.95, 0.95)],
                 geometry=([[0.5, 0.5]], [0.05]))
    assert np.all(img[50, 50] < 100) and img[50, 50, 0] == img[50, 50, 1]   # dark grey
    assert np.all(img[50, 10] == 0)                    # circle mantle at x = 0.1
    assert np.all(img[89, 50] == 0) or np.all(img[90, 50] == 0)   # segment z = 0.1
    assert np.array_equal(img[30, 30], WHITE)
    with pytest.raises(ValueError):
        render(V2, [[0.5, 0.5]], [0.1], [RED], walls=[("triangle", 0, 0, 1)])


def test_lines_drawn_over_discs_between_their_end_points():
    """A segment (bond) from (0.205, 0.505) to (0.795, 0.505) m (pixel centres): painted in its colour over the disc it
    crosses, along row 49, from col 20 to col 79 and nowhere else."""
    seg = np.array([[[0.205, 0.505], [0.795, 0.505]]])
    img = render(V2, [[0.5, 0.5]], [0.1], [RED], lines=(seg, GREEN))
    green = np.all(img == (0, 255, 0), axis=-1)
    rows, cols = np.nonzero(green)
    assert set(rows.tolist()) == {49}
    assert cols.min() == 20 and cols.max() == 79 and len(cols) == 60
    assert tuple(img[45, 50]) == (255, 0, 0)           # the disc around the line is still red
    empty = render(V2, [[0.5, 0.5]], [0.1], [RED], lines=(np.zeros((0, 2, 2)), GREEN))
    assert not np.all(empty == (0, 255, 0), axis=-1).any()


def test_particles_off_image_and_tiny_are_safe():
    img = render(V2, [[-5.0, 0.5], [0.5, 0.5], [1.02, 0.5], [np.nan, 0.5]],
                 [0.1, 0.001, 0.05, 0.1], [RED, GREEN, RED, RED])
    assert is_colour(img[50, 50], GREEN)                # sub-pixel disc still visible
    assert is_colour(img[50, 99], RED)                   # partly outside on the right


# ---------------------------------------------------------------- render 3D

def test_3d_depth_order_nearer_sphere_wins():
    # Camera at y -> -inf looking +y: the sphere with smaller y is nearer.
    pos = [[0.45, 0.7, 0.5], [0.55, 0.2, 0.5]]
    for order in ([0, 1], [1, 0]):
        img = render(V3, np.array(pos)[order], [0.15, 0.15], np.array([RED, GREEN])[order])
        overlap = img[50, 50]
        assert overlap[1] > 0 and overlap[0] == 0 and overlap[2] == 0   # green (y = 0.2)
        far_only = img[50, 32]                                          # x = 0.325: red only
        assert far_only[0] > 0 and far_only[1] == 0


def test_3d_lambert_shading_brightest_towards_light():
    img = render(V3, [[0.5, 0.5, 0.5]], [0.3], [(1.0, 1.0, 1.0)]).astype(int)
    upper_left, lower_right = img[35, 35, 0], img[65, 65, 0]
    assert upper_left > lower_right
    assert np.array_equal(img[2, 2], WHITE)


def test_section_mode_draws_only_cut_particles():
    v = View(3, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), width_px=100, mode="section", y_section=0.5)
    pos = [[0.25, 0.55, 0.5],    # cut: |dy| = 0.05 < 0.1 -> cut radius sqrt(0.01-0.0025)=0.0866
           [0.75, 0.8, 0.5]]     # not cut
    img = render(v, pos, [0.1, 0.1], [RED, GREEN])
    assert is_colour(img[49, 25], RED)
    assert not np.any(np.all(img == (0, 255, 0), axis=-1))
    red = np.all(img == (255, 0, 0), axis=-1).sum()
    assert abs(red - np.pi * 8.66 ** 2) < 20             # drawn with its cut radius


def test_slab_mode_draws_cut_particles_at_full_radius_nearest_on_top():
    v = View(dim=3, lo=(0.0, -0.5, 0.0), hi=(1.0, 0.5, 1.0), width_px=100, mode="slab")
    pos = [[0.5, 0.08, 0.5], [0.5, 0.01, 0.5], [0.2, 0.3, 0.2]]      # the last is not cut
    img = render(v, pos, [0.1, 0.05, 0.1], [RED, GREEN, RED])
    assert tuple(img[50, 50]) == (0, 255, 0)          # nearest the plane on top
    assert tuple(img[50, 58]) == (255, 0, 0)          # full radius 0.1 of the far one, not its cut radius
    assert tuple(img[80, 20]) == tuple(WHITE)         # not cut: not drawn


def test_colour_helpers_and_overlays():
    c = tag_colors([0, 1, 0, 9])
    assert c.shape == (4, 3) and np.allclose(c[0], c[2]) and not np.allclose(c[0], c[1])
    assert c[0, 2] > c[0, 0] and c[1, 0] > c[1, 2]      # blue / orange-red
    s = scalar_colors([0.0, 0.5, 1.0, np.nan], 0.0, 1.0)
    assert s.shape == (4, 3) and s[0].sum() < s[2].sum() and np.allclose(s[3], 0.5)
    img = np.full((40, 80, 3), 255, np.uint8)
    assert (annotate(img, "t = 1 s") != 255).any()
    strip = add_colorbar_strip(img, 0.0, 1.0, label="T (K)")
    assert strip.shape[0] > 40 and strip.shape[1] == 80


def test_render_drum_sized_frame():
    """A drum-sized frame (1200 grains, 640 px) renders with both colours; its speed (the 30 ms /
    300 ms targets) is measured in benchmarks, not asserted here."""
    rng = np.random.default_rng(0)
    pos = rng.uniform(0.1, 0.9, (1200, 2))
    tags = rng.integers(0, 2, 1200)
    img = render(View(2, (0.0, 0.0), (1.0, 1.0), 640), pos, np.full(1200, 0.012), tag_colors(tags))
    assert img.shape == (640, 640, 3) and img.dtype == np.uint8
    cols = {tuple(c) for c in tag_colors(np.array([0, 1]))}
    drawn = img.reshape(-1, 3)
    for c in cols:
        ref = np.round(np.asarray(c) * 255)
        assert np.any(np.all(np.abs(drawn.astype(float) - ref) <= 1, axis=1)), c


# ---------------------------------------------------------------- movie

def frames(n, h=37, w=51):
    return [np.full((h, w, 3), (40 * i) % 256, np.uint8) for i in range(n)]


def test_frame_writer_mp4(tmp_path):
    import imageio.v2 as iio2

    w = FrameWriter(tmp_path, movie="mp4", fps=10)
    for img in frames(4):
        w.write(img)
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        f"frame_{i:05d}.png" for i in range(4)]
    path = w.close()
    assert path == tmp_path / "movie.mp4" and path.stat().st_size > 0
    reader = iio2.get_reader(path, "ffmpeg")
    try:
        assert reader.count_frames() == 4
        assert reader.get_meta_data()["size"] == (52, 38)   # padded to even dims
    finally:
        reader.close()
    assert w.close() == path                                # idempotent


def test_frame_writer_gif(tmp_path):
    import imageio.v3 as iio

    w = FrameWriter(tmp_path, movie="gif", fps=10)
    for img in frames(3):
        w.write(img)
    path = w.close()
    assert path.name == "movie.gif" and path.stat().st_size > 0
    assert iio.imread(path, index=None).shape[0] == 3


def test_frame_writer_zero_frames_and_interrupted(tmp_path):
    assert FrameWriter(tmp_path / "a", movie="mp4").close() is None
    assert not (tmp_path / "a" / "movie.mp4").exists()
    w = FrameWriter(tmp_path / "b", movie="gif")
    try:
        for i, img in enumerate(frames(5)):
            if i == 2:
                raise KeyboardInterrupt
            w.write(img)
    except KeyboardInterrupt:
        pass
    finally:
        path = w.close()
    assert path is not None and path.exists()
    assert FrameWriter(tmp_path / "c", movie="none").close() is None
    with pytest.raises(ValueError):
        FrameWriter(tmp_path / "d", movie="avi")


def test_frame_writer_falls_back_to_gif_without_ffmpeg(tmp_path, monkeypatch):
    import imageio_ffmpeg

    def missing():
        raise RuntimeError("no ffmpeg")

    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", missing)
    w = FrameWriter(tmp_path, movie="mp4")
    w.write(frames(1)[0])
    with pytest.warns(RuntimeWarning, match="gif"):
        path = w.close()
    assert path.name == "movie.gif" and path.exists()


# ---------------------------------------------------------------- plots

def test_plots_write_png(tmp_path):
    x = np.linspace(0, 10, 21)
    p = plot_series(tmp_path / "sub" / "entropy.png", x, {"S": 1 - np.exp(-x)},
                    "rotations", "S", "mixing entropy", hline=0.9, hline_label="S = 0.9")
    q = plot_profiles(tmp_path / "profiles.png", np.linspace(0, 0.2, 8),
                      {"tag 0": np.linspace(1, 0, 8), "tag 1": np.linspace(0, 1, 8)},
                      "axial position (m)", "concentration (-)", "axial profiles")
    for f in (p, q):
        assert f.exists() and f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError):
        plot_series(tmp_path / "bad.png", x, {"S": x[:3]}, "x", "y", "t")


# ---------------------------------------------------------------- live view

def test_to_gui_image_orientation():
    img = np.zeros((2, 3, 3), np.uint8)
    img[0, 0] = (255, 0, 0)           # top-left
    g = to_gui_image(img, (3, 2))
    assert g.shape == (3, 2, 3)
    assert tuple(g[0, 1]) == (255, 0, 0)   # i = col 0 from left, j = 1 from bottom = top


def test_live_view_headless_message(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    assert LiveView.try_open("x", (64, 32)) is None
    assert capsys.readouterr().out.strip() == HEADLESS_MSG


def test_live_view_under_xvfb(xvfb_display, tmp_path):
    pytest.importorskip("taichi")
    code = textwrap.dedent(f"""
        import numpy as np, imageio.v3 as iio, taichi as ti
        ti.init(arch=ti.cpu)
        from ssf_taichi.io.live import LiveView
        live = LiveView.try_open("test", (64, 32))
        assert live is not None and live.available
        img = np.full((32, 64, 3), 255, np.uint8)
        img[:8, :16] = (255, 0, 0)                  # top-left block
        live.show(img, screenshot={str(tmp_path / 'shot.png')!r})
        live.show(img[::-1].copy())
        shot = iio.imread({str(tmp_path / 'shot.png')!r})
        assert shot.shape[:2] == (32, 64), shot.shape
        assert tuple(shot[2, 2, :3]) == (255, 0, 0), shot[2, 2]
        assert tuple(shot[-3, -3, :3]) == (255, 255, 255), shot[-3, -3]
        live.close()
        assert not live.available
        print("LIVE_OK")
    """)
    env = dict(os.environ, DISPLAY=xvfb_display,
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0 and "LIVE_OK" in res.stdout, res.stdout + res.stderr
