"""Cell grid (counting sort) and neighbour search against brute force; run-time guards.

- `CellGrid.build_kernel` on its own: cell of each particle, counts, exclusive prefix sum across
  several scan blocks, `sorted` holding each particle once and ascending inside a cell, the
  `outside` and `overflow_cell` flags.
- Through a Simulation: the contact set (`ContactSet(sim, gap=...)`) equals a brute-force
  (scipy cKDTree) pair list, and the engine's contact forces equal a numpy brute-force sum, for
  every entry of `engine.KERNEL_VARIANTS`; random positions and a lattice with particles
  exactly on cell faces and on the lower domain face, in 2D and 3D, all at rest (moving,
  spinning beds with walls and geometry particles: test_forces_motion.py).
- Guards: NaN, a particle leaving the box, grid-cell overflow raise SimulationError naming the
  particle (or cell); grains exactly on the domain-box faces are accepted consistently by
  `ModelBuilder.finalize` and the grid.
- Cell capacity: `model.geometry_per_cell` counts a line of geometry particles 0.5 d apart
  along a grid axis as 3 per cell of edge 1.15 d, and the same line turning as 4 (its pose
  at 45 degrees); the default capacity of `finalize` covers that count.
"""
import numpy as np
import pytest
import taichi as ti
from scipy.spatial import cKDTree

from ssf_taichi.errors import SimulationError
from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder

pytestmark = pytest.mark.usefixtures("ti_cpu")

D = WHEAT.d_p
H = 2.0 ** -7            # 7.8125 mm: exactly representable, so lattice coordinates are exact
GAP = 0.0025             # m; contact-set cutoff 2r + GAP = 7.4 mm < H (stencil covers it)
CUTOFF = D + GAP


# ------------------------------------------------------------------ CellGrid on its own

def _grid_with(points, lo, hi, h, capacity=64):
    from ssf_taichi.grid import CellGrid
    points = np.asarray(points, float)
    n, dim = points.shape
    grid = CellGrid(lo, hi, h, n, capacity)
    x = ti.Vector.field(dim, ti.f64, n)
    x.from_numpy(points)
    grid.reset_flags()
    grid.build_kernel(x, n)
    return grid


def _flat(c, shape):
    idx = c[..., 0]
    for d in range(1, len(shape)):
        idx = idx * shape[d] + c[..., d]
    return idx


@pytest.mark.parametrize("dim", [2, 3])
def test_cellgrid_counting_sort(dim):
    """Random points plus points exactly on interior cell faces; > 1024 cells (several scan
    blocks). pcell = row-major flat index of floor((x - lo)/h) (either neighbour cell for a
    point on a face), count = histogram, start = exclusive prefix sum, sorted = a permutation
    listing each cell's particles contiguously in ascending id order."""
    rng = np.random.default_rng(1)
    shape = (50, 40) if dim == 2 else (14, 12, 10)
    lo = np.array([0.01, -0.02, 0.003][:dim])
    hi = lo + (np.array(shape) - 1) * H          # the grid adds one cell per axis above hi
    inner_lo, inner_hi = lo + H, hi - H          # keep clear of the outermost cell layer
    pts = rng.uniform(inner_lo, inner_hi, size=(600, dim))
    faces = lo + rng.integers(2, np.array(shape) - 2, size=(100, dim)) * H
    faces[:, 1:] += rng.uniform(0.1, 0.9, size=(100, dim - 1)) * H   # on a face of axis 0 only
    pts = np.concatenate([pts, faces])
    rng.shuffle(pts)
    grid = _grid_with(pts, lo, hi, H)
    assert tuple(grid.shape) == shape
    n_cells = int(np.prod(shape))
    assert n_cells > 1024
    pcell = grid.pcell.to_numpy()[:len(pts)]
    count = grid.count.to_numpy()[:n_cells]
    start = grid.start.to_numpy()
    srt = grid.sorted.to_numpy()[:len(pts)]

    k = np.floor((pts - lo) / H).astype(int)
    u0 = (pts[:, 0] - lo[0]) / H
    on_face = np.abs(u0 - np.round(u0)) < 1e-9
    k[on_face, 0] = np.round(u0[on_face]).astype(int)   # nominal cell above the face
    below = k.copy()
    below[:, 0] -= 1
    ok = (pcell == _flat(k, shape)) | (on_face & (pcell == _flat(below, shape)))
    assert ok.all(), np.flatnonzero(~ok)
    assert on_face.sum() >= 100

    np.testing.assert_array_equal(count, np.bincount(pcell, minlength=n_cells))
    np.testing.assert_array_equal(start[:n_cells], np.concatenate([[0], np.cumsum(count)[:-1]]))
    if len(start) > n_cells:
        assert start[n_cells] == len(pts)
    np.testing.assert_array_equal(np.sort(srt), np.arange(len(pts)))
    for c in np.flatnonzero(count):
        ids = srt[start[c]:start[c] + count[c]]
        assert np.all(pcell[ids] == c)
        assert np.all(np.diff(ids) > 0), (c, ids)
    assert grid.outside[None] == -1 and grid.overflow_cell[None] == -1


@pytest.mark.parametrize("dim", [2, 3])
def test_cellgrid_outside_flag(dim):
    """A particle beyond hi or below lo sets `outside` (to the largest such id); it is still
    counted in some cell, so the sort stays complete."""
    lo, hi = np.zeros(dim), np.full(dim, 8 * H)
    pts = np.full((6, dim), 4.3 * H)
    pts[:, 0] += np.arange(6) * 0.5 * H
    grid = _grid_with(pts, lo, hi, H)
    assert grid.outside[None] == -1
    bad = pts.copy()
    bad[1, -1] = -3 * H            # below lo
    bad[4, 0] = hi[0] + 2.5 * H    # beyond hi
    grid = _grid_with(bad, lo, hi, H)
    assert grid.outside[None] == 4
    assert grid.count.to_numpy().sum() == len(bad)
    np.testing.assert_array_equal(np.sort(grid.sorted.to_numpy()[:len(bad)]), np.arange(len(bad)))
    bad = pts.copy()
    bad[2, 0] = -100.0
    assert _grid_with(bad, lo, hi, H).outside[None] == 2


@pytest.mark.parametrize("dim", [2, 3])
def test_cellgrid_overflow_flag(dim):
    """More particles in one cell than `capacity` sets `overflow_cell` to that cell."""
    lo, hi = np.zeros(dim), np.full(dim, 5 * H)  # 5 cells + the extra top cell = 6
    cell = np.array([3, 2, 4][:dim])
    pts = (cell + np.array([[0.2], [0.5], [0.8]])) * H     # three points in cell `cell`
    pts = np.concatenate([pts, [[1.5 * H] * dim]])
    shape = (6,) * dim
    assert _grid_with(pts, lo, hi, H, capacity=2).overflow_cell[None] == _flat(cell, shape)
    assert _grid_with(pts, lo, hi, H, capacity=3).overflow_cell[None] == -1


# ------------------------------------------------------------------ through a Simulation

def _sim(x, lo, hi, cell_size=H, **kw):
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(x.shape[1], WHEAT, gravity=0.0)
    b.add_grains(x)
    model = b.finalize(lo, hi, cell_size=cell_size, check_overlap=False)
    return Simulation(model, overlap_limit=1e9, **kw)


def _brute_pairs(x, cutoff):
    return {tuple(p) for p in cKDTree(x).query_pairs(cutoff)}


def _contact_pairs(sim, gap, per_grain=16):
    from ssf_taichi.contact_set import ContactSet
    sim.check()   # refreshes the grid (and runs the guards)
    cs = ContactSet(sim, pairs_per_grain=per_grain, gap=gap).build()
    i, j = cs.pairs()
    assert np.all(i < j)
    pairs = set(zip(i.tolist(), j.tolist()))
    assert len(pairs) == len(i), "a pair was listed twice"
    return pairs


def _random_positions(dim, n, rng):
    lo = np.zeros(dim)
    hi = np.array([10, 8, 6][:dim]) * H
    return rng.uniform(lo, hi, size=(n, dim)), lo, hi


def _face_lattice(dim):
    """Lattice at spacing H/2 from lo over the box [lo, lo + m H]: every other lattice plane is
    a cell face, the first is the lower domain face (the upper one is left out, see
    test_grains_on_domain_faces_are_accepted). Neighbour distances H/2, H/2 sqrt(2),
    (H/2 sqrt(3)) are inside the cutoff, H and beyond outside."""
    m = 6 if dim == 2 else 4
    lo = np.full(dim, -0.015625)               # exact binary fraction
    axes = [lo[0] + 0.5 * H * np.arange(2 * m)] * dim
    x = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], 1)
    return x, lo, lo + m * H


def _two_clusters(dim):
    """Random overlapping grains in [0, 10H] x [0, 8H] (x [0, 6H]) and, 2H above them along the
    last axis, the faces lattice shifted by a multiple of H, so that every second lattice plane
    is still a cell face (cells start at model.lo = lo - H = -H)."""
    x, lo, hi = _random_positions(dim, 250 if dim == 2 else 300, np.random.default_rng(7))
    xf, lof, _ = _face_lattice(dim)
    shift = np.zeros(dim)
    shift[-1] = hi[-1] + 2 * H
    xf = xf - lof + shift           # exact: lof and shift are multiples of H
    x = np.concatenate([x, xf])
    return x, lo, np.max(x, 0) + H


@pytest.mark.parametrize("dim", [2, 3])
def test_contact_set_pairs_equal_brute_force(dim):
    """ContactSet(sim, gap=2.5 mm) lists exactly the pairs with centre distance <= d + gap of a
    cKDTree brute force: random overlapping grains and a lattice at spacing H/2 whose planes are
    all cell faces (the grid box starts at lo = 0 = a lattice plane). Then one fused step: the
    force buffer equals the brute-force spring sum (see test_engine_forces_equal_brute_force)."""
    x, lo, hi = _two_clusters(dim)
    sim = _sim(x, lo, hi)
    got = _contact_pairs(sim, GAP)
    want = _brute_pairs(x, CUTOFF)
    assert len(want) > len(x)          # a dense case: more pairs than grains
    assert got == want, (len(got - want), len(want - got))
    assert sim.kernel == "serial"
    sim.advance(1, check=False)
    want_f = _brute_forces(x, WHEAT.k_n, D)
    np.testing.assert_allclose(sim.f.to_numpy()[:len(x)], want_f, rtol=0,
                               atol=1e-10 * np.abs(want_f).max())


def test_contact_set_on_lattice_of_cell_faces():
    """2D lattice at spacing H/2 starting exactly on the lower domain face: every second lattice
    line is a cell face; pairs equal brute force."""
    x, lo, hi = _face_lattice(2)
    got = _contact_pairs(_sim(x, lo, hi), GAP)
    assert got == _brute_pairs(x, CUTOFF)


def _brute_forces(x, k_n, d):
    """Spring forces (N) on each grain from all overlapping pairs (no velocity, no gravity)."""
    f = np.zeros_like(x)
    for i, j in cKDTree(x).query_pairs(d):
        dx = x[i] - x[j]
        dist = np.linalg.norm(dx)
        fij = k_n * (d - dist) * dx / dist
        f[i] += fij
        f[j] -= fij
    return f


@pytest.mark.parametrize("dim", [2, 3])
def test_engine_forces_equal_brute_force(dim):
    """From rest on the two clusters: `compute_forces()` of every kernel variant (a variant
    that cannot be built fails here, it is never skipped) equals the brute-force spring sum to
    1e-10 of the largest force."""
    from ssf_taichi.engine import KERNEL_VARIANTS
    assert KERNEL_VARIANTS
    x, lo, hi = _two_clusters(dim)
    want = _brute_forces(x, WHEAT.k_n, D)
    for variant in KERNEL_VARIANTS:
        sim = _sim(x, lo, hi, **variant)
        f = sim.compute_forces()["f"]
        assert np.abs(want).max() > 0.01
        np.testing.assert_allclose(f, want, rtol=0, atol=1e-10 * np.abs(want).max(),
                                   err_msg=str(variant))
        del sim


# ------------------------------------------------------------------ domain faces

@pytest.mark.parametrize("dim", [2])
def test_grains_on_domain_faces_are_accepted(dim):
    """Grains exactly on the lower and upper faces of the user box are accepted by finalize
    (its check is x in [lo, hi]); then the grid must not call them outside either (regression:
    a grain at x = hi once fell in the empty margin layer of cells, so check() raised 'a
    particle left the domain box' at t = 0 for a grain finalize had accepted)."""
    lo, hi = np.zeros(dim), np.full(dim, 4 * H)
    x = np.full((3, dim), 2 * H)
    x[0, 0] = lo[0]
    x[2, 0] = hi[0]
    sim = _sim(x, lo, hi)
    sim.check()                                   # raises SimulationError if a grain is 'outside'
    assert int(sim.grid.count.to_numpy().sum()) == 3   # every grain sits in a cell of the grid


def test_default_box_accepts_its_own_extreme_grains():
    """No walls: the default grid box is the grains' bounding box, so finalize must accept every
    grain (here the three of the collision tests' layout). Regression: the padded box
    model.hi = bhi + h un-padded again, (bhi + h) - h, is one ulp below bhi for bhi = 5.5 x
    4.9e-3 m, h = 4.9e-3 m, and the grain that defines the box was refused."""
    b = ModelBuilder(3, WHEAT)
    b.add_grains([[0.0, 0.0, 0.0], [5 * D, 0.0, 0.0], [5.5 * D, 0.0, 0.0]])
    bhi = 5.5 * D
    assert (bhi + D) - D < bhi            # the float fact behind the failure
    model = b.finalize(check_overlap=False)
    assert model.n_grains == 3


# ------------------------------------------------------------------ run-time guards

def _three_apart(dim):
    x = np.zeros((3, dim))
    x[:, 0] = [0.0, 3 * D, 6 * D]
    return x, np.full(dim, -3 * D), np.full(dim, 9 * D)


def test_nan_velocity_is_reported_with_particle():
    x, lo, hi = _three_apart(2)
    sim = _sim(x, lo, hi, cell_size=None)
    sim.check()
    v = np.zeros((3, 2))
    v[1, 1] = np.nan
    sim.set_velocities(v)
    with pytest.raises(SimulationError, match="NaN") as ei:
        sim.check()
    assert ei.value.particle == 1 and "particle 1" in str(ei.value)
    # after a step the position is NaN too: still an error naming particle 1
    with pytest.raises(SimulationError) as ei:
        sim.advance(1)
    assert ei.value.particle == 1 and "nan" in str(ei.value).lower()


def test_particle_leaving_the_box_is_reported():
    x, lo, hi = _three_apart(2)
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains(x, v=[[0.0, 0.0], [0.0, 0.0], [5.0, 0.0]])
    sim = Simulation(b.finalize(lo, hi), check_every=50)
    with pytest.raises(SimulationError, match="left the domain box") as ei:
        sim.advance(2000)
    assert ei.value.particle == 2 and ei.value.step is not None


def test_cell_overflow_is_reported():
    x = np.array([[0.2, 0.2], [0.8, 0.2], [0.2, 0.8], [0.8, 0.8], [0.5, 0.5]]) * D + 3 * D
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains(x)
    model = b.finalize((0.0, 0.0), (8 * D, 8 * D), cell_size=D, cell_capacity=4, check_overlap=False)
    sim = Simulation(model, overlap_limit=1e9)
    with pytest.raises(SimulationError, match="capacity 4"):
        sim.check()


def test_geometry_per_cell_counts_the_turning_pose():
    from ssf_taichi.model import geometry_per_cell
    from ssf_taichi.walls import Rotation
    d = WHEAT.d_p
    line = np.stack([np.arange(-20, 21) * 0.5 * d, np.zeros(41)], 1)
    got = {}
    for om in (0.0, 1.0):
        b = ModelBuilder(2, WHEAT)
        b.add_geometry(line, radius=0.5 * d, motion=b.add_motion(Rotation(center=(0.0, 0.0), omega=om)))
        m = b.finalize((-12 * d, -12 * d), (12 * d, 12 * d), check_overlap=False)
        assert m.cell_size == pytest.approx(1.15 * d)
        got[om] = geometry_per_cell(m, m.cell_size)
        assert m.cell_capacity >= 2 ** 2 + 1.25 * got[om]
    assert got == {0.0: 3, 1.0: 4}
