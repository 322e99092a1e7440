"""Reordering the grains in memory by grid cell (ssf_taichi/reorder.py): invisible from outside.

- a run that reorders every 50 steps follows the run that never does, grain by grain, to
  round-off (both kernels; spin, a floor, a turning paddle of geometry particles, a stored
  trajectory), while its memory order did change and is sorted by cell after a reordering;
- every host read and write (state, set_tags / set_velocities / set_positions / set_radius,
  compute_forces) speaks grain ids, not memory slots;
- a checkpoint taken after reorderings resumes bit for bit;
- reordering is refused for modules that keep grain indices of their own, and chosen by size.
"""
import numpy as np
import pytest

from ssf_taichi.errors import SSFInputError
from ssf_taichi.material import WHEAT
from ssf_taichi.model import ModelBuilder
from ssf_taichi.walls import Plane, Rotation

pytestmark = pytest.mark.usefixtures("ti_cpu")
D = WHEAT.d_p


def _stirred_bed(modules=(), shuffle=True):
    """A 6 x 6 x 6 heap in shuffled memory order (else lattice order, x slowest as the grid's
    cells) on a floor, stirred by a turning paddle."""
    rng = np.random.default_rng(11)
    g = np.arange(6) * 1.02 * D
    x = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T + [0, 0, 0.6 * D]
    x += rng.uniform(-0.005, 0.005, x.shape) * D
    c = 2.5 * 1.02 * D
    paddle = np.array([[c + k * 0.8 * D, c, 1.2 * D + m * 0.8 * D] for k in range(-4, 5) for m in range(4)])
    x = x[np.linalg.norm(x[:, None] - paddle[None], axis=2).min(1) > 1.05 * D]
    if shuffle:
        x = x[rng.permutation(len(x))]      # memory order unrelated to space
    b = ModelBuilder(3, WHEAT.with_(rotation=True))
    b.add_grains(x, v=rng.normal(0, 0.05, x.shape), w=rng.normal(0, 20, x.shape),
                 tag=(x[:, 0] > c).astype(np.int32))
    b.add_wall(Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), name="floor"))
    b.add_geometry(paddle, radius=0.5 * D,
                   motion=b.add_motion(Rotation(center=(c, c, 0.0), omega=30.0, axis=(0.0, 0.0, 1.0))))
    for m in modules:
        b.add_module(m)
    return b.finalize((-3 * D, -3 * D, -D), (9 * D, 9 * D, 10 * D))


def _cell_keys(sim, x):
    c = np.floor((x - np.asarray(sim.grid.lo)) / sim.grid.cell_size).astype(np.int64)
    return (c[:, 0] * sim.grid.shape[1] + c[:, 1]) * sim.grid.shape[2] + c[:, 2]


@pytest.mark.parametrize("kernel", ["serial", "parallel", "partitioned"])
def test_reordered_run_follows_the_plain_one(kernel):
    from ssf_taichi.engine import Simulation
    from ssf_taichi.trajectory import TrajectoryRecorder
    runs = []
    for every in (0, 50):
        rec = TrajectoryRecorder(interval_s=2e-3, filename="t.npz", velocities=True)
        sim = Simulation(_stirred_bed([rec]), kernel=kernel, reorder_every=every)
        sim.advance(400)
        runs.append((sim, sim.state(), rec.trajectory()))
    (a, sa, ta), (b, sb, tb) = runs
    assert a.order is None and b.order is not None
    assert not np.array_equal(b.order, np.arange(b.n))         # the memory order did change
    assert np.abs(sa["x"] - a.model.x).max() > 0.2 * D          # and the paddle stirred the bed
    vscale, wscale = np.abs(sa["v"]).max(), np.abs(sa["w"]).max()
    assert np.abs(sa["v"] - sb["v"]).max() < 1e-8 * vscale
    assert np.abs(sa["w"] - sb["w"]).max() < 1e-8 * wscale
    assert np.abs(sa["x"] - sb["x"]).max() < 1e-11
    np.testing.assert_array_equal(sa["tag"], sb["tag"])
    np.testing.assert_array_equal(sa["geom_x"], sb["geom_x"])
    assert len(ta.times_s) == len(tb.times_s) >= 3
    np.testing.assert_allclose(tb.x, ta.x, rtol=0, atol=1e-11)
    np.testing.assert_allclose(tb.v, ta.v, rtol=0, atol=1e-8 * vscale)
    np.testing.assert_array_equal(tb.tag, ta.tag)
    # right after a reordering the slots are sorted by grid cell
    b.reorder()
    keys = _cell_keys(b, b.s.x.to_numpy()[:b.n])
    assert np.all(np.diff(keys) >= 0)


def test_only_a_scattered_order_is_reordered():
    """The periodic check reorders a bed whose neighbours lie far apart in memory and keeps one
    that is already local (a fill order), as reorder.spread says."""
    from ssf_taichi.engine import REORDER_GAIN, Simulation
    from ssf_taichi.reorder import cell_order, spread
    kept = Simulation(_stirred_bed(shuffle=False), reorder_every=50)
    moved = Simulation(_stirred_bed(shuffle=True), reorder_every=50)
    for sim in (kept, moved):
        for _ in range(4):                                 # checks fall at step-chunk starts
            sim.advance(60)
    assert kept.order is None and moved.order is not None
    assert kept.reorders == 0 and moved.reorders == 1       # counted (summary.json engine_counters)
    from ssf_taichi.run import engine_counters
    c = engine_counters(moved, (60, 1, 0))
    assert c["steps"] == 180 and c["reorders"] == 1 and c["from_step"] == 60 and c["neighbour_builds"] >= 1
    assert c["neighbour_builds_per_1000_steps"] == pytest.approx(1000 * c["neighbour_builds"] / 180)
    for sim, scattered in ((kept, False), (moved, True)):
        i, j = sim._grain_pairs()
        assert len(i) > sim.n                              # a dense heap: pairs to judge by
        slot_of = np.argsort(cell_order(sim.s.x.to_numpy()[:sim.n], sim.grid))
        ratio = spread(i, j) / spread(i, j, slot_of)
        assert (ratio > REORDER_GAIN) == (scattered and sim is not moved)   # moved: sorted now
    shuffled = Simulation(_stirred_bed(shuffle=True), reorder_every=0)
    shuffled.advance(5)
    i, j = shuffled._grain_pairs()
    slot_of = np.argsort(cell_order(shuffled.s.x.to_numpy()[:shuffled.n], shuffled.grid))
    assert spread(i, j) > 3 * spread(i, j, slot_of)


def test_host_api_speaks_grain_ids():
    from ssf_taichi.engine import Simulation
    model = _stirred_bed()
    a = Simulation(model, reorder_every=0)
    b = Simulation(model, reorder_every=0)
    assert b.reorder()
    rng = np.random.default_rng(2)
    n = model.n_grains
    c = model.x.mean(0)
    x = c + (model.x - c) * 0.97 + rng.uniform(-0.002, 0.002, model.x.shape) * D   # in contact
    v = rng.normal(0, 0.1, (n, 3))
    w = rng.normal(0, 5, (n, 3))
    tag = rng.integers(0, 2, n).astype(np.int32)
    r = model.radius * rng.uniform(0.995, 1.0, n)
    for sim in (a, b):
        sim.set_positions(x)
        sim.set_velocities(v, w)
        sim.set_tags(tag)
        sim.set_radius(r)
    sa, sb = a.state(), b.state()
    for k, want in (("x", x), ("v", v), ("w", w), ("tag", tag), ("radius", r)):
        np.testing.assert_array_equal(sb[k], want)
        np.testing.assert_array_equal(sa[k], want)
    fa, fb = a.compute_forces(), b.compute_forces()
    assert np.abs(fa["f"][:, :2]).max() > 0
    np.testing.assert_allclose(fb["f"], fa["f"], rtol=0, atol=1e-12 * np.abs(fa["f"]).max())
    np.testing.assert_allclose(fb["tq"], fa["tq"], rtol=0, atol=1e-12 * np.abs(fa["tq"]).max())
    assert b.grain_id(0) == int(b.order[0]) and b.grain_id(b.n) == b.n   # geometry keeps its index


def test_checkpoint_after_reorderings_resumes_bit_for_bit():
    from ssf_taichi.engine import Simulation
    model = _stirred_bed()
    pieces = (60, 70, 170)   # the same step chunks in both runs (checks fall at chunk starts)
    first = Simulation(model, reorder_every=40)
    first.advance(pieces[0])
    first.advance(pieces[1])
    assert first.order is not None                     # reordered before the checkpoint
    fields, host = first.export_state()
    fields = {k: np.array(v, copy=True) for k, v in fields.items()}
    order = np.array(first.order, copy=True)
    first.advance(pieces[2])                           # the uninterrupted run goes on
    resumed = Simulation(model, reorder_every=40)
    resumed.import_state(fields, host)
    np.testing.assert_array_equal(resumed.order, order)
    resumed.advance(pieces[2])
    a, b = first.state(), resumed.state()
    for k in ("x", "v", "w"):
        np.testing.assert_array_equal(a[k], b[k])


def test_reordering_is_refused_or_chosen_by_the_run(monkeypatch):
    from ssf_taichi import engine
    from ssf_taichi.modules.heat import HeatModule, HeatParams
    with pytest.raises(SSFInputError, match="reorder_every"):
        engine.Simulation(_stirred_bed(), reorder_every=-1)
    heat = _stirred_bed([HeatModule(HeatParams())])
    with pytest.raises(SSFInputError, match="reorder_every = 10: the module.*heat"):
        engine.Simulation(heat, reorder_every=10)
    assert engine.Simulation(_stirred_bed()).reorder_every == 0      # below REORDER_ABOVE grains
    monkeypatch.setattr(engine, "REORDER_ABOVE", 10)
    assert engine.Simulation(_stirred_bed()).reorder_every == engine.REORDER_EVERY
    assert engine.Simulation(heat).reorder_every == 0                 # the heat module keeps its order
    here = engine.runtime.current()
    monkeypatch.setattr(engine.runtime, "current", lambda: dict(here, arch="cuda"))
    assert engine.Simulation(_stirred_bed()).reorder_every == 0      # not by default on a GPU
