"""Headless software renderer for particle snapshots (pure numpy, no Taichi).

Contract
--------
``render(view, pos, radius, rgb, walls=(), geometry=None)`` returns an RGB image,
``np.ndarray`` of dtype ``uint8`` and shape ``(H, W, 3)``, on a white background.

Coordinates (SI, metres):

* 2D: ``pos`` has shape ``(N, 2)`` holding ``(x, z)``, z up.
* 3D: ``pos`` has shape ``(N, 3)`` holding ``(x, y, z)``, z up.

The image shows the x-z plane with x to the right and z up (row 0 is the top of the
box, ``z = hi[z]``).  The pixel size is ``(hi[x] - lo[x]) / width_px`` and the
height is chosen to keep pixels square.

3D modes (``View.mode``):

* ``'spheres'``: orthographic projection onto the x-z plane.  The camera sits at
  ``y -> -inf`` and looks in the ``+y`` direction (so x stays to the right with z
  up, as in 2D): the sphere with the **smaller front-surface y** is nearer and hides
  the others (depth buffer).  Lambert shading with a light from the camera side,
  upper left, plus ambient.
* ``'section'``: only particles cut by the plane ``y = y_section`` are drawn, each
  as a flat disc of its cut radius ``sqrt(r**2 - (y - y_section)**2)``.
* ``'slab'``: the particles cut by that plane, each as a disc of its full radius, the one
  nearest the plane on top (a thin slice as the thesis' cross-sections show it).

In 2D (and in section mode) discs are painted in array order: a later particle
covers an earlier one; baffle ``geometry`` particles are painted after the grains.

Particles with a non-finite position or radius are skipped.  A disc covers the
pixels whose centres lie inside it, and always the pixel holding its centre.

``lines`` (optional) is ``(segments, rgb)``: segments of shape ``(M, 2, dim)`` (end points, m,
projected onto x-z like the particles), drawn 1 px wide in colour ``rgb`` (0..1) over the
particles and under the walls (bonds between grains).

``walls`` is a sequence of drawables in the x-z plane, drawn on top in black:
``('circle', cx, cz, R)`` outline, ``('segment', x0, z0, x1, z1)``,
``('rect', x0, z0, x1, z1)`` outline.  Any other kind raises ``ValueError``.

Colour helpers: ``tag_colors`` (two-colour palette, methylene blue / bengal rose),
``scalar_colors`` (matplotlib colormap lookup).  Overlays: ``annotate`` (text
label, PIL default font) and ``add_colorbar_strip``.

Readable frames (the run's frames/*.png): ``decorate(img, view, title, status, legend, colorbar,
view_text)`` adds a header strip (title and, in 3D, ``view_label`` saying which view; time,
rotations and the main metric), a scale bar inside the picture (bottom left) and a footer with
colour swatches (``legend``) or a colour bar in physical units (``colorbar``); ``pad_view``
widens a View so that wall outlines on the box edges are drawn completely.  Layout constants:
``HEADER_PX`` above the picture, ``COLORBAR_PX`` / ``LEGEND_PX`` below it.

Speed: splatting is vectorised over particles for every pixel offset inside a
disc, and the depth test is one ``np.minimum.at`` on an int64 key
``(quantised depth << 24) | particle id``.  No matplotlib in the per-frame path
except the colormap lookup in ``scalar_colors``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

BACKGROUND = (255, 255, 255)
GEOMETRY_RGB = (0.30, 0.30, 0.30)   # baffle / blade particles, dark grey
WALL_RGB = (0.0, 0.0, 0.0)
WALL_WIDTH_PX = 2.0                  # line thickness of wall outlines, px
AMBIENT = 0.35                       # Lambert shading: ambient fraction
_LIGHT = np.array([-0.45, -1.0, 0.6])  # towards the light (camera side, upper left)
_LIGHT = _LIGHT / np.linalg.norm(_LIGHT)
_ID_BITS = 24                        # particle id bits in the depth key
_MAX_FRAGMENTS = 2_000_000           # fragments per vectorised chunk (memory bound)
_DEPTH_Q = 4096.0                    # depth quantisation, steps per px
_TILE = 16                           # occlusion-culling tile size, px

# Methylene blue and bengal rose (thesis tracer dyes), then tab10-like colours.
PALETTE = np.array([
    [0.12, 0.33, 0.75],
    [0.91, 0.30, 0.35],
    [0.17, 0.63, 0.17],
    [0.58, 0.40, 0.74],
    [0.74, 0.74, 0.13],
    [0.09, 0.75, 0.81],
    [0.55, 0.34, 0.29],
    [0.50, 0.50, 0.50],
])


@dataclass(frozen=True)
class View:
    """What to render and at which resolution.

    dim: 2 or 3.
    lo, hi: world bounding box corners, m, tuples of length ``dim``
        (2D: ``(x, z)``; 3D: ``(x, y, z)``).
    width_px: image width, px; height follows from the box aspect ratio.
    mode: 3D only, ``'spheres'``, ``'section'`` or ``'slab'`` (ignored in 2D).
    y_section: 3D section plane position, m.
    """

    dim: int
    lo: tuple
    hi: tuple
    width_px: int = 640
    mode: str = "spheres"
    y_section: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "lo", tuple(float(v) for v in self.lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in self.hi))
        if self.dim not in (2, 3):
            raise ValueError(f"View.dim must be 2 or 3, got {self.dim}")
        if len(self.lo) != self.dim or len(self.hi) != self.dim:
            raise ValueError("View.lo and View.hi must have length dim")
        if any(h <= l for l, h in zip(self.lo, self.hi)):
            raise ValueError(f"empty box lo={self.lo} hi={self.hi}")
        if self.mode not in ("spheres", "section", "slab"):
            raise ValueError(f"View.mode must be 'spheres', 'section' or 'slab', got {self.mode!r}")
        if self.width_px < 1:
            raise ValueError("View.width_px must be >= 1")

    @property
    def xz_lo(self) -> tuple:
        return (self.lo[0], self.lo[-1])

    @property
    def xz_hi(self) -> tuple:
        return (self.hi[0], self.hi[-1])

    @property
    def px_per_m(self) -> float:
        """Pixels per metre (square pixels)."""
        return self.width_px / (self.hi[0] - self.lo[0])

    @property
    def shape(self) -> tuple:
        """Image shape ``(H, W)``, px."""
        h = int(np.ceil((self.hi[-1] - self.lo[-1]) * self.px_per_m - 1e-9))
        return (max(h, 1), self.width_px)

    def to_px(self, x, z):
        """World (x, z), m -> continuous pixel coordinates (col, row), row 0 at top."""
        s = self.px_per_m
        return ((np.asarray(x, float) - self.lo[0]) * s,
                (self.hi[-1] - np.asarray(z, float)) * s)


# ---------------------------------------------------------------- colours

def tag_colors(tag) -> np.ndarray:
    """Integer tags, shape (N,) -> rgb floats in 0..1, shape (N, 3).

    0 -> blue (methylene blue), 1 -> orange-red (bengal rose); further tags cycle
    through ``PALETTE``.
    """
    tag = np.asarray(tag, dtype=np.int64)
    return PALETTE[np.mod(tag, len(PALETTE))]


@lru_cache(maxsize=16)
def _lut(cmap: str) -> np.ndarray:
    import matplotlib  # lazy: keep `import render` light

    return np.asarray(matplotlib.colormaps[cmap](np.linspace(0.0, 1.0, 256)))[:, :3]


def scalar_colors(values, vmin: float, vmax: float, cmap: str = "inferno") -> np.ndarray:
    """Scalars, shape (N,) -> rgb floats in 0..1, shape (N, 3), via a matplotlib map.

    Values are clipped to ``[vmin, vmax]``; NaN maps to grey.
    """
    v = np.asarray(values, dtype=float)
    span = vmax - vmin if vmax > vmin else 1.0
    t = np.clip((v - vmin) / span, 0.0, 1.0)
    idx = np.round(np.nan_to_num(t) * 255).astype(np.intp)
    out = _lut(cmap)[idx]
    out[np.isnan(v)] = 0.5
    return out


# ---------------------------------------------------------------- splatting
#
# Rasterisation works on a padded flat buffer of shape ((H + 2 pad) * (W + 2 pad),)
# so fragments need no bounds test; the padding is cropped at the end.


class _Canvas:
    """Padded flat pixel buffer geometry for an (H, W) image."""

    def __init__(self, H: int, W: int, pad: int):
        self.H, self.W, self.pad = H, W, pad
        self.Wp, self.Hp = W + 2 * pad, H + 2 * pad

    def crop(self, flat: np.ndarray) -> np.ndarray:
        """Padded flat buffer (Hp * Wp, ...) -> image-shaped view (H, W, ...)."""
        a = flat.reshape((self.Hp, self.Wp) + flat.shape[1:])
        return a[self.pad:self.pad + self.H, self.pad:self.pad + self.W]


def _reach(r_px):
    """Half-width in whole pixels of the offset window around a disc of radius r_px."""
    return np.ceil(np.maximum(r_px, 0.5) + 0.5).astype(np.int64)


def _fragments(cv: _Canvas, cx, cz, r, sel=None):
    """Yield (particle index, padded flat pixel index, squared distance px**2).

    cx, cz, r: disc centres (continuous col, row) and radii, px, shape (n,).
    A pixel belongs to a disc when its centre lies inside; every disc also covers
    the pixel that holds its centre.  Discs entirely off the image are skipped.
    ``sel``: optional index array restricting the particles considered.
    """
    finite = np.isfinite(cx) & np.isfinite(cz) & np.isfinite(r)
    cx = np.where(finite, cx, -1e9)       # non-finite particles fall off the image
    cz = np.where(finite, cz, -1e9)
    r = np.where(finite, r, 0.0)
    reach = _reach(r)
    ix0, iz0 = np.floor(cx).astype(np.int64), np.floor(cz).astype(np.int64)
    ok = ((ix0 + reach >= 0) & (ix0 - reach < cv.W) & (iz0 + reach >= 0)
          & (iz0 - reach < cv.H) & (r > 0) & (reach < cv.pad))
    if sel is not None:
        mask = np.zeros(len(r), bool)
        mask[sel] = True
        ok &= mask
    fx = (ix0 + 0.5 - cx).astype(np.float32)            # pixel centre - disc centre
    fz = (iz0 + 0.5 - cz).astype(np.float32)
    r2 = (r * r).astype(np.float32)
    base = (iz0 + cv.pad) * cv.Wp + (ix0 + cv.pad)
    for R in np.unique(reach[ok]):
        idx = np.nonzero(ok & (reach == R))[0]
        rmax = float(r[idx].max())
        o = np.arange(-R, R + 1)
        ox, oz = np.meshgrid(o, o, indexing="ij")
        near = np.maximum(np.abs(ox) - 0.5, 0) ** 2 + np.maximum(np.abs(oz) - 0.5, 0) ** 2
        keep = near <= rmax * rmax
        ox, oz = ox[keep].astype(np.float32), oz[keep].astype(np.float32)
        off = (oz * cv.Wp + ox).astype(np.int64)
        centre = int(np.nonzero((ox == 0) & (oz == 0))[0][0])
        chunk = max(1, _MAX_FRAGMENTS // ox.size)
        for c0 in range(0, idx.size, chunk):
            p = idx[c0:c0 + chunk]
            d2 = np.add.outer(fx[p], ox)
            d2 *= d2
            dz = np.add.outer(fz[p], oz)
            dz *= dz
            d2 += dz
            inside = d2 <= r2[p, None]
            inside[:, centre] = True
            pi, ki = np.nonzero(inside)
            yield p[pi], base[p[pi]] + off[ki], d2[pi, ki]


def _pad_for(r_px) -> int:
    r_px = np.nan_to_num(np.asarray(r_px, float), nan=0.0, posinf=0.0)
    return int(_reach(r_px).max()) + 2 if len(r_px) else 2


def _paint_discs(img, view, x, z, r, rgb):
    """Flat discs painted in array order (later wins)."""
    H, W = img.shape[:2]
    cx, cz = view.to_px(x, z)
    rp = np.asarray(r, float) * view.px_per_m
    cv = _Canvas(H, W, _pad_for(rp))
    winner = np.full(cv.Hp * cv.Wp, -1, dtype=np.int64)
    for p, flat, _ in _fragments(cv, cx, cz, rp):
        np.maximum.at(winner, flat, p)
    win = cv.crop(winner)
    hit = win >= 0
    img[hit] = _to_u8(rgb)[win[hit]]


def _paint_spheres(img, view, pos, r, rgb):
    """Depth-buffered, Lambert-shaded spheres; nearer = smaller front-surface y.

    Particles are rasterised nearest-first in growing batches; after each batch a
    tile-max depth buffer culls the particles hidden behind what is drawn
    (hierarchical-z occlusion culling).
    """
    n = len(r)
    if n >= 1 << _ID_BITS:
        raise ValueError(f"too many particles for the depth key ({n})")
    H, W = img.shape[:2]
    s = view.px_per_m
    cx, cz = view.to_px(pos[:, 0], pos[:, 2])
    rp = r * s
    cv = _Canvas(H, W, _pad_for(rp))
    with np.errstate(invalid="ignore"):
        y_min = (min(view.lo[1], np.nanmin(pos[:, 1], initial=np.inf))
                 - np.nanmax(r, initial=0.0)) * s
    yc = (pos[:, 1] * s - y_min).astype(np.float32)     # depth of centres, px, > 0
    front_q = np.floor((yc - rp) * _DEPTH_Q).astype(np.int64)
    order = np.argsort(front_q, kind="stable")
    empty = np.iinfo(np.int64).max
    key = np.full(cv.Hp * cv.Wp, empty, dtype=np.int64)
    rp32 = rp.astype(np.float32)
    batch = max(2048, n // 32)
    remaining = order
    while remaining.size:
        todo, remaining = remaining[:batch], remaining[batch:]
        for p, flat, d2 in _fragments(cv, cx, cz, rp, sel=todo):
            depth = yc[p] - np.sqrt(np.maximum(rp32[p] * rp32[p] - d2, 0.0))
            q = (np.maximum(depth, 0.0) * _DEPTH_Q).astype(np.int64)
            np.minimum.at(key, flat, (q << _ID_BITS) | p)
        if remaining.size:
            remaining = remaining[~_occluded(cv, key >> _ID_BITS, cx[remaining],
                                             cz[remaining], rp[remaining],
                                             front_q[remaining])]
        batch *= 2
    win = cv.crop(key)
    rows, cols = np.nonzero(win != empty)
    p = win[rows, cols] & ((1 << _ID_BITS) - 1)
    r_safe = np.maximum(rp[p], 1e-12)
    nx = np.clip((cols + 0.5 - cx[p]) / r_safe, -1, 1)
    nz = np.clip(-(rows + 0.5 - cz[p]) / r_safe, -1, 1)    # row grows downwards, z up
    ny = -np.sqrt(np.maximum(1.0 - nx * nx - nz * nz, 0.0))  # faces the camera (-y)
    lam = np.maximum(nx * _LIGHT[0] + ny * _LIGHT[1] + nz * _LIGHT[2], 0.0)
    shade = AMBIENT + (1.0 - AMBIENT) * lam
    img[rows, cols] = _to_u8(rgb[p] * shade[:, None])


def _occluded(cv, depth_q, cx, cz, r, front_q, tile=_TILE):
    """True for discs whose whole bounding box lies behind already drawn pixels.

    depth_q: padded flat buffer of quantised depths (huge where empty).
    cx, cz, r: px, shape (m,); front_q: quantised nearest depth, shape (m,).
    """
    th, tw = -(-cv.Hp // tile), -(-cv.Wp // tile)
    buf = np.full((th * tile, tw * tile), np.iinfo(np.int64).max, np.int64)
    buf[:cv.Hp, :cv.Wp] = depth_q.reshape(cv.Hp, cv.Wp)
    tmax = buf.reshape(th, tile, tw, tile).max(axis=(1, 3))
    c0 = np.clip(((cx - r) + cv.pad).astype(np.int64) // tile, 0, tw - 1)
    c1 = np.clip(((cx + r) + cv.pad + 1).astype(np.int64) // tile, 0, tw - 1)
    r0 = np.clip(((cz - r) + cv.pad).astype(np.int64) // tile, 0, th - 1)
    r1 = np.clip(((cz + r) + cv.pad + 1).astype(np.int64) // tile, 0, th - 1)
    hidden = np.ones(len(r), bool)
    span = int(max((c1 - c0).max(initial=0), (r1 - r0).max(initial=0)))
    for a in range(span + 1):
        for b in range(span + 1):
            tr, tc = np.minimum(r0 + a, r1), np.minimum(c0 + b, c1)
            hidden &= tmax[tr, tc] < front_q
    return hidden


def _to_u8(rgb):
    return np.clip(np.asarray(rgb, float) * 255.0 + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- walls

def _wall_points(view, wall):
    """Sample a wall drawable densely (<= 0.5 px spacing): world x, z arrays, m."""
    kind, *a = wall
    step = 0.5 / view.px_per_m
    if kind == "circle":
        cx, cz, R = a
        k = max(16, int(np.ceil(2 * np.pi * R / step)))
        t = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
        return cx + R * np.cos(t), cz + R * np.sin(t)
    if kind == "segment":
        corners = [(a[0], a[1]), (a[2], a[3])]
    elif kind == "rect":
        x0, z0, x1, z1 = a
        corners = [(x0, z0), (x1, z0), (x1, z1), (x0, z1), (x0, z0)]
    else:
        raise ValueError(f"unknown wall drawable {kind!r}: use 'circle', 'segment' or 'rect'")
    xs, zs = [], []
    for (xa, za), (xb, zb) in zip(corners[:-1], corners[1:]):
        k = max(2, int(np.ceil(np.hypot(xb - xa, zb - za) / step)) + 1)
        t = np.linspace(0.0, 1.0, k)
        xs.append(xa + t * (xb - xa))
        zs.append(za + t * (zb - za))
    return np.concatenate(xs), np.concatenate(zs)


def _paint_lines(img, view, segments, rgb):
    """Segments (M, 2, dim) m sampled at <= 0.5 px and painted 1 px wide."""
    seg = np.asarray(segments, float)
    if not len(seg):
        return
    H, W = img.shape[:2]
    a, b = seg[:, 0, [0, -1]], seg[:, 1, [0, -1]]
    step = 0.5 / view.px_per_m
    k = int(np.clip(np.ceil(np.max(np.linalg.norm(b - a, axis=1)) / step), 1, 4096)) + 1
    t = np.linspace(0.0, 1.0, k)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    cx, cz = view.to_px(pts[..., 0].ravel(), pts[..., 1].ravel())
    cols, rows = np.floor(cx).astype(np.int64), np.floor(cz).astype(np.int64)
    ok = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    img[rows[ok], cols[ok]] = _to_u8(rgb)


def _paint_walls(img, view, walls):
    """Stamp a WALL_WIDTH_PX square at every sample point of each drawable."""
    H, W = img.shape[:2]
    w = max(1, int(round(WALL_WIDTH_PX)))
    k = np.arange(w) - (w - 1) // 2
    for wall in walls:
        x, z = _wall_points(view, wall)
        cx, cz = view.to_px(x, z)
        cols = (np.floor(cx).astype(np.int64)[:, None, None] + k[None, None, :])
        rows = (np.floor(cz).astype(np.int64)[:, None, None] + k[None, :, None])
        cols, rows = np.broadcast_arrays(cols, rows)
        ok = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
        img[rows[ok], cols[ok]] = _to_u8(WALL_RGB)


# ---------------------------------------------------------------- entry point

def render(view: View, pos, radius, rgb, walls=(), geometry=None, lines=None) -> np.ndarray:
    """Render one snapshot; see the module docstring for conventions.

    pos: (N, dim) m.  radius: (N,) m.  rgb: (N, 3) floats 0..1.
    walls: sequence of drawables (x-z plane, m).
    geometry: optional ``(pos (M, dim) m, radius (M,) m)`` of baffle particles,
        drawn dark grey.
    lines: optional ``(segments (M, 2, dim) m, rgb)`` drawn over the particles.
    Returns uint8 array of shape (H, W, 3).
    """
    pos = np.asarray(pos, float).reshape(-1, view.dim)
    radius = np.asarray(radius, float).reshape(-1)
    rgb = np.asarray(rgb, float).reshape(-1, 3)
    if not (len(pos) == len(radius) == len(rgb)):
        raise ValueError(f"pos, radius, rgb lengths differ: {len(pos)}, {len(radius)}, {len(rgb)}")
    if geometry is not None:
        gpos = np.asarray(geometry[0], float).reshape(-1, view.dim)
        grad = np.asarray(geometry[1], float).reshape(-1)
        pos = np.concatenate([pos, gpos])
        radius = np.concatenate([radius, grad])
        rgb = np.concatenate([rgb, np.tile(GEOMETRY_RGB, (len(grad), 1))])
    good = np.isfinite(pos).all(axis=1) & np.isfinite(radius)   # drop NaN / inf
    if not good.all():
        pos, radius, rgb = pos[good], radius[good], rgb[good]
    H, W = view.shape
    img = np.full((H, W, 3), BACKGROUND, dtype=np.uint8)
    if len(pos):
        if view.dim == 2:
            _paint_discs(img, view, pos[:, 0], pos[:, 1], radius, rgb)
        elif view.mode == "spheres":
            _paint_spheres(img, view, pos, radius, rgb)
        elif view.mode == "slab":
            dy = np.abs(pos[:, 1] - view.y_section)
            cut = np.flatnonzero(dy < radius)
            cut = cut[np.argsort(-dy[cut], kind="stable")]      # nearest the plane painted last
            _paint_discs(img, view, pos[cut, 0], pos[cut, 2], radius[cut], rgb[cut])
        else:
            dy = pos[:, 1] - view.y_section
            cut = np.abs(dy) < radius
            rc = np.sqrt(radius[cut] ** 2 - dy[cut] ** 2)
            _paint_discs(img, view, pos[cut, 0], pos[cut, 2], rc, rgb[cut])
    if lines is not None:
        _paint_lines(img, view, lines[0], lines[1])
    _paint_walls(img, view, walls)
    return img


# ---------------------------------------------------------------- overlays (PIL)

def annotate(img: np.ndarray, text: str, xy=(4, 4), color=(0, 0, 0)) -> np.ndarray:
    """Return a copy of ``img`` (H, W, 3) uint8 with ``text`` at pixel ``xy`` (col, row)
    on a white box, PIL default font."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(np.ascontiguousarray(img))
    draw = ImageDraw.Draw(im)
    box = draw.textbbox(xy, text)
    draw.rectangle((box[0] - 2, box[1] - 2, box[2] + 2, box[3] + 2), fill=(255, 255, 255))
    draw.text(xy, text, fill=tuple(color))
    return np.asarray(im)


def add_colorbar_strip(img: np.ndarray, vmin: float, vmax: float, cmap: str = "inferno",
                       label: str = "", height_px: int = 28) -> np.ndarray:
    """Return ``img`` (H, W, 3) with a horizontal colour bar strip appended below:
    the gradient ``vmin`` -> ``vmax`` and the two limits (and ``label``) as text."""
    from PIL import Image, ImageDraw

    H, W = img.shape[:2]
    strip = np.full((height_px, W, 3), 255, dtype=np.uint8)
    x0, x1 = W // 8, W - W // 8
    bar = _to_u8(scalar_colors(np.linspace(vmin, vmax, max(x1 - x0, 1)), vmin, vmax, cmap))
    strip[2:height_px // 2, x0:x1] = bar[None, :, :]
    im = Image.fromarray(strip)
    draw = ImageDraw.Draw(im)
    y = height_px // 2 + 1
    draw.text((x0, y), f"{vmin:.3g}", fill=(0, 0, 0))
    right = f"{vmax:.3g}"
    draw.text((x1 - draw.textlength(right), y), right, fill=(0, 0, 0))
    if label:
        draw.text(((W - draw.textlength(label)) / 2, y), label, fill=(0, 0, 0))
    return np.concatenate([img, np.asarray(im)], axis=0)


# ---------------------------------------------------------------- frames a person can read
#
# `decorate(img, view, title, status, legend=..., colorbar=..., view_text=...)` frames a
# rendered snapshot (the picture itself is not drawn over):
#   header (HEADER_PX rows above the picture): the title (and the 3D view's label) on the first
#       line; time, rotations and the main metric on the second;
#   footer below the picture: a colour bar strip (COLORBAR_PX rows; `colorbar` = (vmin, vmax,
#       cmap, label with its unit); the gradient fills rows COLORBAR_ROWS and columns
#       colorbar_columns(W) = [x0, x1), column x0 + k showing scalar_colors(vmin + k (vmax -
#       vmin) / (x1 - x0 - 1))), then a strip (LEGEND_PX rows) with the scale bar (a 1, 2 or
#       5 x 10^k m length of at most a quarter of the picture's width, black, rows SCALE_BAR_ROWS
#       from column SCALE_BAR_X0, labelled in mm/cm/m) and the colour swatches of `legend`
#       ([(label, rgb 0..1), ...]).
# `pad_view(view, px)` widens a View by px pixels on each side in x and z, so that walls on the
# box edges are drawn completely; `view_label(view, project)` says which 3D view a frame shows.

HEADER_PX = 34          # header strip above the picture
COLORBAR_PX = 36        # footer strip of a colour bar
LEGEND_PX = 22          # footer strip of colour swatches
SCALE_BAR_PX = 4        # thickness of the scale bar


def _font(size: int = 12):
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=size)
    except TypeError:   # Pillow < 10.1: fixed bitmap font
        return ImageFont.load_default()


def pad_view(view: View, px: int = 8) -> View:
    """The same view with `px` pixels more on every side of the x-z picture (same scale)."""
    m = px / view.px_per_m
    lo, hi = list(view.lo), list(view.hi)
    lo[0] -= m
    hi[0] += m
    lo[-1] -= m
    hi[-1] += m
    from dataclasses import replace
    return replace(view, lo=tuple(lo), hi=tuple(hi), width_px=view.width_px + 2 * px)


def view_label(view: View, project=None) -> str:
    """'' in 2D; else which view a 3D frame shows (the renderer looks along its second axis,
    after `project`)."""
    if view.dim != 3:
        return ""
    if view.mode == "section":
        return f"cross-section at y = {view.y_section:.3g} m"
    if view.mode == "slab":
        return f"slice at y = {view.y_section:.3g} m"
    k, sign = 1, 1.0
    if project is not None:
        try:
            p = np.asarray(project(np.eye(3)), float)      # row a: image of the unit vector along axis a
            k = int(np.argmax(np.abs(p[:, 1])))
            sign = float(np.sign(p[k, 1])) or 1.0
        except Exception:  # noqa: BLE001 - a label is not worth failing a frame for
            return "projected view"
    if k == 2 and sign < 0:
        return "top view (down z)"
    return f"view along {'+' if sign > 0 else '-'}{'xyz'[k]}"


def scale_bar_length(view: View, max_fraction: float = 0.25) -> float:
    """The longest 1, 2 or 5 x 10^k m not above max_fraction of the picture width, m."""
    width = view.hi[0] - view.lo[0]
    target = max_fraction * width
    k = np.floor(np.log10(target))
    for f in (5.0, 2.0, 1.0):
        if f * 10 ** k <= target:
            return float(f * 10 ** k)
    return float(10 ** k)


def _length_text(L: float) -> str:
    if L >= 1.0:
        return f"{L:g} m"
    if L >= 0.01:
        return f"{L * 100:g} cm"
    return f"{L * 1000:g} mm"


def scale_bar_px(view: View) -> tuple:
    """(length m, length px, label) of the scale bar of `view`."""
    L = scale_bar_length(view)
    return L, max(1, int(round(L * view.px_per_m))), _length_text(L)


COLORBAR_ROWS = slice(4, 18)          # rows of the gradient inside the colour bar strip
SCALE_BAR_ROWS = slice(14, 14 + SCALE_BAR_PX)   # rows of the scale bar inside the legend strip
SCALE_BAR_X0 = 8                      # first column of the scale bar


def colorbar_columns(W: int) -> tuple:
    """First and one-past-last column of the colour bar gradient in a frame of width W."""
    return W // 8, W - W // 8


def _footer(W: int, legend, colorbar, scale) -> np.ndarray | None:
    from PIL import Image, ImageDraw
    parts = []
    font = _font(11)
    if colorbar is not None:
        vmin, vmax, cmap, label = colorbar
        strip = np.full((COLORBAR_PX, W, 3), 255, np.uint8)
        x0, x1 = colorbar_columns(W)
        bar = _to_u8(scalar_colors(np.linspace(vmin, vmax, max(x1 - x0, 1)), vmin, vmax, cmap))
        strip[COLORBAR_ROWS, x0:x1] = bar[None, :, :]
        im = Image.fromarray(strip)
        d = ImageDraw.Draw(im)
        d.rectangle((x0 - 1, COLORBAR_ROWS.start - 1, x1, COLORBAR_ROWS.stop), outline=(0, 0, 0))
        y = COLORBAR_ROWS.stop + 3
        lo, hi = f"{vmin:.3g}", f"{vmax:.3g}"
        d.text((x0, y), lo, fill=(0, 0, 0), font=font)
        d.text((x1 - d.textlength(hi, font=font), y), hi, fill=(0, 0, 0), font=font)
        d.text(((W - d.textlength(label, font=font)) / 2, y), label, fill=(0, 0, 0), font=font)
        parts.append(np.asarray(im))
    if legend or scale is not None:
        im = Image.new("RGB", (W, LEGEND_PX), (255, 255, 255))
        d = ImageDraw.Draw(im)
        x = SCALE_BAR_X0
        if scale is not None:
            n, text = scale
            d.rectangle((x, SCALE_BAR_ROWS.start, x + n - 1, SCALE_BAR_ROWS.stop - 1), fill=(0, 0, 0))
            d.text((x, 0), text, fill=(0, 0, 0), font=font)
            x += max(n, int(d.textlength(text, font=font))) + 20
        for label, rgb in legend or []:
            c = tuple(int(v) for v in _to_u8(rgb))
            d.rectangle((x, 5, x + 11, 16), fill=c, outline=(0, 0, 0))
            d.text((x + 16, 5), str(label), fill=(0, 0, 0), font=font)
            x += 16 + int(d.textlength(str(label), font=font)) + 14
            if x > W - 40:
                break
        parts.append(np.asarray(im))
    return np.concatenate(parts, axis=0) if parts else None


def decorate(img: np.ndarray, view: View, title: str = "", status: str = "", legend=None, colorbar=None,
             view_text: str = "", scale_bar: bool = True) -> np.ndarray:
    """A readable frame around a rendered snapshot; see the block comment above."""
    from PIL import Image, ImageDraw
    img = np.asarray(img, dtype=np.uint8)
    H, W = img.shape[:2]
    head = Image.new("RGB", (W, HEADER_PX), (255, 255, 255))
    d = ImageDraw.Draw(head)
    line1 = title + (f"  |  {view_text}" if view_text else "")
    if view_text and d.textlength(line1, font=_font(12)) > W - 12:   # too long: the view goes first
        line1 = f"{view_text}  |  {title}"
    d.text((6, 3), line1, fill=(0, 0, 0), font=_font(12))
    d.text((6, 18), status, fill=(0, 0, 0), font=_font(12))
    parts = [np.asarray(head), img]
    foot = _footer(W, legend, colorbar, scale_bar_px(view)[1:] if scale_bar else None)
    if foot is not None:
        parts.append(foot)
    return np.concatenate(parts, axis=0)
