"""Verlet list repair: a grain past skin / 2 has its own list redone instead of every list.

Each test asserts what a wrong repair would break:
- no touching pair is ever missing from the lists, step after step, in a box of grains that all
  move fast enough to be repaired many times between full builds (a shorter reach, a partner
  j < p not given p, or escaped grains not searched among themselves all miss pairs here);
- a run with repairs follows the run that rebuilds every list to round-off, with fewer builds,
  on the serial and the partitioned kernel, and is deterministic;
- more escaped grains than the set holds fall back to a full build.
"""
import os

import numpy as np
import pytest

from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.walls import Plane

pytestmark = pytest.mark.usefixtures("ti_cpu")
D = WHEAT.d_p


def _gas(n_side=6, speed=0.5, fast=(), seed=5, rod=False, turning=False):
    """n_side^3 grains on a loose lattice in a closed box, no gravity, random velocities of
    `speed` (m/s, per component), the grains `fast` at 10 times that; with `rod`, the lattice
    column through the middle is a rod of geometry particles instead, fixed or (`turning`)
    circling a vertical axis one grain diameter away at 20 rad/s."""
    rng = np.random.default_rng(seed)
    g = (np.arange(n_side) + 0.5) * 1.15 * D
    x = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    x += rng.uniform(-0.05, 0.05, x.shape) * D
    v = rng.normal(0, speed, x.shape)
    v[list(fast)] *= 10.0
    b = ModelBuilder(3, WHEAT.with_(rotation=True), gravity=0.0)
    if rod:
        mid = (np.abs(x[:, 0] - g[n_side // 2]) < 0.2 * D) & (np.abs(x[:, 1] - g[n_side // 2]) < 0.2 * D)
        if turning:
            from ssf_taichi.walls import Rotation
            c = g[n_side // 2]
            b.add_geometry(x[mid], motion=b.add_motion(
                Rotation(center=(c - D, c, 0.0), omega=20.0, axis=(0.0, 0.0, 1.0))))
        else:
            b.add_geometry(x[mid])
        x, v = x[~mid], v[~mid]
    b.add_grains(x, v=v, w=rng.normal(0, 20, x.shape))
    side = n_side * 1.15 * D
    for k in range(3):
        e = np.eye(3)[k]
        b.add_wall(Plane(tuple(0 * e), tuple(e), name=f"lo{k}"))
        b.add_wall(Plane(tuple(side * e), tuple(-e), name=f"hi{k}"))
    return b.finalize((-D,) * 3, (side + D,) * 3)


def _listed(sim):
    """The grains in the repair buckets, in the order a repair takes them."""
    nl = sim.nl
    mv, n_mv, cap = nl.mv.to_numpy(), nl.n_mv.to_numpy(), nl.esc_cap
    return [int(p) for b in range(nl.buckets) for p in mv[b * cap:b * cap + min(n_mv[b], cap)]]


def _unlisted_movers(sim):
    """Grains past skin / 2 from their reference position that no repair bucket holds (a
    repair would miss them)."""
    n, nl = sim.n, sim.nl
    d = np.linalg.norm(sim.s.x.to_numpy()[:n] - nl.x_ref.to_numpy()[:n], axis=1)
    movers = set(np.nonzero(d > 0.5 * nl.skin)[0].tolist())
    return movers - set(_listed(sim)), len(movers)


def _pairs(sim):
    """Touching pairs (grain i < grain or geometry particle j, slots) that are not in i's
    lists, and how many grain pairs and grain-geometry pairs touch."""
    n, nl = sim.n, sim.nl
    x = sim.s.x.to_numpy()[:n + sim.ng]
    r = sim.s.radius.to_numpy()[:n + sim.ng]
    cnt, gcnt = nl.n_nbr.to_numpy()[:n], nl.n_gnbr.to_numpy()[:n]
    nbr = nl.nbr.to_numpy()[:n * nl.cap].reshape(n, nl.cap)
    gnbr = nl.gnbr.to_numpy()[:n * nl.gcap].reshape(n, nl.gcap)
    d = np.linalg.norm(x[:n, None] - x[None], axis=-1)
    i, j = np.nonzero(np.triu(d < r[:n, None] + r[None], 1))
    missing = [(a, b) for a, b in zip(i, j) if b not in (nbr[a, :cnt[a]] if b < n else gnbr[a, :gcnt[a]])]
    return missing, int(np.count_nonzero(j < n)), int(np.count_nonzero(j >= n))


@pytest.mark.parametrize("kernel", ["serial", "partitioned"])
def test_no_contact_missed_between_builds(kernel):
    from ssf_taichi.engine import Simulation
    sim = Simulation(_gas(rod=True), kernel=kernel)
    assert sim.nl.repair_on and sim.ng == 6
    if kernel == "partitioned":                 # one task per thread: the repair runs
        from ssf_taichi import runtime          # between the tasks' barriers
        from ssf_taichi.engine import MAX_PARTS
        assert sim.parts == min(runtime.current()["threads"], MAX_PARTS) >= min(2, os.cpu_count() or 1)
    touching = rod = waiting = 0
    for _ in range(300):
        sim.advance(1, check=False)
        missing, pairs, on_rod = _pairs(sim)
        assert missing == []
        touching += pairs
        rod += on_rod
        # the repair takes the grains flagged since the last one from the buckets, not a scan
        unlisted, movers = _unlisted_movers(sim)
        assert unlisted == set()
        # ... in index order (the order the full scan took them in): buckets in partition order
        listed = _listed(sim)
        assert listed == sorted(set(listed))
        waiting += movers        # serial: repaired at the next step's start; partitioned: now
    if kernel == "serial":
        assert waiting > 30
    else:
        assert waiting == 0 and sim.nl.buckets == sim.parts
    assert touching > 300 and rod > 30          # grains did collide, with each other and the rod
    assert sim.nl.repairs[None] > 50            # grains were repaired, most steps ...
    assert sim.nl.builds[None] <= 2             # ... and no list rebuilt after the first
    assert sim.nl.n_esc[None] > 100             # most grains escaped since the build


@pytest.mark.parametrize("kernel", ["serial", "partitioned"])
def test_repair_follows_full_rebuilds(kernel):
    from ssf_taichi.engine import Simulation
    model = _gas(speed=0.02, fast=(3, 100, 171))
    runs = {}
    for repair in (True, False, True):
        sim = Simulation(model, kernel=kernel, list_repair=repair)
        sim.advance(800, check=False)
        runs.setdefault(repair, []).append((sim.state(), sim.nl.builds[None], sim.nl.repairs[None]))
    (a, builds_a, rep_a), (a2, *_r) = runs[True]
    b, builds_b, rep_b = runs[False][0]
    assert rep_b == 0 and rep_a > 10
    assert builds_a < builds_b / 3              # the three fast grains no longer rebuild every list
    for k in ("x", "v", "w"):
        np.testing.assert_array_equal(a[k], a2[k])                  # deterministic
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-9 * (1 if k == "x" else 1e3))
    # the fast grains did travel and hit others: the comparison means something
    assert np.linalg.norm(a["x"][[3, 100, 171]] - model.x[[3, 100, 171]], axis=1).min() > 0.5 * D


def test_full_set_falls_back_to_a_build(monkeypatch):
    from ssf_taichi import neighbours
    from ssf_taichi.engine import Simulation
    monkeypatch.setattr(neighbours, "ESC_CAP", 4)
    sim = Simulation(_gas(), kernel="serial")
    assert sim.nl.esc_cap == 4
    for _ in range(100):
        sim.advance(1, check=False)
        assert _pairs(sim)[0] == []
        assert sim.nl.n_esc[None] <= 4
        # a bucket is as small as the set: more movers than it holds ask for a build
        assert sim.nl.rebuild[None] == 1 or _unlisted_movers(sim)[0] == set()
    assert sim.nl.builds[None] > 3              # the set filled up and every list was rebuilt
    assert sim.nl.repairs[None] > 3


def test_grain_leaving_the_grid_gets_a_build_that_flags_it():
    """A grain flying out of the domain is past skin / 2 long before; its repair sees it leave
    the grid and falls back to a build, which sets the grid's `outside` flag without a guard
    check."""
    from ssf_taichi.engine import Simulation
    b = ModelBuilder(3, WHEAT, gravity=0.0)
    b.add_grains(np.array([[2 * D, 2 * D, 2 * D], [4 * D, 2 * D, 2 * D]]), v=[[0.0, 0, 0], [3.0, 0, 0]])
    sim = Simulation(b.finalize((0.0,) * 3, (8 * D,) * 3), kernel="serial")
    sim.advance(20, check=False)
    assert sim.grid.outside[None] == -1                         # inside, ...
    assert sim.nl.repairs[None] > 0 and sim.nl.builds[None] == 1   # ... repaired, not rebuilt
    sim.advance(600, check=False)             # 3 m/s x 12.5 ms = 38 mm: past the grid's 25 mm
    assert sim.grid.outside[None] == 1 and sim.nl.builds[None] > 1


@pytest.mark.parametrize("kernel", ["serial", "partitioned", "parallel"])
def test_guard_checks_leave_the_run_as_it_was(kernel):
    """The guards' check does only the list upkeep the next step would do (geometry to the
    present time, a repair or a build if a particle asked for one): a run checked after every step
    follows, bit for bit and with the same builds and repairs, the same run in the same one-step
    chunks checked only at its end, with a rod of geometry particles turning through the grains
    (a check that rebuilt every list, as before, added a build per check and changed the sums)."""
    from ssf_taichi.engine import Simulation
    from ssf_taichi.schedule import EverySteps
    model = _gas(speed=0.05, fast=(3, 50, 100, 150, 171), rod=True, turning=True)
    runs, asked = [], []
    for every in (1, 10 ** 6):
        sim = Simulation(model, kernel=kernel, check_every=every)
        if every == 1:
            upkeep = sim._maintain_lists

            def recorded(upkeep=upkeep, sim=sim):
                asked.append(int(sim.nl.rebuild[None]) + int(sim.nl.pending[None]))
                upkeep()
            sim._maintain_lists = recorded
        else:
            sim.schedule.add(EverySteps(1), lambda s: None, name="chunks")   # the same chunks
        sim.advance(600)
        runs.append((sim.state(), sim.nl.builds[None], sim.nl.repairs[None]))
    (a, builds_a, rep_a), (b, builds_b, rep_b) = runs
    assert len(asked) >= 600 and sum(k > 0 for k in asked) >= 3    # checks with upkeep to do
    assert builds_a == builds_b and rep_a == rep_b
    assert builds_a < 600 // 10                 # far fewer builds than checks: the check adds none
    for k in ("x", "v", "w"):
        np.testing.assert_array_equal(a[k], b[k])
    assert np.abs(a["x"] - model.x).max() > 0.5 * D   # the fast grains did travel


def test_repair_clears_its_flag_in_a_kernel_that_also_builds():
    """The host's repair-or-build launch (`_rebuild_kernel`, the guards' upkeep and the
    partitioned kernel's) clears the repair flag: Taichi 1.7.4 dropped the repair's own reset
    when the build's loop also reset it, and every later step repaired again."""
    from ssf_taichi.engine import Simulation
    sim = Simulation(_gas(speed=0.05, fast=(3, 100)), kernel="serial")
    nl = sim.nl
    for _ in range(400):
        sim.advance(1, check=False)
        if nl.pending[None] == 1 and nl.rebuild[None] == 0:
            break
    assert nl.pending[None] == 1 and nl.rebuild[None] == 0     # a grain asks for a repair
    assert nl.n_mv[0] >= 1                                     # ... from its bucket
    rep, builds = nl.repairs[None], nl.builds[None]
    sim._rebuild_kernel(sim.t, sim.dt, 0)
    assert nl.repairs[None] == rep + 1 and nl.builds[None] == builds
    assert nl.pending[None] == 0 and nl.n_esc[None] >= 1      # repaired, the set kept
    assert nl.n_mv[0] == 0                                     # the bucket emptied
    sim._rebuild_kernel(sim.t, sim.dt, 0)                      # nothing left to do
    assert nl.repairs[None] == rep + 1
    nl.pending[None] = 1
    nl.n_mv[0] = 1
    nl.invalidate()                                            # a build instead clears it too
    sim._rebuild_kernel(sim.t, sim.dt, 0)
    assert nl.builds[None] == builds + 1 and nl.pending[None] == 0 and nl.n_esc[None] == 0
    assert nl.n_mv[0] == 0


def test_guards_see_the_positions_as_they_are_between_builds():
    """Between builds the guards recount the grid for the present positions (repaired grains
    sit in their cells of the last build): a crowd in a cell that was empty at the build and a
    grain outside the grid box are reported, naming a grain of the crowd, although no list was
    rebuilt; a cell at its capacity passes (positions written straight into the field here, so
    that nothing flags a build)."""
    from ssf_taichi.engine import Simulation
    from ssf_taichi.errors import SimulationError
    b = ModelBuilder(2, WHEAT, gravity=0.0)
    b.add_grains(np.array([[2.0, 2.0], [5.0, 2.0], [8.0, 2.0], [2.0, 8.0]]) * D)
    model = b.finalize((0.0, 0.0), (12 * D, 12 * D), cell_size=3 * D, cell_capacity=2, check_overlap=False)
    sim = Simulation(model, kernel="serial", overlap_limit=1e9)
    sim.advance(5)
    builds = sim.nl.builds[None]
    x = sim.s.x.to_numpy()
    h, lo = sim.grid.cell_size, np.asarray(sim.grid.lo)
    cell = lo + h * (np.floor((np.array([8.5, 8.5]) * D - lo) / h) + 0.5)   # empty at the build
    crowd = x.copy()
    crowd[[1, 2], 0] = cell[0] + h * np.array([-0.3, 0.3])
    crowd[[1, 2], 1] = cell[1]
    sim.s.x.from_numpy(crowd)
    sim.check()                                   # two grains: at the capacity, accepted
    crowd[3] = cell
    sim.s.x.from_numpy(crowd)
    with pytest.raises(SimulationError, match="holds 3 particles, above its capacity") as ei:
        sim.check()
    assert sim.nl.builds[None] == builds and ei.value.particle == 1   # the crowd's first grain
    sim = Simulation(model, kernel="serial", overlap_limit=1e9)
    sim.advance(5)
    out = sim.s.x.to_numpy()
    out[2, 0] = sim.grid.lo[0] + 0.5 * h          # in the grid's empty margin layer of cells
    sim.s.x.from_numpy(out)
    with pytest.raises(SimulationError, match="left the domain") as ei:
        sim.check()
    assert sim.nl.builds[None] == builds and ei.value.particle == 2
