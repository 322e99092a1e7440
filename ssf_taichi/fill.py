"""Initial packings for the fill-and-settle procedure (the thesis drops grains into the drum
and lets them settle) and for reading particle files.

Contract: lattice functions return the n lowest (smallest z) non-overlapping lattice sites
(m, shape (n, dim)) inside the region, at `spacing` x diameter, jittered by a seeded random
amount far smaller than the gap, and clear of any `exclude` particles (baffles); in 3D a
settled bed keeps that lattice. `random_in_cylinder` places the grains at random instead (no two
centres closer than d). They raise SSFInputError naming `n_particles` when the region cannot
hold n grains.
`load_particle_file(path, dim)` reads CSV (header with x, y[, z], radius[, vx, vy, vz][, tag]) or NPZ
with the same keys; in 2D the columns are x and y (vertical) and are returned as (x, z).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import SSFInputError


def _excluder(exclude, clearance):
    """points -> the points clear of the `exclude` particles (centres ex, radii er) by clearance."""
    if exclude is None or not len(exclude[0]):
        return lambda pts: pts
    from scipy.spatial import cKDTree
    ex, er = exclude
    tree = cKDTree(ex)

    def keep(pts):
        if not len(pts):
            return pts
        dist, idx = tree.query(pts, k=1)
        return pts[dist > er[idx] + clearance]
    return keep


def _lowest(points: np.ndarray, n: int, what: str, exclude=None, clearance=0.0) -> np.ndarray:
    points = _excluder(exclude, clearance)(points)
    if len(points) < n:
        raise SSFInputError(f"n_particles = {n} does not fit in the {what} at this spacing "
                            f"(room for {len(points)}); allowed: n_particles <= {len(points)}")
    order = np.lexsort((points[:, 0], points[:, -1]))
    return points[order[:n]]


def _lowest_layers(layer, n_layers: int, n: int, what: str, exclude=None, clearance=0.0) -> np.ndarray:
    """`_lowest` over a lattice generated one horizontal layer at a time (`layer(k)`: the sites
    of layer k, bottom first, in lattice order) until n sites are found: memory grows with n,
    not with the container. Selects exactly the sites `_lowest` selects from the whole lattice."""
    keep = _excluder(exclude, clearance)
    found, count = [], 0
    for k in range(n_layers):
        pts = keep(layer(k))
        found.append(pts)
        count += len(pts)
        if count >= n:
            break
    pts = np.concatenate(found) if found else np.zeros((0, 3))
    return _lowest(pts, n, what)


def _jitter(points, d, rng, amount=0.02):
    return points + rng.uniform(-amount * d, amount * d, size=points.shape)


def hex_in_circle(radius: float, n: int, d: float, spacing: float = 1.04, center=(0.0, 0.0),
                  rng=None, exclude=None) -> np.ndarray:
    """2D hexagonal lattice inside a circle of `radius` (m) with grain diameter d (m)."""
    rng = rng or np.random.default_rng(0)
    from .resources import check_bed
    check_bed(n, 2, (-radius, -radius), (radius, radius), d, f"drum of radius {radius} m")
    s = spacing * d
    rows = int(2 * radius / (s * 0.866)) + 2
    cols = int(2 * radius / s) + 2
    j, i = np.meshgrid(np.arange(rows), np.arange(-cols // 2 - 1, cols // 2 + 2), indexing="ij")
    x = i * s + (j % 2) * s / 2
    z = -radius + d / 2 + j * s * 0.866
    pts = np.stack([x.ravel(), z.ravel()], 1)
    inside = np.hypot(pts[:, 0], pts[:, 1]) <= radius - 0.5 * s
    pts = _lowest(pts[inside], n, f"drum of radius {radius} m", exclude, 0.5 * s)
    return _jitter(pts, d, rng) + np.asarray(center)


def cubic_in_cylinder(radius: float, length: float, n: int, d: float, spacing: float = 1.04,
                      rng=None, exclude=None) -> np.ndarray:
    """3D simple-cubic lattice inside a cylinder about the y axis, |y| <= length/2."""
    rng = rng or np.random.default_rng(0)
    from .resources import check_bed
    what = f"drum of radius {radius} m and length {length} m"
    check_bed(n, 3, (-radius, -length / 2, -radius), (radius, length / 2, radius), d, what)
    s = spacing * d
    ax = np.arange(-radius + 0.5 * s, radius, s)
    ay = np.arange(-length / 2 + 0.5 * s, length / 2 - 0.5 * s + 1e-12, s)
    X, Y = np.meshgrid(ax, ay, indexing="ij")
    X, Y = X.ravel(), Y.ravel()

    def layer(k):
        pts = np.stack([X, Y, np.full_like(X, ax[k])], 1)
        return pts[np.hypot(pts[:, 0], pts[:, 2]) <= radius - 0.5 * s]
    pts = _lowest_layers(layer, len(ax), n, what, exclude, 0.5 * s)
    return _jitter(pts, d, rng)


def _centre_volume_below(h: float, rc: float, length: float) -> float:
    """Volume (m^3) of the part of a cylinder of radius rc (m) and length `length` (m) about the
    y axis that lies below height h (m) above its lowest line: circular segment x length."""
    h = min(max(h, 0.0), 2 * rc)
    return (rc * rc * np.arccos(1 - h / rc) - (rc - h) * np.sqrt(h * (2 * rc - h))) * length


def random_in_cylinder(radius: float, length: float, n: int, d: float, rng=None, exclude=None,
                       packing: float = 0.3, batch: int = 20000, max_rounds: int = 400) -> np.ndarray:
    """3D: n non-overlapping centres (m, shape (n, 3)) of grains of diameter d (m) at random
    (random sequential addition) inside a cylinder of `radius` (m) about the y axis, |y| <=
    length/2 (m), clear of the `exclude` particles, in the cylinder's lowest part whose volume
    holds them at the volume fraction `packing` (-; 0.3, below the 0.38 at which random addition
    jams). Candidates are drawn `batch` at a time (at most about n, so that a small bed is not
    packed denser than `packing`), for at most `max_rounds` rounds. The thesis' fill: "the
    particles were placed in the drum and were allowed to fall freely"; a bed dropped from a
    lattice settles as that lattice instead (docs/model.md section 2.4). Raises SSFInputError
    naming n_particles when they do not fit."""
    from scipy.optimize import brentq
    from scipy.spatial import cKDTree
    from .resources import check_bed
    rng = rng or np.random.default_rng(0)
    if n <= 0:
        return np.zeros((0, 3))
    what = f"drum of radius {radius} m and length {length} m"
    check_bed(n, 3, (-radius, -length / 2, -radius), (radius, length / 2, radius), d, what)
    rc, hl = radius - 0.5 * d, length / 2 - 0.5 * d          # where a centre may lie
    if rc <= 0 or hl <= 0:
        raise SSFInputError(f"the {what} is smaller than one grain diameter; allowed: diameter and "
                            f"length > {d} m")
    v_grain = np.pi * d ** 3 / 6
    need = n * v_grain / packing
    room = _centre_volume_below(2 * rc, rc, 2 * hl)
    if need > room:
        raise SSFInputError(f"n_particles = {n} does not fit in the {what} at random (volume fraction "
                            f"{packing}); allowed: n_particles <= {int(room * packing / v_grain)} (or a "
                            "lower fill, or fill_pattern = lattice)")
    top = -rc + brentq(lambda h: _centre_volume_below(h, rc, 2 * hl) - need, 1e-12, 2 * rc)
    keep = _excluder(exclude, 0.5 * d)
    batch = min(batch, max(1000, n))
    pts = np.zeros((0, 3))
    for _ in range(max_rounds):
        c = np.stack([rng.uniform(-rc, rc, batch), rng.uniform(-hl, hl, batch), rng.uniform(-rc, top, batch)], 1)
        c = keep(c[np.hypot(c[:, 0], c[:, 2]) <= rc])
        if len(pts):
            dist, _ = cKDTree(pts).query(c, k=1, distance_upper_bound=d)
            c = c[dist >= d]
        # within the batch, a candidate is kept when no earlier kept candidate is within d
        ok = np.ones(len(c), bool)
        for i, j in sorted(cKDTree(c).query_pairs(d)):
            if ok[i]:
                ok[j] = False
        pts = np.concatenate([pts, c[ok]])
        if len(pts) >= n:
            return pts[np.lexsort((pts[:, 0], pts[:, 2]))[:n]]
    raise SSFInputError(f"n_particles = {n}: only {len(pts)} random places found in the {what} after "
                        f"{max_rounds} rounds; allowed: fewer grains or fill_pattern = lattice")


def cubic_in_cone(r_min: float, r_max: float, height: float, n: int, d: float, spacing: float = 1.15,
                  rng=None, exclude=None, jitter: float = 0.07) -> np.ndarray:
    """3D simple-cubic lattice inside a cone about the z axis (radius r_min at z = -height/2,
    r_max at +height/2), clear of the wall by half a lattice spacing, filled from the bottom.
    The jitter (x d, below half the gap between sites) breaks the lattice, so the grains settle
    into a random packing instead of stacking in columns."""
    rng = rng or np.random.default_rng(0)
    from .resources import check_bed
    what = f"cone of radii {r_min}..{r_max} m and height {height} m"
    check_bed(n, 3, (-r_max, -r_max, -height / 2), (r_max, r_max, height / 2), d, what)
    s = spacing * d
    ax = np.arange(-r_max + 0.5 * s, r_max, s)
    az = np.arange(-height / 2 + 0.5 * s, height / 2 - 0.5 * s + 1e-12, s)
    X, Y = np.meshgrid(ax, ax, indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    cos_a = height / np.hypot(height, r_max - r_min)

    def layer(k):
        pts = np.stack([X, Y, np.full_like(X, az[k])], 1)
        R = r_min + (r_max - r_min) / height * (pts[:, 2] + height / 2)
        return pts[(R - np.hypot(pts[:, 0], pts[:, 1])) * cos_a >= 0.5 * s]
    pts = _lowest_layers(layer, len(az), n, what, exclude, 0.5 * s)
    return _jitter(pts, d, rng, min(jitter, 0.45 * (spacing - 1.0)))


def lattice_in_box(lo, hi, n: int, d: float, spacing: float = 1.04, rng=None) -> np.ndarray:
    """Square (2D) or cubic (3D) lattice in the box lo..hi (m), filled from the floor up."""
    rng = rng or np.random.default_rng(0)
    from .resources import check_bed
    what = f"box {tuple(lo)}..{tuple(hi)} m"
    check_bed(n, len(lo), lo, hi, d, what)
    s = spacing * d
    axes = [np.arange(l + 0.5 * s, h - 0.5 * s + 1e-12, s) for l, h in zip(lo, hi)]
    if any(len(a) == 0 for a in axes):
        raise SSFInputError("box is smaller than one grain diameter; enlarge box size")
    grids = [g.ravel() for g in np.meshgrid(*axes[:-1], indexing="ij")]

    def layer(k):
        return np.stack(grids + [np.full_like(grids[0], axes[-1][k])], 1)
    return _jitter(_lowest_layers(layer, len(axes[-1]), n, what), d, rng)


#: columns a particle file may hold (others are ignored)
PARTICLE_COLUMNS = ("x", "y", "z", "radius", "vx", "vy", "vz", "tag")
#: tags are the two colours of the mixing analysis
ALLOWED_TAGS = (0, 1)


def _file_error(what, path, problem, allowed):
    raise SSFInputError(f"{what} = {str(path)!r}: {problem}; allowed: {allowed}")


def _read_csv(path: Path, what: str) -> dict:
    """Columns of a comma-separated file with one header row (optionally after '#')."""
    import csv
    allowed = ("comma-separated text with a header row naming x, y[, z], radius[, vx, vy[, vz]][, tag] "
               "and one row of numbers per grain")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        _file_error(what, path, "is not a text file", allowed)
    except OSError as e:
        _file_error(what, path, f"cannot be read ({e.strerror})", allowed)
    lines = [(k + 1, ln) for k, ln in enumerate(text.splitlines()) if ln.strip()]
    if not lines:
        _file_error(what, path, "is empty", allowed)
    hline, head = lines[0]
    head = head.strip().lstrip("#")
    if "," not in head and any(c in head for c in ";\t |"):
        _file_error(what, path, f"header row {head.strip()!r} is not comma-separated", allowed)
    names = [h.strip().lower() for h in next(csv.reader([head]))]
    try:
        float(names[0])
        numeric = True
    except ValueError:
        numeric = False
    if numeric:
        _file_error(what, path, f"first row {head.strip()!r} holds numbers, not column names", allowed)
    if any(not n for n in names) or len(set(names)) != len(names):
        _file_error(what, path, f"header row {head.strip()!r} has empty or repeated column names", allowed)
    cols = {n: [] for n in names}
    for lineno, ln in lines[1:]:
        if ln.lstrip().startswith("#"):
            continue
        vals = next(csv.reader([ln]))
        if len(vals) != len(names):
            _file_error(what, path, f"line {lineno} has {len(vals)} values, the header names "
                                    f"{len(names)} columns", allowed)
        for n, v in zip(names, vals):
            try:
                cols[n].append(float(v))
            except ValueError:
                _file_error(what, path, f"line {lineno}, column {n}: {v.strip()!r} is not a number", allowed)
    return {k: np.asarray(v, float) for k, v in cols.items()}


def _read_npz(path: Path, what: str) -> dict:
    allowed = "an .npz archive of 1-D numeric arrays x, y[, z], radius[, vx, vy[, vz]][, tag] of equal length"
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k.lower(): z[k] for k in z.files}
    except Exception as e:  # a truncated or foreign file: zipfile, pickle or format errors
        _file_error(what, path, f"is not a readable .npz archive ({type(e).__name__})", allowed)
    for k, a in data.items():
        if k in PARTICLE_COLUMNS:
            if a.ndim != 1 or a.dtype.kind not in "biuf":
                _file_error(what, path, f"array {k} has shape {a.shape} and type {a.dtype}", allowed)
    return data


def load_particle_file(path: str | Path, dim: int | None, what: str = "init_file") -> dict:
    """Read grains from CSV or NPZ. Returns dict x (N, dim), radius (N,), v (N, dim) or None,
    tag (N,) or None. Every problem (missing or unreadable file, ragged rows, another
    delimiter, non-numbers, NaN/inf, radius <= 0, partial velocity columns, tags other than
    the colours 0 and 1, no grains) is an SSFInputError naming `what`, the file and what is
    allowed. dim=None checks the file only (x, y and radius required, z optional)."""
    path = Path(path)
    if not path.exists():
        raise SSFInputError(f"{what} = {str(path)!r} does not exist; allowed: an existing .csv or .npz file")
    if not path.is_file():
        raise SSFInputError(f"{what} = {str(path)!r} is not a regular file; allowed: an existing .csv or .npz file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        data = _read_npz(path, what)
    elif suffix in (".csv", ".txt"):
        data = _read_csv(path, what)
    else:
        raise SSFInputError(f"{what} must be .csv or .npz; got {path.name!r}")
    if dim is None:
        dim = 3 if "z" in data else 2
    names = ["x", "y", "z"][:dim]
    missing = [k for k in names + ["radius"] if k not in data]
    if missing:
        _file_error(what, path, f"missing column(s) {', '.join(missing)}",
                    f"columns {', '.join(names)}, radius and optional v{', v'.join(names)}, tag")
    lengths = {k: len(data[k]) for k in PARTICLE_COLUMNS if k in data}
    n = len(data["x"])
    if len(set(lengths.values())) > 1:
        _file_error(what, path, f"columns differ in length ({lengths})", "columns of equal length")
    if n == 0:
        _file_error(what, path, "holds no grains", "at least one grain (one row)")
    cols = {k: np.asarray(data[k], float) for k in lengths}
    for k, a in cols.items():
        bad = np.where(~np.isfinite(a))[0]
        if len(bad):
            _file_error(what, path, f"{k} of grain {bad[0]} is {a[bad[0]]} ({len(bad)} grains)",
                        "finite numbers")
    x = np.stack([cols[k] for k in names], 1)
    vnames = ["v" + k for k in names]
    have_v = [k for k in vnames if k in cols]
    if have_v and len(have_v) != len(vnames):
        _file_error(what, path, f"velocity columns {', '.join(have_v)} only",
                    f"all of {', '.join(vnames)} or none")
    v = np.stack([cols[k] for k in vnames], 1) if have_v else None
    r = cols["radius"]
    bad = np.where(~(r > 0))[0]
    if len(bad):
        _file_error(what, path, f"radius of grain {bad[0]} is {r[bad[0]]:g} m ({len(bad)} grains)",
                    "radius > 0 m")
    tag = None
    if "tag" in cols:
        t = cols["tag"]
        bad = np.where(~np.isin(t, ALLOWED_TAGS))[0]
        if len(bad):
            _file_error(what, path, f"tag of grain {bad[0]} is {t[bad[0]]:g} ({len(bad)} grains)",
                        "the colour tags 0 and 1 (integers)")
        tag = t.astype(np.int32)
    return dict(x=x, radius=r, v=v, tag=tag)
